"""The compiled code's disk cache is keyed on every module with compiled code (teleop_core.jit)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import teleop_core
from teleop_core import jit, law, sim


def test_every_module_with_compiled_code_is_in_the_cache_key() -> None:
    here = Path(teleop_core.__file__).parent
    compiled = {
        p.name
        for p in here.glob("*.py")
        if re.search(r"^(@jit|@_jit|_jit = jit)", p.read_text(), re.MULTILINE)
    }
    assert compiled <= set(jit.COMPILED_MODULES)
    # numba's own decorator would bypass the key
    direct = [
        p.name for p in here.rglob("*.py") if p.name != "jit.py" and "numba.njit" in p.read_text()
    ]
    assert not direct
    assert {"law.py", "sim.py", "link.py"} <= compiled


def test_the_cache_key_holds_the_sources_hash() -> None:
    for fn in (sim.run_steps, law.operator_step, law.vehicle_step):
        cache = fn._cache
        assert isinstance(cache, jit._SourcesCache)
        sig = fn.signatures[0] if fn.signatures else ()
        key = cache._index_key(sig, fn.targetctx.codegen())
        assert key[-1] == jit.SOURCES_HASH


def test_the_hash_changes_with_any_compiled_source(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    here = Path(jit.__file__).parent
    for name in jit.COMPILED_MODULES:
        (tmp_path / name).write_bytes((here / name).read_bytes())
    monkeypatch.setattr(jit, "__file__", str(tmp_path / "jit.py"))
    assert jit._sources_hash() == jit.SOURCES_HASH
    for name in jit.COMPILED_MODULES:
        path = tmp_path / name
        text = path.read_bytes()
        path.write_bytes(text + b"\n")
        assert jit._sources_hash() != jit.SOURCES_HASH, name
        path.write_bytes(text)
