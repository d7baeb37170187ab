"""A step that cannot be compiled is never silent: the command's first line says it runs eagerly
and why, once."""

from conftest import run_nnosc

from torch_nnosc.compiled import kernel


def test_without_a_compiler_the_first_line_says_the_step_runs_eagerly(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))
    monkeypatch.setenv("CXX", "no-such-compiler-here")
    kernel.compiler.cache_clear()
    try:
        result = run_nnosc("compare", "--controllers", "lagrangian", "--passes", "1", "--seconds", "0.1", "--quiet")
    finally:
        kernel.compiler.cache_clear()
    assert result.returncode == 0, result.stderr
    lines = result.stderr.splitlines()
    assert lines[0] == (
        "the control step runs eagerly (about 70x slower): no C++ compiler: 'no-such-compiler-here' is not on PATH "
        "(set CXX)"
    )
    assert sum("runs eagerly" in line for line in lines) == 1 and "RuntimeWarning" not in result.stderr
    assert not list(tmp_path.rglob("*.pt2"))
