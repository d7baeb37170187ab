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


# --- temporaries a kill left behind -----------------------------------------------------------------
def _dead_pid() -> int:
    import subprocess

    child = subprocess.Popen(["true"])
    child.wait()
    return child.pid


def test_a_killed_writers_temporary_is_swept_and_a_live_ones_kept(tmp_path):
    import subprocess
    import sys

    from torch_nnosc._io import _host, sweep_temporaries

    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        dead = tmp_path / f".last.pt.{_host()}-{_dead_pid()}.ab_c1.tmp"
        alive = tmp_path / f".last.pt.{_host()}-{live.pid}.ab_c2.tmp"
        other_host = tmp_path / f".last.pt.00000000-{_dead_pid()}.ab_c3.tmp"
        mine = tmp_path / "notes.tmp"  # not one of ours
        for path in (dead, alive, other_host, mine):
            path.write_text("x")
        assert sweep_temporaries(tmp_path) == [dead]
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in (alive, other_host, mine))
    finally:
        live.kill()
        live.wait()


def test_a_sigkill_during_a_save_leaves_a_temporary_that_the_next_start_removes(tmp_path):
    """The writer is SIGKILLed inside atomic_write (after the temporary exists, before the rename):
    the old file is intact, and the next command's ensure_dir of that folder sweeps the leftover."""
    import signal
    import subprocess
    import sys
    import time

    target = tmp_path / "last.pt"
    target.write_text("old")
    go = tmp_path / "go"
    code = (
        "import time\n"
        "from torch_nnosc._io import atomic_write\n"
        "def write(fh):\n"
        "    fh.write(b'half'); fh.flush()\n"
        f"    open({str(go)!r}, 'w').close()\n"
        "    time.sleep(60)\n"
        f"atomic_write({str(target)!r}, write)\n"
    )
    child = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 60
        while not go.exists():
            assert time.monotonic() < deadline and child.poll() is None, "the writer never started writing"
            time.sleep(0.05)
        child.send_signal(signal.SIGKILL)
        child.wait()
    finally:
        if child.poll() is None:
            child.kill()
    go.unlink()
    left = [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    assert len(left) == 1 and left[0].startswith(".last.pt."), left
    assert target.read_text() == "old"
    ensure_dir(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]


# --- claim_outputs: the one check of what a command writes ---------------------------------------------
def test_an_existing_output_needs_overwrite_and_an_input_is_never_replaced(tmp_path):
    from torch_nnosc._io import claim_outputs

    config, out = tmp_path / "c.yaml", tmp_path / "result.json"
    config.write_text("x: 1\n")
    claim_outputs("nnosc compare", {"--config": config}, {"--json file": out})  # nothing there yet
    out.write_text("{}")
    with pytest.raises(OutputError, match="result.json exists: nnosc compare replaces no earlier output.*--overwrite"):
        claim_outputs("nnosc compare", {"--config": config}, {"--json file": out})
    claim_outputs("nnosc compare", {"--config": config}, {"--json file": out}, overwrite=True)
    claim_outputs("nnosc compare", {"--config": config}, {"--json file": out}, own=[out])
    with pytest.raises(OutputError, match="is the --config"):
        claim_outputs("nnosc compare", {"--config": config}, {"--json file": config}, overwrite=True)


def test_another_commands_folder_and_a_checkpoint_are_refused_even_with_overwrite(tmp_path):
    from torch_nnosc._io import claim_outputs, run_folder_kind

    train = tmp_path / "train"
    train.mkdir()
    (train / "last.pt").write_bytes(b"pt")
    (train / "metrics.json").write_text("{}")
    assert run_folder_kind(train) == "nnosc train" and run_folder_kind(tmp_path) is None
    with pytest.raises(OutputError, match="folder of nnosc train"):
        claim_outputs("nnosc eval", {}, {"metrics.json in --out": train / "metrics.json"}, overwrite=True)
    claim_outputs("nnosc eval", {}, {"metrics.json in --out": train / "eval" / "metrics.json"})
    lone = tmp_path / "weights.pt"
    lone.write_bytes(b"pt")
    with pytest.raises(OutputError, match="is a checkpoint"):
        claim_outputs("nnosc eval", {}, {"--json file": lone}, overwrite=True)
    claim_outputs("nnosc identify", {}, {"--out checkpoint": lone}, overwrite=True, checkpoints=["--out checkpoint"])
    data = tmp_path / "data"
    data.mkdir()
    with pytest.raises(OutputError, match="inside the recording folder"):
        claim_outputs("nnosc replay", {"recording folder": data}, {"figure": data / "a.png"})
