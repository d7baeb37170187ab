"""Outputs never replace inputs: each command refuses, before any work, an output that is one of its
inputs (by path, symbolic or hard link) or another command's results, with one line and exit 2."""

import os
import shutil

import pytest
from conftest import REPO, run_nnosc

from torch_nnosc.workflow.build import build_controller
from torch_nnosc.workflow.checkpoint import save_checkpoint
from torch_nnosc.workflow.config import load_config

PRESET = REPO / "configs" / "puma560" / "nn_observer.yaml"


@pytest.fixture
def checkpoint(tmp_path):
    cfg = load_config("nn_observer", ["controller.compile=false"])
    return save_checkpoint(tmp_path / "base" / "last.pt", build_controller(cfg), cfg, 0, 1)


def _refused(result, *words):
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and "error:" in lines[0], result.stderr
    for word in words:
        assert word in lines[0], lines[0]


@pytest.mark.parametrize("link", ["same path", "symlink", "hard link"])
def test_eval_refuses_a_json_that_is_its_checkpoint(checkpoint, tmp_path, link):
    before = checkpoint.read_bytes()
    target = checkpoint
    if link == "symlink":
        target = tmp_path / "alias.pt"
        target.symlink_to(checkpoint)
    elif link == "hard link":
        target = tmp_path / "hard.pt"
        os.link(checkpoint, target)
    _refused(run_nnosc("eval", "--checkpoint", checkpoint, "--json", target), "--json file", "is the --checkpoint")
    assert checkpoint.read_bytes() == before


def test_eval_refuses_an_out_that_is_trains_run_folder(checkpoint):
    metrics = checkpoint.parent / "metrics.json"
    metrics.write_text('{"passes": []}\n')
    _refused(run_nnosc("eval", "--checkpoint", checkpoint, "--out", checkpoint.parent), "folder of nnosc train")
    assert metrics.read_text() == '{"passes": []}\n'


def test_compare_refuses_a_json_that_is_its_config(tmp_path):
    config = tmp_path / "c.yaml"
    shutil.copy(PRESET, config)
    before = config.read_bytes()
    _refused(run_nnosc("compare", "--config", config, "--json", config), "is the --config")
    assert config.read_bytes() == before


def test_tune_refuses_an_out_that_holds_its_config_under_an_output_name(tmp_path):
    out = tmp_path / "d"
    out.mkdir()
    config = out / "best.yaml"
    shutil.copy(PRESET, config)
    before = config.read_bytes()
    _refused(run_nnosc("tune", "--config", config, "--out", out, "--trials", "1"), "best.yaml in --out", "--config")
    assert config.read_bytes() == before and sorted(p.name for p in out.iterdir()) == ["best.yaml"]


def test_a_json_over_another_checkpoint_or_trains_metrics_is_refused(checkpoint):
    other = checkpoint.parent / "pass_01.pt"
    other.write_bytes(checkpoint.read_bytes())
    _refused(run_nnosc("eval", "--checkpoint", checkpoint, "--json", other), "holds another run's results")
    metrics = checkpoint.parent / "metrics.json"
    metrics.write_text("{}\n")
    _refused(run_nnosc("eval", "--checkpoint", checkpoint, "--json", metrics), "holds another run's results")
    assert metrics.read_text() == "{}\n" and other.read_bytes() == checkpoint.read_bytes()


def test_a_preset_name_is_not_a_file_it_could_overwrite(tmp_path, monkeypatch):
    """``--config nn_observer`` names a preset: a --json of the same name in the current folder is fine."""
    from torch_nnosc._io import refuse_replacing_inputs

    monkeypatch.chdir(tmp_path)
    refuse_replacing_inputs({"--config nn_observer": "nn_observer"}, {"--json file": "nn_observer"})
