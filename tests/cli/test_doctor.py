"""``nnosc doctor``: what a bug report needs, exit 0, and ``--json`` for machines."""

import json

import torch
from conftest import run_nnosc


def test_doctor_prints_versions_the_compiled_step_the_helper_and_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))
    (tmp_path / "kernels").mkdir()
    (tmp_path / "kernels" / "x.pt2").write_bytes(b"0" * 2048)
    result = run_nnosc("doctor")
    assert result.returncode == 0, result.stderr
    out = result.stdout
    for line in ("torch_nnosc", "torch ", "mujoco", "cpu", "compiled step", "C friction helper", "cache"):
        assert line in out, line
    assert torch.__version__ in out and str(tmp_path) in out and "1 compiled steps" in out


def test_doctor_json_reports_why_the_step_would_run_eagerly(tmp_path, monkeypatch):
    from torch_nnosc.compiled import kernel

    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))
    monkeypatch.setenv("CXX", "no-such-compiler-here")
    kernel.compiler.cache_clear()
    try:
        result = run_nnosc("doctor", "--json")
    finally:
        kernel.compiler.cache_clear()
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["torch"] == torch.__version__
    assert report["compiled_step"]["available"] is False
    assert "no-such-compiler-here" in report["compiled_step"]["why_not"]
    cache = report["cache"]
    assert (cache["path"], cache["set_by"], cache["kernels"]) == (str(tmp_path), "TORCH_NNOSC_CACHE", 0)
    assert isinstance(report["friction_helper"]["available"], bool)
