"""The suite's cache stamp (tests/precompile.py) says warm only while numba's cache holds the
code the stamp was written for."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests import precompile


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setattr(precompile, "CACHE", tmp_path)
    return tmp_path


def _touch(path: Path, ns: int) -> None:
    path.write_bytes(b"")
    os.utime(path, ns=(ns, ns))


def test_a_stamp_for_these_sources_and_an_older_index_is_warm(cache: Path) -> None:
    _touch(cache / "law.vehicle_steps-1.py311.nbi", 1_000)
    precompile._stamp("bench").write_text(precompile._key())
    assert precompile.is_warm("bench")


def test_an_index_written_after_the_stamp_is_cold(cache: Path) -> None:
    """An edit compiled and undone: the sources match the stamp, the cache holds the edit."""
    stamp = precompile._stamp("bench")
    stamp.write_text(precompile._key())
    t = stamp.stat().st_mtime_ns
    _touch(cache / "link.link_send-50.py311.nbi", t + 1_000_000)
    assert not precompile.is_warm("bench")


def test_no_stamp_or_another_key_is_cold(cache: Path) -> None:
    assert not precompile.is_warm("live")
    precompile._stamp("live").write_text("another hash numba 0 python 0\n")
    assert not precompile.is_warm("live")
