"""The re-execution with glibc's larger per-thread cache, in real child processes."""

import os
import subprocess
import sys

import pytest

from torch_nnosc import _malloc

pytestmark = pytest.mark.skipif(not _malloc._glibc(), reason="glibc only")

# prints its pid before and after the call: a re-execution prints it twice, and the same pid both times
CHILD = (
    "import os; print('pid', os.getpid(), flush=True); "
    "from torch_nnosc._malloc import exec_with_tuned_malloc; exec_with_tuned_malloc(); "
    "print('tunables', os.environ.get('GLIBC_TUNABLES'))"
)


def _child(**env):
    base = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", _malloc.OPT_OUT)}
    proc = subprocess.run(
        [sys.executable, "-c", CHILD], env={**base, **env}, capture_output=True, text=True, timeout=60, check=True
    )
    lines = proc.stdout.splitlines()
    pids = [line for line in lines if line.startswith("pid")]
    return pids, lines[-1].removeprefix("tunables ")


def test_reexecutes_once_in_the_same_process_with_the_cache_enlarged():
    pids, tunables = _child()
    assert len(pids) == 2 and pids[0] == pids[1]
    assert tunables == _malloc.TUNABLE


def test_keeps_the_users_tunables_and_adds_the_cache():
    pids, tunables = _child(GLIBC_TUNABLES="glibc.malloc.mxfast=0")
    assert len(pids) == 2 and tunables == f"glibc.malloc.mxfast=0:{_malloc.TUNABLE}"


@pytest.mark.parametrize(
    "env", [{"GLIBC_TUNABLES": "glibc.malloc.tcache_count=7"}, {_malloc.OPT_OUT: "0"}], ids=["users-cache", "opt-out"]
)
def test_leaves_the_process_alone(env):
    pids, tunables = _child(**env)
    assert len(pids) == 1
    assert tunables == env.get("GLIBC_TUNABLES", "None")


def test_the_command_line_is_tuned_and_a_call_from_python_is_not(monkeypatch):
    from torch_nnosc import cli

    calls = []
    monkeypatch.setattr(cli, "exec_with_tuned_malloc", lambda: calls.append(1))
    monkeypatch.setattr(sys, "argv", ["nnosc", "train", "--no-such-option"])
    for argv in (None, ["train", "--no-such-option"]):
        with pytest.raises(SystemExit):
            cli.main(argv)
    assert calls == [1]
    for help_argv in (["nnosc"], ["nnosc", "--help"], ["nnosc", "train", "-h"]):  # help stays one interpreter start
        monkeypatch.setattr(sys, "argv", help_argv)
        with pytest.raises(SystemExit):
            cli.main()
    assert calls == [1]
