"""What the live benchmarks' command lines share: the loop rate argument, and ``--json FILE``,
checked before a run starts (a run can take minutes, and a path in a missing directory would
only fail at its end) and written the same way."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from teleop_core.params import LOOP_RATE_HZ
from teleop_runtime.argtypes import bounded_float


def add_rate_and_json(p: argparse.ArgumentParser, rate_help: str) -> None:
    """``--rate HZ`` (in [1, the loop rate's bound], the loop rate's default) and ``--json``."""
    p.add_argument(
        "--rate",
        type=bounded_float("--rate", 1, LOOP_RATE_HZ.upper, low_open=False),
        default=LOOP_RATE_HZ.default,
        help=rate_help,
    )
    p.add_argument("--json", type=Path, help="write the figures to this file")


def json_path_ok(prog: str, path: Path | None) -> bool:
    """False, with the reason on stderr, when ``path`` is in a directory that does not exist
    (the caller exits 2)."""
    if path is not None and not path.parent.exists():
        print(f"{prog}: --json: no directory {path.parent}", file=sys.stderr)
        return False
    return True


def write_json(path: Path | None, doc: Any) -> None:
    """``doc`` as indented JSON in ``path``, if one was given."""
    if path is not None:
        path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
