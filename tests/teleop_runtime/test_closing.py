"""``finish``: the end of a process whose shutdown is done. It leaves with the code asked for,
at once (the interpreter's finalization skipped: a thread still running is not waited for),
and what the process printed or logged before it is not lost."""

from __future__ import annotations

import subprocess
import sys
import time

SCRIPT = """
import logging, sys, threading, time
from teleop_runtime.closing import finish

logging.basicConfig(stream=sys.stderr, format="%(message)s", level=logging.INFO)
threading.Thread(target=time.sleep, args=(60,)).start()  # not a daemon: exit() would wait
print("partial line, no newline", end="")  # stdout is a pipe: block-buffered
logging.getLogger("t").info("logged before the end")
finish(3)
"""


def test_finish_exits_with_its_code_at_once_and_loses_nothing() -> None:
    start = time.monotonic()
    p = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=30)
    took = time.monotonic() - start
    assert p.returncode == 3, p.stderr
    assert took < 20, took  # the sleeping thread was not waited for (60 s)
    assert p.stdout == "partial line, no newline"
    assert "logged before the end" in p.stderr
