"""The viser view cannot arm or reconfigure the car unless asked to (its server checks no token,
Host or Origin): by default its controls are disabled and have no effect; the e-stop works."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest
from viser.infra._async_message_buffer import AsyncMessageBuffer
from viser.infra._messages import Message

from station.view import FOLLOW_EVERY
from tests.station.live import (
    free_port,
    live_station,
    viser_client,
    wait_until,
)


@pytest.mark.parametrize("controls", [False, True])
def test_viser_controls_act_only_when_enabled(controls: bool) -> None:
    with live_station(viser=True, viser_port=free_port(), viser_controls=controls) as st:
        view = st.view
        assert view.arm.disabled is not controls
        assert view.delay.disabled is not controls
        before = st.runtime.store.current.delay_s
        # what a client's update message does on the server: the handle's value, its callbacks
        view.delay.value = 1.5
        time.sleep(0.3)
        after = st.runtime.store.current.delay_s
        assert (after == 1.5) if controls else (after == before)
        for cb in view.arm._impl.update_cb:  # a client pressing Arm runs these
            cb(None)
        assert st.runtime.controller.armed is controls
        for cb in view.estop._impl.update_cb:
            cb(None)
        assert st.runtime.controller.estopped  # the e-stop is live either way


async def _thread_id() -> int:
    return threading.get_ident()


def test_every_change_to_viser_runs_on_its_event_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    """viser's message buffers are woken through an ``asyncio.Event`` that a push from another
    thread sets without the loop's lock; two threads meeting there leave a browser's sender
    waiting forever (the page stops following, its connection open). So the view makes every
    change on viser's loop: the draw thread's frames, the per-browser chase camera, REST's config
    changes, the error text of a refused change from viser's callbacks."""
    pushes: list[int] = []
    push = AsyncMessageBuffer.push

    def spy(buffer: AsyncMessageBuffer, message: Message) -> None:
        pushes.append(threading.get_ident())
        push(buffer, message)

    monkeypatch.setattr(AsyncMessageBuffer, "push", spy)
    with live_station(viser=True, viser_port=free_port(), viser_controls=True) as st:
        view = st.view
        loop = view.server.get_event_loop()
        loop_thread = asyncio.run_coroutine_threadsafe(_thread_id(), loop).result(5)
        pushes.clear()  # from here on (viser's own set-up pushes from the thread creating it)
        with viser_client(view, drain=False) as ws:
            frames = view.frames
            wait_until(lambda: view.frames >= frames + 2 * FOLLOW_EVERY, 10, "frames drawn")
            with st.client() as c:
                assert c.patch("/api/config", json={"delay_s": 0.5}).status_code == 200
            wait_until(lambda: view.delay.value == 0.5, 5, "the slider to follow REST")
            # what a client's update does (viser runs its callbacks off the loop): the pushes
            # of this thread are the client's, the view's answer must go through the loop
            client = threading.Thread(target=setattr, args=(view.b_speed, "value", 150.0))
            client.start()  # above b's bound: refused
            client.join()
            wait_until(lambda: "refused" in view.error.content, 5, "the refusal shown")
            wait_until(lambda: view.b_speed.value == 7.5, 5, "the slider put back")
            ws.recv(timeout=5)  # the client was sent its messages
        seen = list(pushes)
    assert len(seen) > 20
    off_loop = [t for t in seen if t not in (loop_thread, client.ident)]
    assert off_loop == [], f"{len(off_loop)} of {len(seen)} pushes off viser's loop"


def test_stopping_the_view_drops_none_of_the_changes_handed_to_it(
    recwarn: pytest.WarningsRecorder,
) -> None:
    """The view's stop lets viser's loop apply what it was given before stopping viser's server
    (viser warns of every change queued on a stopped server: it would never be delivered)."""
    with live_station(viser=True, viser_port=free_port()) as st:
        view = st.view
        gate = threading.Event()
        view._post(gate.wait, 10.0)  # holds viser's loop, as a long frame would
        for i in range(100):
            view._post(view._set_error, f"change {i}")
        stopper = threading.Thread(target=view.stop)
        stopper.start()
        time.sleep(0.5)  # the stop is under way (its draw thread has ended), the loop still held
        gate.set()
        stopper.join(10)
        assert not stopper.is_alive()
    dropped = [w for w in recwarn.list if "never be delivered" in str(w.message)]
    assert dropped == [], dropped[0].message
    assert view.error.content == "change 99"


def test_the_view_draws_only_while_a_browser_watches() -> None:
    """Without a browser the view draws no frame (viser would build and keep each for the
    browsers to come, a few per cent of a core); one that connects gets frames at once, and
    they stop when it leaves."""
    with live_station(viser=True, viser_port=free_port()) as st:
        view = st.view
        time.sleep(0.5)  # a dozen frame periods
        assert view.frames == 0
        with viser_client(view):
            wait_until(lambda: view.frames >= 5, 5, "frames for the browser")
        wait_until(lambda: not view.server.get_clients(), 5, "the browser gone")
        time.sleep(0.1)  # a frame already handed to viser's loop
        after = view.frames
        time.sleep(0.5)
        assert view.frames == after
