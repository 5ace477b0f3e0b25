"""``with resource:`` for the objects that hold a device, a file or a session, child
processes that do not outlive their parent, and the end of a process whose shutdown is done."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
from types import TracebackType
from typing import NoReturn, Self


class ClosesOnExit:
    """Mixin: ``with obj:`` returns ``obj`` and calls ``obj.close()`` on the way out, whatever
    happened inside. The class provides ``close()`` (idempotent)."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class SignalFlag:
    """A signal handler that only records the signal, for a main thread that polls it.

    A handler runs in the main thread between two of its bytecodes, possibly while that thread
    is inside a lock (an ``Event``'s own, in the middle of its ``wait``): a handler that sets
    that ``Event`` then waits for itself forever. Setting an attribute takes no lock."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum: int, frame: object) -> None:
        self.signum = signum

    def __bool__(self) -> bool:
        return self.signum is not None


def die_with_parent() -> None:
    """``preexec_fn`` for a child process: ask Linux to SIGTERM it when its parent dies, even by
    SIGKILL, so a station or a car never outlives the demo or the benchmark that started it (the
    station then stops the car on its way out)."""
    if sys.platform.startswith("linux"):
        import ctypes

        parent = os.getppid()
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGTERM)
        # a parent that died before the request took effect sends nothing: the child was
        # already handed to init (or a subreaper), and would run on with no one to stop it.
        # (A parent that is itself pid 1, as in a container without an init, is a parent.)
        if os.getppid() != parent:
            os._exit(1)


def finish(code: int) -> NoReturn:
    """End the process with ``code`` once its own shutdown is done (the car stopped, files and
    zenoh closed): flush the log and the standard streams, then leave without the interpreter's
    finalization (``os._exit``).

    During finalization a daemon thread that comes back from native code (a zenoh receiver or
    query, a native library's own thread calling back) is ended by the interpreter with
    ``pthread_exit``, and a native frame that swallows that unwind aborts the whole process:
    SIGABRT, "FATAL: exception not rethrown", after a clean stop. A process whose work is done
    has nothing left for finalization to do."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # closed, or its reader gone
            stream.flush()
    os._exit(code)
