"""``with resource:`` for the objects that hold a device, a file or a session, and child
processes that do not outlive their parent."""

from __future__ import annotations

import os
import signal
import sys
from types import TracebackType
from typing import Self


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
        # already handed to init (or a subreaper), and would run on with no one to stop it
        if os.getppid() != parent or parent == 1:
            os._exit(1)
