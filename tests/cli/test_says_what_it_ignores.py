"""The command line says what it ignores (issue 25, item 6): a ``--set`` the command does not read, a
config of another robot, a config that ``--controllers`` leaves unused, each in one warning line;
``eval`` records the batch it ran."""

import json
import shutil

import pytest
from conftest import FAST_CLI, REPO, run_nnosc

from torch_nnosc.workflow.build import build_controller
from torch_nnosc.workflow.checkpoint import save_checkpoint
from torch_nnosc.workflow.config import load_config

FAST = FAST_CLI


@pytest.fixture
def checkpoint(tmp_path):
    cfg = load_config("nn_observer", ["controller.compile=false"])
    return save_checkpoint(tmp_path / "base" / "last.pt", build_controller(cfg), cfg, 0, 1)


def _warnings(stderr: str, needle: str) -> list[str]:
    return [line for line in stderr.splitlines() if needle in line]


def test_eval_says_it_does_not_read_the_batch_size_and_records_what_ran(checkpoint, tmp_path):
    out = tmp_path / "ev"
    result = run_nnosc("eval", "--checkpoint", checkpoint, "--out", out, *FAST, "--set", "run.batch_size=3")
    assert result.returncode == 0, result.stderr
    assert len(_warnings(result.stderr, "--set run.batch_size=3: nnosc eval does not read run.batch_size")) == 1
    assert json.loads((out / "metrics.json").read_text())["config"]["run"]["batch_size"] == 1


def test_train_says_it_does_not_use_the_safety_or_identify_sections_but_saves_them(tmp_path):
    result = run_nnosc(
        "train", "--out", tmp_path / "t", *FAST, "--set", "safety.deadline=0.05", "--set", "identify.seconds=3"
    )
    assert result.returncode == 0, result.stderr
    assert len(_warnings(result.stderr, "nnosc train does not use safety; it is saved with the config")) == 1
    assert len(_warnings(result.stderr, "nnosc train does not use identify; it is saved with the config")) == 1


def test_a_config_of_another_robot_is_said_once(tmp_path):
    config = tmp_path / "puma_best.yaml"
    shutil.copy(REPO / "configs" / "puma560" / "nn_observer.yaml", config)
    assert "model: puma560" in config.read_text()
    result = run_nnosc("train", "--config", config, "--robot", "ur5e", "--out", tmp_path / "t", *FAST)
    assert result.returncode == 0, result.stderr
    lines = _warnings(result.stderr, "names robot.model puma560; --robot ur5e replaces it")
    assert len(lines) == 1, result.stderr


def test_a_config_that_controllers_leaves_unused_is_said(tmp_path):
    config = tmp_path / "best.yaml"
    shutil.copy(REPO / "configs" / "puma560" / "nn_observer.yaml", config)
    result = run_nnosc("compare", "--config", config, "--controllers", "lagrangian", *FAST)
    assert result.returncode == 0, result.stderr
    lines = _warnings(result.stderr, "which --controllers lagrangian does not run; it has no effect")
    assert len(lines) == 1 and str(config) in lines[0], result.stderr


def test_a_path_whose_period_is_short_is_checked_at_its_own_period():
    """A circle of period 0.2 s is sampled every 4 ms, not every check_dt = 10 ms (which would see
    only 20 points of it): the check's samples follow the path."""
    from torch_nnosc.model.kinematics import Kinematics
    from torch_nnosc.workflow import build

    seen = {}
    real = build.validate_trajectory

    def spy(traj, kin, horizon, home, *, check_dt):
        seen["check_dt"] = check_dt
        return real(traj, kin, horizon, home, check_dt=check_dt)

    cfg = load_config(None, ["trajectory.period=0.2"])
    kin = Kinematics(cfg.robot.model)
    mp = pytest.MonkeyPatch()
    try:
        mp.setattr(build, "validate_trajectory", spy)
        build.build_trajectory(cfg, kin, 1.0)
    finally:
        mp.undo()
    assert seen["check_dt"] == pytest.approx(0.2 / 50)
