"""``nnosc tune``: a study is one experiment. A rerun with any setting that changes a score is refused
naming the keys, a study nnosc tune did not make is refused before any simulation and left as it was,
seeds are checked and never overflow, and the trials a killed or interrupted run lost are re-queued
(but never a live process's).

Every test replaces the simulation by a recording stand-in (``evaluate=``)."""

import os
import socket
import subprocess
from pathlib import Path

import optuna
import pytest
from conftest import run_nnosc
from optuna.trial import TrialState

from torch_nnosc.errors import TuneError
from torch_nnosc.workflow import tune as tune_module
from torch_nnosc.workflow.config import PerRobot, load_config
from torch_nnosc.workflow.tune import RobotResult, TuneSettings, check_seed, search_space, tune

BASE = ["controller.compile=false", "warmup.seconds=0.3"]
SETTINGS = dict(trials=2, batch=2, params=["l_D"])


def _study(out: Path, name: str = "nn_observer"):
    return optuna.load_study(study_name=name, storage=f"sqlite:///{out / 'study.db'}")


def _per_robot(gain, batch: int) -> list:
    return gain.per_robot if isinstance(gain, PerRobot) else [gain] * batch


class Recorder:
    """Stands in for the simulation: keeps each robot's ``controller.l_D`` and scores it by that gain
    and its Λ1 x."""

    def __init__(self):
        self.l_D: list[float] = []

    def __call__(self, cfg, progress=None):
        B = cfg.run.batch_size
        gains = _per_robot(cfg.controller.l_D, B)
        self.l_D += gains
        lam1 = _per_robot(cfg.controller.lambda_1, B)
        return [RobotResult(False, max_pos_mm=float(g + lam[0])) for g, lam in zip(gains, lam1, strict=True)]


def _tune(out, overrides=(), settings=None, evaluate=None, report=None, **kw):
    cfg = load_config(None, [*BASE, *overrides])
    return tune(cfg, settings or TuneSettings(**SETTINGS), out, evaluate=evaluate or Recorder(), report=report, **kw)


# --- the fingerprint --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "override, key",
    [("plant.payload_mass=5", "plant.payload_mass"), ("networks.hidden=12", "networks.hidden"),
     ("plant.noise_std=1e-4", "plant.noise_std"), ("robot.model=ur5e", "robot.model")],
)  # fmt: skip
def test_a_rerun_with_another_setting_is_refused_naming_the_key(tmp_path, override, key):
    _tune(tmp_path)
    before = len(_study(tmp_path).trials)
    rec = Recorder()
    with pytest.raises(TuneError, match=rf"was created with another {key} \(") as info:
        _tune(tmp_path, [override], evaluate=rec)
    assert str(info.value).count(" here, ") == 1  # that key alone
    assert rec.l_D == [] and len(_study(tmp_path).trials) == before  # refused before any trial


def test_the_same_experiment_resumes_whatever_its_output_settings(tmp_path):
    """Settings that cannot change a score (name, logging, threads) and the base value of a searched gain
    (the trials vary it) do not split a study."""
    _tune(tmp_path)
    same = ["logging.tensorboard=false", "logging.stride=5", "run.threads=2", "controller.l_D=300"]
    _tune(tmp_path, same)
    trials = _study(tmp_path).trials
    assert len(trials) == 4 and all(t.state == TrialState.COMPLETE for t in trials)


def test_the_untouched_half_of_a_vector_gain_is_part_of_the_experiment(tmp_path):
    settings = TuneSettings(trials=1, batch=1, params=["lambda_1_trans"])
    _tune(tmp_path, settings=settings)
    _tune(tmp_path, ["controller.lambda_1=[50, 50, 50, 10, 10, 10]"], settings=settings)  # the searched half
    with pytest.raises(TuneError, match=r"another controller.lambda_1 \("):
        _tune(tmp_path, ["controller.lambda_1=[30, 30, 30, 12, 12, 12]"], settings=settings)


def test_many_differing_keys_are_named_up_to_eight():
    cfg = load_config(None, BASE)
    space = search_space("nn_observer", ["l_D"])
    settings = TuneSettings()
    saved = tune_module._fingerprint(cfg, space, settings)
    plant = ["noise_std=1e-4", "payload_mass=1", "payload_at=0.1", "seed=3", "quantize=false", "friction=false"]
    changes = [f"plant.{k}" for k in [*plant, "friction_smoothing=0.1"]]
    changes += [f"trajectory.{k}" for k in ("size=0.05", "period=3", "ramp=0.5")]
    other = load_config(None, [*BASE, *changes])
    problem = tune_module._fingerprint_problem(saved, tune_module._fingerprint(other, space, settings))
    assert problem.startswith("was created with another plant.friction (false here, true in the study), ")
    assert problem.endswith(" and 2 more") and problem.count(" here, ") == 8


def test_a_study_of_another_version_is_refused(tmp_path, monkeypatch):
    _tune(tmp_path)
    monkeypatch.setattr(tune_module, "_library_version", lambda: "0.99")
    with pytest.raises(TuneError, match=r"was made by nnosc 0\.\d+ \(this is 0\.99\)"):
        _tune(tmp_path)
    monkeypatch.undo()
    study = _study(tmp_path)  # a fingerprint of the old layout (robot name, controller, warm-up, ...)
    study.set_user_attr("nnosc_tune", {"robot": "puma560", "controller": "nn_observer", "space": []})
    rec = Recorder()
    with pytest.raises(TuneError, match="was made by another version of nnosc tune"):
        _tune(tmp_path, evaluate=rec)
    assert rec.l_D == []


def test_the_command_refuses_another_setting_in_one_line(tmp_path):
    """The CLI's config for this study, made by the library; the rerun with a payload is refused (exit 2)."""
    fast = ["controller.compile=false", "warmup.passes=0", "warmup.seconds=0.05"]
    settings = TuneSettings(trials=1, batch=1, passes=None, seconds=None, params=["l_D"])
    tune(load_config(None, fast), settings, tmp_path, evaluate=Recorder(), report=None)
    sets = [a for k in fast for a in ("--set", k)]
    code, _, err = run_nnosc("tune", "--params", "l_D", "--out", tmp_path, "--quiet", *sets,
                             "--set", "plant.payload_mass=5")  # fmt: skip
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert "was created with another plant.payload_mass (5.0 here, 0.0 in the study): " in lines[0]
    assert len(_study(tmp_path).trials) == 1


# --- a study nnosc tune did not make ----------------------------------------------------------
@pytest.mark.parametrize("holds", ["trials", "attributes"])
def test_a_foreign_study_is_refused_before_any_simulation_and_left_as_it_was(tmp_path, holds):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    foreign = optuna.create_study(storage=storage, study_name="nn_observer")
    if holds == "trials":
        foreign.optimize(lambda t: t.suggest_float("x", 0.0, 1.0), n_trials=2)
    else:
        foreign.set_user_attr("owner", "someone else")
    attrs = foreign.user_attrs
    rec = Recorder()
    with pytest.raises(TuneError, match=f"was not made by nnosc tune \\(it has {holds} but no nnosc_tune"):
        _tune(tmp_path, evaluate=rec)
    assert rec.l_D == []
    study = _study(tmp_path)
    assert study.user_attrs == attrs and "nnosc_tune" not in study.user_attrs
    assert len(study.trials) == (2 if holds == "trials" else 0)
    assert not (tmp_path / "trials.csv").exists()


# --- seeds ------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [-1, 2**32, 1.5, True])
def test_a_seed_outside_the_samplers_range_is_refused(tmp_path, seed):
    with pytest.raises(TuneError, match=r"--seed must be an integer from 0 to 4294967295"):
        _tune(tmp_path, settings=TuneSettings(**SETTINGS, seed=seed))
    assert not (tmp_path / "study.db").exists()


@pytest.mark.parametrize("seed", ["-1", "4294967296", "x"])
def test_the_command_refuses_a_bad_seed_in_one_line(tmp_path, seed):
    code, _, err = run_nnosc("tune", "--seed", seed, "--out", tmp_path, "--quiet")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("nnosc tune: error: argument --seed: ")
    assert ("from 0 to 4294967295" if seed != "x" else "expected an integer") in lines[0]
    assert not (tmp_path / "study.db").exists()


def test_the_largest_seed_never_overflows_on_resume(tmp_path):
    assert check_seed(2**32 - 1) == 2**32 - 1
    for existing in (0, 1, 10**6, 10**9):
        seed = tune_module._sampler_seed(2**32 - 1, existing)
        assert 0 <= seed <= 2**32 - 1 and seed == tune_module._sampler_seed(2**32 - 1, existing)
    assert tune_module._sampler_seed(7, 0) == 7 and tune_module._sampler_seed(7, 3) != tune_module._sampler_seed(7, 4)
    settings = TuneSettings(**SETTINGS, seed=2**32 - 1)
    for _ in range(2):  # the resume seeds its sampler from the seed and the 2 trials it finds
        _tune(tmp_path, settings=settings)
    assert len(_study(tmp_path).trials) == 4


# --- trials a killed or interrupted run lost --------------------------------------------------
def _running_trial(out: Path, owner) -> tuple[int, float]:
    """A RUNNING trial with an l_D, as a process that was killed mid-batch leaves it."""
    study = _study(out)
    trial = study.ask()
    value = trial.suggest_float("l_D", 50.0, 900.0, log=True)
    if owner is not None:
        trial.set_user_attr("owner", owner)
    return trial.number, value


def _here(pid: int) -> dict:
    return {**tune_module._owner(), "pid": pid}


def _dead_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


def test_a_trial_left_running_by_a_dead_process_is_failed_and_requeued(tmp_path):
    _tune(tmp_path)
    number, value = _running_trial(tmp_path, _here(_dead_pid()))
    rec, lines = Recorder(), []
    _tune(tmp_path, evaluate=rec, report=lines.append)
    trials = _study(tmp_path).trials
    lost = trials[number]
    assert lost.state == TrialState.FAIL and lost.user_attrs["failure"].startswith("abandoned: process ")
    again = [t for t in trials if t.user_attrs.get("requeued_from") == number]
    assert len(again) == 1 and again[0].state == TrialState.COMPLETE and again[0].params == {"l_D": value}
    assert rec.l_D[0] == value  # simulated first, before any new proposal
    assert f"re-queued 1 trials left running by a process that ended: #{number}" in lines
    assert not [t for t in trials if t.state == TrialState.RUNNING]
    assert tune_module._owner() == {**trials[-1].user_attrs["owner"]}  # each asked trial names its owner


@pytest.mark.parametrize("whose", ["a live process here", "another host", "no owner"])
def test_a_running_trial_of_a_live_or_unknown_owner_is_left_alone(tmp_path, whose):
    _tune(tmp_path)
    live = subprocess.Popen(["sleep", "60"])
    try:
        owner = {
            "a live process here": _here(live.pid),
            "another host": {**_here(_dead_pid()), "host": socket.gethostname() + "-elsewhere"},
            "no owner": None,
        }[whose]
        number, _ = _running_trial(tmp_path, owner)
        lines = []
        _tune(tmp_path, report=lines.append)
    finally:
        live.kill()
        live.wait()
    trials = _study(tmp_path).trials
    assert trials[number].state == TrialState.RUNNING and "failure" not in trials[number].user_attrs
    assert not [t for t in trials if "requeued_from" in t.user_attrs]
    assert [t for t in lines if "left alone" in t] == [
        f"1 trials are running in another process, on another host or without an owner; left alone: #{number}"
    ]
    assert sum(t.state == TrialState.COMPLETE for t in trials) == 4  # the search went on beside it


def test_an_interrupted_start_trial_is_requeued_once(tmp_path):
    def interrupted(cfg, progress=None):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _tune(tmp_path, evaluate=interrupted)
    (start,) = _study(tmp_path).trials[:1]
    assert start.user_attrs == {"start": True, "failure": "interrupted", "owner": tune_module._owner()}
    assert start.state == TrialState.FAIL
    rec = Recorder()
    _tune(tmp_path, evaluate=rec)
    preset = load_config(None, BASE).controller.l_D
    assert rec.l_D[0] == preset  # the base config's gains are simulated after all
    starts = [t for t in _study(tmp_path).trials if t.user_attrs.get("start")]
    assert [(t.state, t.user_attrs.get("requeued_from")) for t in starts] == [
        (TrialState.FAIL, None),
        (TrialState.COMPLETE, start.number),
    ]
    _tune(tmp_path)  # evaluated now: not queued again
    assert sum(bool(t.user_attrs.get("start")) for t in _study(tmp_path).trials) == 2
    assert os.path.exists(tmp_path / "best.yaml")
