"""The live benchmarks' ``--json FILE``: checked before a run starts (a run can take minutes,
and a path in a missing directory would only fail at its end) and written the same way."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any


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
