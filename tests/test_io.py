"""Atomic writes and output checks: a failed write leaves the old file and no temporary file."""

import json
import os

import pytest

from torch_nnosc._io import (
    atomic_write,
    atomic_write_json,
    atomic_write_text,
    cache_dir,
    ensure_dir,
    ensure_file_target,
)
from torch_nnosc.errors import OutputError


def test_atomic_write_replaces_the_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "out.txt"
    atomic_write_text(target, "one")
    atomic_write_text(target, "two")
    assert target.read_text() == "two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_a_failing_writer_keeps_the_previous_file(tmp_path):
    target = tmp_path / "out.bin"
    atomic_write_text(target, "good")

    def broken(fh):
        fh.write(b"half")
        raise RuntimeError("disk gone")

    with pytest.raises(RuntimeError, match="disk gone"):
        atomic_write(target, broken)
    assert target.read_text() == "good"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]


def test_json_that_cannot_be_serialised_fails_before_touching_the_file(tmp_path):
    target = tmp_path / "m.json"
    atomic_write_json(target, {"a": 1.5})
    circular: dict = {}
    circular["self"] = circular
    with pytest.raises(ValueError, match="[Cc]ircular"):
        atomic_write_json(target, circular)
    assert json.loads(target.read_text()) == {"a": 1.5}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_output_checks_name_the_problem(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="is not a folder"):
        ensure_dir(tmp_path / "file")
    with pytest.raises(OutputError, match="is a folder"):
        ensure_file_target(tmp_path)
    assert ensure_dir(tmp_path / "a" / "b").is_dir()


def test_a_folder_below_a_file_is_refused_before_any_work(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="cannot write"):
        ensure_dir(tmp_path / "file" / "sub")
    with pytest.raises(OutputError):
        atomic_write_text(tmp_path / "file" / "out.json", "{}")


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path / "c"))
    assert cache_dir() == tmp_path / "c"


def test_the_test_session_caches_kernels_outside_the_home_folder():
    """conftest points the whole session (and every subprocess it starts) at a temporary cache:
    no test compiles into the user's ~/.cache/torch_nnosc."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from conftest import kernel_cache_dir

    assert cache_dir() == kernel_cache_dir()
    home_cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "torch_nnosc"
    assert cache_dir().resolve() != home_cache.resolve()
    code = "from torch_nnosc._io import cache_dir; print(cache_dir())"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env={**os.environ})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(kernel_cache_dir())


@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_follow_the_umask(tmp_path, umask, mode):
    from torch_nnosc._io import atomic_write_text

    old = os.umask(umask)
    try:
        path = atomic_write_text(tmp_path / "out.txt", "x")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == mode
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
