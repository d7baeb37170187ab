"""_native: the C helpers compile once into the cache, keyed by source and caller, atomically."""

from pathlib import Path

import mujoco
import pytest

from torch_nnosc.sim import _native

INCLUDE = [Path(mujoco.__file__).parent / "include"]  # the plant's helper includes MuJoCo's headers


def test_built_once_into_the_cache_and_reused(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))
    first = _native.build("plant", INCLUDE)
    if first is None:
        pytest.skip("no C compiler")
    assert first.parent == tmp_path and first.name.startswith("nnosc_plant_") and first.suffix == ".so"
    mtime = first.stat().st_mtime_ns
    assert _native.build("plant", INCLUDE) == first and first.stat().st_mtime_ns == mtime  # not rebuilt
    other = _native.build("plant", INCLUDE, key="another caller")
    assert other is not None and other != first  # the caller's key is part of the name
    assert not list(tmp_path.glob("*.so.tmp*")) and not [
        p for p in tmp_path.iterdir() if not p.name.startswith("nnosc_")
    ]


def test_a_helper_that_does_not_compile_gives_none(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    assert _native.build("plant", INCLUDE) is None
    assert list(tmp_path.iterdir()) == []  # no half-written library left behind


def test_no_compiler_gives_none(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    assert _native.build("plant", INCLUDE) is None
    assert list(tmp_path.iterdir()) == []


def test_a_library_that_does_not_load_gives_none(monkeypatch, tmp_path):
    """A damaged cached library (or another machine's) is unavailable, not an error."""
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))
    path = _native.build("plant", INCLUDE, key="damaged")
    if path is None:
        pytest.skip("no C compiler")
    path.write_bytes(b"not a shared library")
    monkeypatch.setattr(_native, "_LOADED", {})
    assert _native.load("plant", INCLUDE, key="damaged") is None


def test_loaded_once_per_name_and_key(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))
    monkeypatch.setattr(_native, "_LOADED", {})
    first = _native.load("plant", INCLUDE)
    if first is None:
        pytest.skip("no C compiler")
    assert _native.load("plant", INCLUDE) is first
    assert _native.load("plant", INCLUDE, key="other") is not first


def test_the_library_is_readable_by_others(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))
    path = _native.build("plant", INCLUDE)
    if path is None:
        pytest.skip("no C compiler")
    assert path.stat().st_mode & 0o755 == 0o755


def test_a_malformed_cc_gives_none(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", '"gcc')  # no closing quotation
    assert _native.build("plant", INCLUDE) is None
