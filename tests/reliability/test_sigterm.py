"""Reliability test 11 (docs/reliability.md): both processes SIGTERMed with clients attached,
as real processes (``python -m station``, ``python -m vehicle_agent.cli``)."""

from __future__ import annotations

import contextlib
import signal
import time
from pathlib import Path

import numpy as np
from websockets.sync.client import connect

from tests.reliability.helpers import TOKEN, Tap
from tests.reliability.procs import Station, Throttle, vehicle, wait_exit
from tests.station.live import Proc, free_port, wait_until

TRIES = 20


def test_11_sigterm_with_clients_attached(tmp_path: Path) -> None:
    """11. SIGTERM to both processes with telemetry and input WebSockets, a viser client and a
    zenoh subscriber attached, 20 times: both exit within 5 s, the station's stop command (an
    e-stop) is on the wire before its session closes, and the vehicle stops its backend before
    closing zenoh."""
    exits: list[float] = []

    def pair() -> tuple[str, Proc, Station]:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        return endpoint, vehicle(endpoint), Station(endpoint, tmp_path, viser=True)

    nxt = pair()
    for i in range(TRIES):
        endpoint, v, st = nxt
        try:
            wait_until(lambda v=v: "ready" in v.output, 30, "the agent")
            st.wait_ready()
            if i + 1 < TRIES:
                nxt = pair()
            tap = Tap(endpoint)
            tele = connect(f"{st.ws}/ws/telemetry?token={TOKEN}", close_timeout=0.1)
            thr = Throttle(st, 0.1)
            viewer = connect(f"ws://127.0.0.1:{st.viser_port}", close_timeout=0.1)
            with st.client() as c:
                thr.arm_through_neutral(c)
                try:
                    wait_until(lambda tap=tap: tap.speed() > 0.2, 10, "the car to move")
                except AssertionError as e:
                    fb = tap.latest()
                    raise AssertionError(
                        f"try {i}: {e}\nfeedback: {fb}\nstation state: "
                        f"{c.get('/api/state').text[:3000]}\n--- station ---\n"
                        f"{st.proc.output[-3000:]}\n--- vehicle ---\n{v.output[-3000:]}"
                    ) from None
            tele.recv(timeout=2)
            t_term = time.monotonic()
            st.proc.p.send_signal(signal.SIGTERM)
            v.p.send_signal(signal.SIGTERM)
            ts, tv = wait_exit(st.proc, 5), wait_exit(v, 5)
            exits.append(max(ts, tv))
            estops = [t for t, cmd in tap.commands_since(t_term) if cmd.estop]
            assert estops, f"try {i}: no e-stop command on the wire"
            out = v.output
            assert out.index("stop command sent") < out.index("zenoh undeclared and closed")
            # uvicorn re-raises the captured SIGTERM after its graceful shutdown: -15 is clean
            assert v.p.returncode == 0 and st.proc.p.returncode in (0, -signal.SIGTERM), (
                st.proc.output,
                out,
            )
            for ws in (tele, viewer):
                # the server is gone: no closing handshake to wait for (close_timeout above)
                with contextlib.suppress(Exception):
                    ws.close()
            thr.close()
            tap.close()
        except BaseException:
            # a failed try also closes the pair already started for the next one
            nxt[1].close()
            nxt[2].proc.close()
            raise
        finally:
            v.close()
            st.proc.close()
    print(
        f"\n[11] SIGTERM with clients: both exited after {max(exits):.2f} s at most "
        f"(median {np.median(exits):.2f} s), e-stop on the wire first, {TRIES}/{TRIES}"
    )
