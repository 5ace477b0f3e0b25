"""The car's camera in a process of its own: ``python -m vehicle_agent.camera_process`` renders
or reads, encodes and frames the camera's images; the agent only publishes them.

Why a process: a frame's render and JPEG encoding take a core for several milliseconds 30
times a second. As a thread of the agent they competed with the control loop and zenoh's
threads for the CPU, and every step of theirs that runs Python competed for the interpreter
lock (docs/video.md, "Measured"). In a process of its own the camera has its own interpreter,
and it runs under ``SCHED_IDLE`` (``camera_priority``, default ``idle``): Linux gives it only the
CPU time nothing else on the machine wants, and counts a core running only it as free when it
places a waking control thread.

The frames still leave on the agent's own zenoh session (the car's one identity on the paired
TLS link, docs/security.md): the child writes each encoded ``VideoFrame`` to a pipe and the
agent's ``camera-publish`` thread hands it to the video publisher, a read and a ``put`` per frame.

Shared with the child, in one ``memfd`` mapping (:class:`SharedBlock`): the sim backend's pose and
the injected clock offset (agent -> camera, written every control tick), and the streamer's
counters and CPU time (camera -> agent, written every frame). Each is a record of a sequence
number, the values and a CRC-32 of both, written in one copy; a reader that finds the CRC wrong
(it read while the other process wrote) reads again, so it only ever sees a whole record,
whatever order the other core's stores become visible in.

Pipe messages: ``kind`` (uint8), ``length`` (uint32), then ``length`` bytes. Kinds:
``READY`` (the source opened), ``ERROR`` (UTF-8 text: the source could not be opened, or it failed
while running; the child exits after it), ``FRAME`` (an encoded ``VideoFrame``).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import mmap
import os
import signal
import struct
import subprocess
import sys
import threading
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, BinaryIO, Literal

from teleop_runtime.closing import SignalFlag

log = logging.getLogger(__name__)

READY, ERROR, FRAME = 1, 2, 3
_MSG = struct.Struct("<BI")

STOP_TIMEOUT_S = 2.0
"""How long a stop waits for the camera's process to exit after SIGTERM before it kills it, s."""

CameraPriority = Literal["idle", "normal"]
CameraState = Literal["starting", "running", "failed", "stopped"]


class SharedRecord:
    """One record in a shared buffer: ``seq`` (uint64), the values (``fmt``, little-endian) and
    a CRC-32 of both. :meth:`write` is one copy into the buffer and never waits;
    :meth:`read` returns a whole record or None."""

    def __init__(self, buf: Any, offset: int, fmt: str) -> None:
        self._buf = buf
        self._offset = offset
        self._body = struct.Struct("<Q" + fmt)
        self._rec = struct.Struct(f"<{self._body.size}sI")
        self.size = self._rec.size
        """Bytes the record takes in the buffer (:meth:`size_of`)."""
        self.seq = 0
        """The last sequence number written by this side."""

    @staticmethod
    def size_of(fmt: str) -> int:
        """Bytes a record of values ``fmt`` takes: sequence number, values, CRC."""
        return struct.calcsize(f"<{struct.calcsize('<Q' + fmt)}sI")

    def write(self, *values: float) -> None:
        self.seq += 1
        body = self._body.pack(self.seq, *values)
        self._rec.pack_into(self._buf, self._offset, body, zlib.crc32(body))

    def read(self, tries: int = 100) -> tuple[int, tuple[Any, ...]] | None:
        """``(seq, values)`` of the newest whole record; None when nothing was written yet
        (seq 0) or no whole record was seen in ``tries`` reads."""
        for _ in range(tries):
            body, crc = self._rec.unpack_from(self._buf, self._offset)
            if zlib.crc32(body) == crc:
                seq, *values = self._body.unpack(body)
                return (seq, tuple(values)) if seq else None
        return None


POSE_FMT = "4d"
"""x, y, heading (m, m, rad) and the injected clock offset (s)."""
STATS_FMT = "6Q"
"""frames, sent, oversize, errors, last_bytes, overruns (the process's CPU time the agent reads
from ``/proc``: :meth:`CameraProcess.cpu_s`)."""
STATS_FIELDS = ("frames", "sent", "oversize", "errors", "last_bytes", "overruns")


class SharedBlock:
    """The pose record and the stats record in one ``memfd`` mapping. The agent creates it and
    passes :attr:`fd` to the child, which maps the same memory with :meth:`attach`."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        size = SharedRecord.size_of(POSE_FMT) + SharedRecord.size_of(STATS_FMT)
        if os.fstat(fd).st_size < size:
            os.ftruncate(fd, size)
        self._map = mmap.mmap(fd, size)
        self.pose = SharedRecord(self._map, 0, POSE_FMT)
        self.stats = SharedRecord(self._map, self.pose.size, STATS_FMT)

    @classmethod
    def create(cls) -> SharedBlock:
        return cls(os.memfd_create("teleop-camera", 0))

    @classmethod
    def attach(cls, fd: int) -> SharedBlock:
        return cls(fd)

    @property
    def closed(self) -> bool:
        return self._map.closed

    def close(self) -> None:
        if self._map.closed:
            return
        self._map.close()
        with contextlib.suppress(OSError):
            os.close(self.fd)


def send_message(out: BinaryIO, kind: int, data: bytes) -> None:
    out.write(_MSG.pack(kind, len(data)))
    out.write(data)
    out.flush()


def read_message(inp: BinaryIO) -> tuple[int, bytes] | None:
    """The next message, or None at the end of the pipe (the child exited)."""
    head = inp.read(_MSG.size)
    if len(head) < _MSG.size:
        return None
    kind, length = _MSG.unpack(head)
    data = inp.read(length)
    if len(data) < length:
        return None
    return kind, data


def set_priority(priority: CameraPriority) -> None:
    """This process's scheduling: ``idle`` is ``SCHED_IDLE``, ``normal`` leaves it as it is."""
    if priority == "idle":
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


@dataclass(frozen=True)
class CameraArgs:
    """What the child needs to open the source and stream (the agent's settings)."""

    vehicle_id: str
    camera: str
    width: int
    height: int
    fps: float
    quality: int
    max_frame_bytes: int
    track: str | None
    """The sim backend's ``--track`` for the sim camera (it renders the same track)."""
    priority: CameraPriority

    def argv(self, shared_fd: int, out_fd: int) -> list[str]:
        return [
            *(sys.executable, "-m", "vehicle_agent.camera_process"),
            *("--vehicle-id", self.vehicle_id, "--camera", self.camera),
            *("--width", str(self.width), "--height", str(self.height)),
            *("--fps", repr(self.fps), "--quality", str(self.quality)),
            *("--max-frame-bytes", str(self.max_frame_bytes), "--priority", self.priority),
            *(("--track", self.track) if self.track is not None else ()),
            *("--shared-fd", str(shared_fd), "--out-fd", str(out_fd)),
        ]


class CameraProcess:
    """The agent's side: :meth:`open` starts the child and waits until its source is open
    (CameraError with the child's message otherwise), :meth:`start` publishes its frames
    through ``send`` from then on, :meth:`stop` ends the child. :meth:`write_pose` is for the
    control loop (one copy, never waits)."""

    def __init__(self, args: CameraArgs) -> None:
        self.args = args
        self.shared = SharedBlock.create()
        self.proc: subprocess.Popen[bytes] | None = None
        self._pipe: BinaryIO | None = None
        self._thread: threading.Thread | None = None
        self._send: Callable[[bytes], None] | None = None
        self.state: CameraState = "starting"
        self.error: str | None = None
        self.publish_errors = 0
        self.published = 0
        self._stopping = False
        self.failed = threading.Event()

    def open(self, timeout_s: float = 60.0) -> None:
        """:meth:`spawn`, then :meth:`wait_open`."""
        self.spawn()
        self.wait_open(timeout_s)

    def spawn(self) -> None:
        """Start the child; it opens its source meanwhile (the agent builds its backend)."""
        from teleop_runtime.closing import die_with_parent

        r, w = os.pipe()
        self.proc = subprocess.Popen(
            self.args.argv(self.shared.fd, w),
            pass_fds=(self.shared.fd, w),
            preexec_fn=die_with_parent,
        )
        os.close(w)
        self._pipe = os.fdopen(r, "rb")

    def wait_open(self, timeout_s: float = 60.0) -> None:
        """Until the child has opened its source; CameraError with its message (it exited)
        or after ``timeout_s``, the child stopped."""
        from vehicle_agent.camera import CameraError

        first: list[tuple[int, bytes] | None] = []
        reader = threading.Thread(target=lambda: first.append(read_message(self._pipe_or_fail())))
        reader.start()
        reader.join(timeout_s)
        if not first:
            self.stop()
            raise CameraError(f"camera {self.args.camera}: not open within {timeout_s:g} s")
        msg = first[0]
        if msg is None or msg[0] != READY:
            text = msg[1].decode(errors="replace") if msg is not None else "the process exited"
            self.stop()
            raise CameraError(text)
        self.state = "running"
        # read from now on: frames made before the agent publishes are dropped, not left in
        # the pipe to be sent late
        self._thread = threading.Thread(target=self._publish, name="camera-publish", daemon=True)
        self._thread.start()

    def _pipe_or_fail(self) -> BinaryIO:
        if self._pipe is None:
            raise RuntimeError("open() first")
        return self._pipe

    def start(self, send: Callable[[bytes], None]) -> None:
        """Publish every frame from now on through ``send``."""
        self._send = send

    def _publish(self) -> None:
        pipe = self._pipe_or_fail()
        while True:
            msg = read_message(pipe)
            if msg is None:
                if not self._stopping:
                    self._fail("the camera process exited")
                return
            kind, data = msg
            send = self._send
            if kind == FRAME and send is not None:
                try:
                    send(data)
                    self.published += 1
                except Exception as e:  # a failed put loses one frame, never the stream
                    self.publish_errors += 1
                    log.warning("video publish failed: %s", e)
            elif kind == ERROR:
                self._fail(data.decode(errors="replace"))

    def _fail(self, why: str) -> None:
        self.error = why
        self.state = "failed"
        log.error("camera stopped: %s (driving is not affected)", why)
        self.failed.set()

    def write_pose(self, x: float, y: float, heading: float, clock_offset_s: float) -> None:
        with contextlib.suppress(ValueError):  # closed: the camera is stopped
            self.shared.pose.write(x, y, heading, clock_offset_s)

    @property
    def running(self) -> bool:
        return self.state == "running"

    def stop(self) -> None:
        self._stopping = True
        if self.state != "failed":
            self.state = "stopped"
        p = self.proc
        if p is not None and p.poll() is None:
            # back to ordinary scheduling first: at SCHED_IDLE on a busy machine it could take
            # seconds to run its exit (where that is not allowed it exits at its own priority)
            with contextlib.suppress(OSError):
                for tid in os.listdir(f"/proc/{p.pid}/task"):
                    os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                p.kill()  # it holds nothing that needs its own clean-up
                p.wait()
        if self._thread is not None:
            self._thread.join(2.0)
        if self._pipe is not None:
            self._pipe.close()
            self._pipe = None
        self.shared.close()

    def cpu_s(self) -> float:
        """CPU time of the camera process so far (user + system), s; 0 when it is gone."""
        p = self.proc
        if p is None:
            return 0.0
        try:
            with open(f"/proc/{p.pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            return 0.0
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def stats(self) -> dict[str, Any]:
        got = None if self.shared.closed else self.shared.stats.read()
        counters: dict[str, Any] = dict.fromkeys(STATS_FIELDS, 0)
        if got is not None:
            counters = dict(zip(STATS_FIELDS, (int(v) for v in got[1]), strict=True))
        return {
            "source": self.args.camera,
            "state": self.state,
            "pid": None if self.proc is None else self.proc.pid,
            "priority": self.args.priority,
            **counters,
            "published": self.published,
            "publish_errors": self.publish_errors,
            "cpu_s": self.cpu_s(),
            "error": self.error,
        }


# the child ------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m vehicle_agent.camera_process")
    p.add_argument("--vehicle-id", required=True)
    p.add_argument("--camera", required=True)
    p.add_argument("--width", type=int, required=True)
    p.add_argument("--height", type=int, required=True)
    p.add_argument("--fps", type=float, required=True)
    p.add_argument("--quality", type=int, required=True)
    p.add_argument("--max-frame-bytes", type=int, required=True)
    p.add_argument("--priority", choices=("idle", "normal"), required=True)
    p.add_argument("--track")
    p.add_argument("--shared-fd", type=int, required=True)
    p.add_argument("--out-fd", type=int, required=True)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="camera: %(levelname)s %(message)s")
    out = os.fdopen(args.out_fd, "wb")
    shared = SharedBlock.attach(args.shared_fd)
    done = SignalFlag()
    signal.signal(signal.SIGTERM, done)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the agent stops it (Ctrl-C reaches both)
    set_priority(args.priority)

    from teleop_core.track import load_track
    from vehicle_agent.camera import CameraError, CameraStreamer, open_camera

    pose = [0.0, 0.0, 0.0, 0.0]

    def read_shared() -> tuple[float, ...]:
        got = shared.pose.read()
        if got is not None:
            pose[:] = got[1]
        return tuple(pose)

    def sim_pose() -> tuple[float, float, float]:
        x, y, h, _ = read_shared()
        return x, y, h

    try:
        track = load_track(args.track) if args.camera == "sim" else None
        source = open_camera(
            args.camera, args.width, args.height, args.fps, args.quality, sim_pose, track
        )
    except (CameraError, OSError, ValueError) as e:
        send_message(out, ERROR, str(e).encode())
        return 1
    if source is None:
        send_message(out, ERROR, b"camera none: nothing to stream")
        return 2
    lock = threading.Lock()

    def send(data: bytes) -> None:
        with lock:
            send_message(out, FRAME, data)

    streamer = CameraStreamer(
        args.vehicle_id,
        source,
        args.fps,
        args.max_frame_bytes,
        send,
        lambda: pose[3] if args.camera == "sim" else read_shared()[3],
    )
    send_message(out, READY, b"")
    streamer.start()
    try:
        while not done and not streamer.failed.is_set():
            time.sleep(0.25)
            st = streamer.stats()
            shared.stats.write(*(st[k] for k in STATS_FIELDS))
    finally:
        streamer.stop()
    if streamer.failed.is_set():
        with contextlib.suppress(OSError), lock:
            send_message(out, ERROR, (streamer.error or "failed").encode())
        return 1
    return 0


if __name__ == "__main__":
    with contextlib.suppress(BrokenPipeError):
        sys.exit(main())
