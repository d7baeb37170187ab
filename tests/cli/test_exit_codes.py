"""Exit codes that tell cases apart: 2 bad input, 1 a run that diverged, 3 an internal error (one line,
the traceback in a file), never Python's bare traceback with status 1."""

from pathlib import Path

from conftest import run_nnosc

from torch_nnosc import cli
from torch_nnosc.errors import DivergenceError


def test_an_internal_error_is_one_line_exit_3_and_its_traceback_is_kept(monkeypatch):
    def broken(args):
        raise ZeroDivisionError("a bug of the library\nsecond line")

    monkeypatch.setattr(cli, "cmd_doctor", broken)
    result = run_nnosc("doctor")
    assert result.returncode == cli.EXIT_INTERNAL == 3
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "nnosc doctor: internal error: ZeroDivisionError: a bug of the library ("
    )
    log = Path(lines[0].split("traceback in ", 1)[1].split(";", 1)[0])
    try:
        text = log.read_text()
        assert "Traceback (most recent call last)" in text and "def broken" not in text and "second line" in text
        assert "in broken" in text  # the frame that raised
    finally:
        log.unlink()


def test_a_divergence_error_exits_1_not_2(monkeypatch):
    def diverges(args):
        raise DivergenceError("the logged circle run diverged")

    monkeypatch.setattr(cli, "cmd_doctor", diverges)
    result = run_nnosc("doctor")
    assert result.returncode == cli.EXIT_DIVERGED == 1
    assert result.stderr.strip() == "nnosc doctor: error: the logged circle run diverged"
