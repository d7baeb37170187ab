"""Outputs never replace inputs: each command refuses, before any work, an output that is one of its
inputs (by path, symbolic or hard link) or another command's results, with one line and exit 2."""

import os
import shutil

import pytest
from conftest import FAST_CLI, REPO, run_nnosc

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
    _refused(run_nnosc("eval", "--checkpoint", checkpoint, "--json", other), "folder of nnosc train")
    metrics = checkpoint.parent / "metrics.json"
    metrics.write_text("{}\n")
    _refused(run_nnosc("eval", "--checkpoint", checkpoint, "--json", metrics), "folder of nnosc train")
    assert metrics.read_text() == "{}\n" and other.read_bytes() == checkpoint.read_bytes()


def test_a_preset_name_is_not_a_file_it_could_overwrite(tmp_path, monkeypatch):
    """``--config nn_observer`` names a preset: a --json of the same name in the current folder is fine."""
    from torch_nnosc._io import claim_outputs

    monkeypatch.chdir(tmp_path)
    claim_outputs("nnosc compare", {"--config nn_observer": "nn_observer"}, {"--json file": "nn_observer"})


# --- nothing of an earlier run is replaced unless the user asks (--overwrite) -------------------------------
FAST = FAST_CLI


def test_a_second_eval_into_the_same_folder_needs_overwrite(checkpoint, tmp_path):
    out = tmp_path / "ev"
    assert run_nnosc("eval", "--checkpoint", checkpoint, "--out", out, *FAST).returncode == 0
    first = (out / "metrics.json").read_bytes()
    _refused(run_nnosc("eval", "--checkpoint", checkpoint, "--out", out, *FAST), "metrics.json", "--overwrite")
    assert (out / "metrics.json").read_bytes() == first
    assert run_nnosc("eval", "--checkpoint", checkpoint, "--out", out, "--overwrite", *FAST).returncode == 0


def test_compare_and_identify_keep_an_existing_output(checkpoint, tmp_path):
    json_path = tmp_path / "table.json"
    json_path.write_text("{}\n")
    _refused(run_nnosc("compare", "--controllers", "lagrangian", "--json", json_path, *FAST), "--overwrite")
    assert json_path.read_text() == "{}\n"
    identified = tmp_path / "identified.pt"
    identified.write_bytes(checkpoint.read_bytes())
    _refused(run_nnosc("identify", "--checkpoint", checkpoint, "--out", identified, *FAST), "--overwrite")
    assert identified.read_bytes() == checkpoint.read_bytes()


def test_train_overwrite_starts_again_and_leaves_nothing_of_the_earlier_run(tmp_path):
    out = tmp_path / "run"
    assert run_nnosc("train", "--out", out, *FAST, "--set", "warmup.passes=2").returncode == 0
    assert (out / "pass_02.pt").is_file()
    _refused(run_nnosc("train", "--out", out, *FAST), "--resume", "--overwrite")
    assert run_nnosc("train", "--out", out, "--overwrite", *FAST).returncode == 0
    assert sorted(p.name for p in out.glob("*.pt")) == ["last.pt", "pass_01.pt"]


def test_metrics_json_never_lists_a_good_pass_that_last_pt_does_not_hold(tmp_path, monkeypatch):
    """The second pass's checkpoint write fails (a kill or a full disk at that moment): metrics.json,
    written after it, still describes what last.pt holds."""
    import json

    from torch_nnosc.workflow import checkpoint as module

    real, calls = module.save_checkpoint, []

    def failing_on_pass_2(path, *args, **kwargs):
        calls.append(path)
        if args[2] == 1:  # pass_index of the second pass
            raise OSError(28, "No space left on device", str(path))
        return real(path, *args, **kwargs)

    monkeypatch.setattr(module, "save_checkpoint", failing_on_pass_2)
    out = tmp_path / "run"
    result = run_nnosc("train", "--out", out, *FAST, "--set", "warmup.passes=2")
    assert result.returncode == 2 and "No space left" in result.stderr, result.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert len(metrics["passes"]) == 1 and metrics["last_pt_pass"] == 1
    import torch

    assert torch.load(out / "last.pt", weights_only=True)["pass_index"] == 0


def test_tune_keeps_another_studys_outputs_and_goes_on_with_its_own(tmp_path):
    """An out folder holding study A's outputs: a search of study B is refused before anything (exit 2,
    --overwrite named); study A's own rerun may rewrite them."""
    import json

    from torch_nnosc.cli import _same_study

    out = tmp_path / "d"
    out.mkdir()
    (out / "trials.csv").write_text("number,state\n0,COMPLETE\n")
    (out / "best.json").write_text(json.dumps({"study": "A"}))
    _refused(run_nnosc("tune", "--study", "B", "--out", out, "--trials", "1", *FAST), "--overwrite")
    assert (out / "trials.csv").read_text() == "number,state\n0,COMPLETE\n"
    assert _same_study(out, "A", None) and not _same_study(out, "B", None)
    (out / "best.json").unlink()  # no trial completed yet: the default storage in the folder is the study's
    assert not _same_study(out, "A", None)
    (out / "study.db").write_bytes(b"")
    assert _same_study(out, "A", None) and not _same_study(out, "A", "sqlite:///elsewhere.db")


def test_train_overwrite_that_is_refused_keeps_the_earlier_run(tmp_path):
    """The earlier run is removed only once every check of the new one has passed."""
    out = tmp_path / "run"
    assert run_nnosc("train", "--out", out, *FAST).returncode == 0
    before = sorted(p.name for p in out.iterdir())
    refused = run_nnosc("train", "--out", out, "--overwrite", *FAST, "--set", "trajectory.center_offset=[5, 0, 0]")
    assert refused.returncode == 2 and "workspace" in refused.stderr, refused.stderr
    assert sorted(p.name for p in out.iterdir()) == before


def test_a_new_file_beside_a_runs_results_is_allowed_and_its_own_results_never(tmp_path):
    from torch_nnosc._io import claim_outputs
    from torch_nnosc.errors import OutputError

    train = tmp_path / "t"
    train.mkdir()
    for name in ("last.pt", "metrics.json", "pass_01.pt", "identified.pt"):
        (train / name).write_bytes(b"x")
    writes = {"--out checkpoint": train / "identified.pt"}  # identify's default output, of an earlier identify
    with pytest.raises(OutputError, match="--overwrite"):
        claim_outputs("nnosc identify", {}, writes, checkpoints=list(writes))
    claim_outputs("nnosc identify", {}, writes, overwrite=True, checkpoints=list(writes))
    with pytest.raises(OutputError, match="result in a folder of nnosc train"):
        claim_outputs("nnosc identify", {}, {"--out checkpoint": train / "pass_01.pt"}, overwrite=True)


def test_a_models_sidecar_is_an_input_no_output_replaces(tmp_path):
    from arm_files import BENT_HOME, six_joint_urdf, write_sidecar

    arm = six_joint_urdf(tmp_path / "arm.urdf")
    side = write_sidecar(arm, f"home: {BENT_HOME}\n")
    before = side.read_bytes()
    result = run_nnosc("compare", "--robot", arm, "--json", side, "--overwrite", *FAST)
    _refused(result, "is the --robot's sidecar")
    assert side.read_bytes() == before
