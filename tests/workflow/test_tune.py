"""``nnosc tune``: the search-space table, candidates refused by the stability products before any
simulation, one batch config per B trials with each trial scored by its own robot, best.yaml,
resuming, two processes on one storage, Ctrl-C and the command's exit codes.

Most tests replace the simulation by a recording stand-in (``evaluate=``); one compares a real
batch with single-robot runs, and the command-line tests run tiny real batches."""

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from conftest import run_nnosc
from optuna.trial import TrialState

from torch_nnosc.control.specs import stability_products
from torch_nnosc.errors import TuneError
from torch_nnosc.workflow import tune as tune_module
from torch_nnosc.workflow.config import PerRobot, load_config
from torch_nnosc.workflow.tune import (
    SEARCH_SPACES,
    Objective,
    RobotResult,
    SearchParam,
    TuneSettings,
    candidate_problem,
    evaluate_batch,
    parse_range,
    search_space,
    tune,
    with_gains,
)

FAST = ["--quiet", "--set", "controller.compile=false", "--set", "warmup.passes=0", "--set", "warmup.seconds=0.05"]


@pytest.fixture(scope="module")
def base():
    return load_config(None, ["controller.compile=false", "warmup.seconds=0.3"])


def _study(out: Path, name: str = "nn_observer"):
    return optuna.load_study(study_name=name, storage=f"sqlite:///{out / 'study.db'}")


class Recorder:
    """Stands in for :func:`evaluate_batch`: records each batch config and scores robot b by its own
    per-robot ``controller.lambda_2`` (so a trial's value says which robot it was given). The hand-over's
    re-runs (one robot, plain gains) are kept apart, in ``confirmations``, and are ok."""

    def __init__(self, diverge=()):
        self.configs, self.confirmations, self.diverge = [], [], set(diverge)

    def __call__(self, cfg, progress=None):
        lam2 = cfg.controller.lambda_2
        if not isinstance(lam2, PerRobot):
            self.confirmations.append(cfg)
            return [RobotResult(False, max_pos_mm=float(lam2))]
        self.configs.append(cfg)
        values = lam2.per_robot
        out = []
        for b, v in enumerate(values):
            index = sum(c.run.batch_size for c in self.configs[:-1]) + b
            if index in self.diverge:
                out.append(RobotResult(True, message="diverged in warm-up pass 1/2: test"))
            else:
                out.append(RobotResult(False, max_pos_mm=float(v)))
        return out


# --- the search space -------------------------------------------------------------------------
def test_every_parameter_of_the_table_is_a_key_of_its_controller_and_holds_the_preset():
    """Each row names a config key of its controller type, and the preset's value lies in its range."""
    for kind, space in SEARCH_SPACES.items():
        cfg = load_config(kind)
        assert len({p.name for p in space}) == len(space)
        start = tune_module._start_values(cfg, space)
        for p in space:
            tune_module._base(cfg, p.key)  # resolves
            assert p.low <= start[p.name] <= p.high, (kind, p.name)
            assert p.log  # every searched gain spans decades
        assert candidate_problem(cfg, space, start) is None


def test_search_space_validation_errors():
    assert [p.name for p in search_space("nn_observer", ["l_D", "F_g"])] == ["l_D", "F_g"]  # table order
    assert search_space("nn_filtered", ranges={"filter_cutoff_hz": (50, 60)})[2].low == 50
    with pytest.raises(TuneError, match="unknown search parameter 'lam' for nn_observer .*known: lambda_1_trans"):
        search_space("nn_observer", ["lam"])
    with pytest.raises(TuneError, match="unknown search parameter 'nope'"):
        search_space("nn_observer", ranges={"nope": (1, 2)})
    with pytest.raises(TuneError, match=r"F_M: empty range \[5, 5\]"):
        search_space("nn_observer", ranges={"F_M": (5, 5)})
    with pytest.raises(TuneError, match="F_M: low must be > 0"):
        search_space("nn_observer", ranges={"F_M": (0, 5)})
    with pytest.raises(TuneError, match="given twice: F_M"):
        search_space("nn_observer", ["F_M", "F_M"])
    with pytest.raises(TuneError, match="empty"):
        search_space("nn_observer", [])
    with pytest.raises(TuneError, match="no search space for controller type 'pid'"):
        search_space("pid")
    with pytest.raises(TuneError, match="finite"):
        SearchParam("x", "controller.l_D", 1.0, math.inf)
    assert parse_range("F_M=1:1e3") == ("F_M", (1.0, 1000.0))
    for bad in ("F_M", "F_M=1", "F_M=a:b", "=1:2"):
        with pytest.raises(TuneError, match="--range"):
            parse_range(bad)


def test_a_per_robot_base_gain_is_refused(base):
    cfg = load_config(None, ["run.batch_size=2", "controller.l_D={per_robot: [200, 300]}"])
    with pytest.raises(TuneError, match="controller.l_D is a per-robot gain in the base config"):
        with_gains(cfg, search_space("nn_observer", ["l_D"]), {"l_D": 100.0})


def test_with_gains_sets_each_robot_and_the_halves_of_vector_gains(base):
    space = search_space("nn_observer", ["lambda_1_trans", "lambda_1_rot", "kappa_g"])
    rows = [{"lambda_1_trans": 20.0 + b, "lambda_1_rot": 5.0 + b, "kappa_g": 1e-3 * (b + 1)} for b in range(3)]
    cfg = with_gains(base, space, rows).validate()
    assert cfg.run.batch_size == 3
    assert cfg.controller.lambda_1.per_robot == [[20.0 + b] * 3 + [5.0 + b] * 3 for b in range(3)]
    assert cfg.networks.g.kappa.per_robot == [1e-3, 2e-3, 3e-3]
    assert cfg.networks.tau.kappa is None and base.controller.lambda_1 == [30.0] * 3 + [10.0] * 3  # untouched
    kappa = cfg.network_spec().gains["g"].kappa
    assert kappa.tolist() == pytest.approx([1e-3, 2e-3, 3e-3])


# --- constraints and batches ------------------------------------------------------------------
@pytest.mark.slow
def test_candidates_that_violate_the_stability_products_are_never_simulated(base, tmp_path):
    """dt·F·κ of ĝx reaches 1 in a third of this box: those trials are pruned with the reason and
    their gains appear in no simulated batch; every simulated robot is below 1."""
    rec = Recorder()
    settings = TuneSettings(
        trials=8, batch=4, params=["lambda_2", "F_g", "kappa_g"], ranges={"F_g": (1e3, 1e6), "kappa_g": (1e-3, 0.1)}
    )
    result = tune(base, settings, tmp_path, evaluate=rec, report=None)
    assert result.trials_added == 8 and result.completed == 8 and result.rejected >= 1
    simulated = set()
    for cfg in rec.configs:
        products = stability_products(cfg.plant.control_period, cfg.network_spec(), cfg.observer_gains(), 4)
        assert max(products.values()) < 1  # the worst robot of the batch
        simulated |= set(zip(cfg.networks.g.F.per_robot, cfg.networks.g.kappa.per_robot, strict=True))
    pruned = [t for t in _study(tmp_path).trials if t.state == TrialState.PRUNED]
    assert len(pruned) == result.rejected
    for t in pruned:
        assert "dt*F*kappa[g]" in t.user_attrs["rejected"]
        assert 1e-3 * t.params["F_g"] * t.params["kappa_g"] >= 1  # F_rows of ĝx: max 1
        assert (t.params["F_g"], t.params["kappa_g"]) not in simulated


@pytest.mark.slow
def test_a_batch_of_b_trials_is_one_config_and_each_trial_gets_its_own_robot(base, tmp_path):
    rec = Recorder(diverge={2})
    settings = TuneSettings(trials=7, batch=3, params=["lambda_1_trans", "lambda_2"])
    result = tune(base, settings, tmp_path, evaluate=rec, report=None)
    assert [c.run.batch_size for c in rec.configs] == [3, 3, 1]  # 7 trials: two batches of 3, then one
    assert [c.run.batch_size for c in rec.confirmations] == [1]  # then the best trial alone, confirmed
    assert result.completed == 6 and result.failed == 1
    trials = {t.number: t for t in _study(tmp_path).trials}
    done = [t for t in trials.values() if t.state != TrialState.PRUNED]
    by_batch = {}
    for t in done:
        by_batch.setdefault(t.user_attrs["batch"], []).append(t)
    assert sorted(len(v) for v in by_batch.values()) == [1, 3, 3]
    for cfg, (_, ts) in zip(rec.configs, sorted(by_batch.items()), strict=True):
        ts.sort(key=lambda t: t.user_attrs["robot"])
        assert [t.user_attrs["robot"] for t in ts] == list(range(cfg.run.batch_size))
        lam1 = cfg.controller.lambda_1.per_robot
        for b, t in enumerate(ts):
            assert cfg.controller.lambda_2.per_robot[b] == t.params["lambda_2"]
            assert lam1[b] == [t.params["lambda_1_trans"]] * 3 + [10.0] * 3
            if t.state == TrialState.COMPLETE:
                assert t.value == t.params["lambda_2"]  # its own robot's result
    failed = [t for t in done if t.state == TrialState.FAIL]
    assert len(failed) == 1 and failed[0].user_attrs["diverged"] and "diverged" in failed[0].user_attrs["failure"]
    assert trials[0].user_attrs.get("start") and trials[0].params["lambda_2"] == 60.0  # the base config first


@pytest.mark.slow
def test_a_real_batch_gives_each_robot_what_it_gets_alone(base):
    """Two candidates simulated as one batch of two robots score as each does alone."""
    space = search_space("nn_observer", ["lambda_2", "F_g"])
    cfg = load_config(None, ["controller.compile=false", "warmup.seconds=0.3", "warmup.passes=1"])
    rows = [{"lambda_2": 60.0, "F_g": 8000.0}, {"lambda_2": 30.0, "F_g": 2000.0}]
    batch = evaluate_batch(with_gains(cfg, space, rows).validate())
    for b, row in enumerate(rows):
        (alone,) = evaluate_batch(with_gains(cfg, space, [row]).validate())
        assert not batch[b].diverged and not alone.diverged
        assert batch[b].max_pos_mm == pytest.approx(alone.max_pos_mm, rel=1e-9)
        assert batch[b].saturation_fraction == alone.saturation_fraction
    assert batch[0].max_pos_mm != pytest.approx(batch[1].max_pos_mm, rel=1e-3)


def test_a_candidate_that_tracks_well_but_chatters_loses():
    obj = Objective()
    clean = RobotResult(False, max_pos_mm=2.5, torque_step_ratio=0.2)
    chatter = RobotResult(False, max_pos_mm=1.4, torque_step_ratio=4.97, saturation_fraction=0.186)  # Λ1 rot 40, PUMA
    creeping = RobotResult(False, max_pos_mm=0.9, torque_step_ratio=0.6)
    saturating = RobotResult(False, max_pos_mm=1.0, saturation_fraction=0.01)
    assert obj.score(clean) == 2.5
    assert obj.score(chatter) > 100 * obj.score(clean)
    assert obj.score(creeping) > obj.score(clean) and obj.score(saturating) > obj.score(clean)


# --- outputs, resume --------------------------------------------------------------------------
@pytest.mark.slow
def test_best_yaml_reproduces_the_best_trial_and_the_outputs_are_written(base, tmp_path):
    space = ["lambda_1_trans", "lambda_1_rot", "lambda_2", "kappa_M", "F_tau"]
    result = tune(base, TuneSettings(trials=4, batch=2, params=space), tmp_path, evaluate=Recorder(), report=None)
    best = _study(tmp_path).best_trial
    assert result.best_number == best.number and result.best_value == best.value
    cfg = load_config(tmp_path / "best.yaml")
    p = best.params
    assert cfg.run.batch_size == 1 and cfg.name == "nn_observer_tuned"
    assert cfg.controller.lambda_1 == [p["lambda_1_trans"]] * 3 + [p["lambda_1_rot"]] * 3
    assert cfg.controller.lambda_2 == p["lambda_2"] and cfg.networks.M.kappa == p["kappa_M"]
    assert math.isclose(cfg.networks.tau.F, p["F_tau"], rel_tol=0)
    assert cfg.warmup.passes == base.warmup.passes  # the base config's warm-up, not the search's 2 x 10 s
    assert cfg.networks.g == base.networks.g and cfg.plant == base.plant  # everything else as the base
    text = (tmp_path / "best.yaml").read_text()
    assert "nnosc train --config best.yaml" in text and "--set warmup.passes=2 --set warmup.seconds=10" in text
    rows = (tmp_path / "trials.csv").read_text().splitlines()
    assert len(rows) == 1 + len(_study(tmp_path).trials)
    assert rows[0].startswith("number,value,datetime_start") and "params_lambda_2" in rows[0]
    for name in ("history.png", "importances.png", "best.json"):
        assert (tmp_path / name).stat().st_size > 0
    assert not [f for f in tmp_path.iterdir() if f.name.endswith(".tmp")]


def test_importances_wait_for_two_completed_trials(base, tmp_path):
    tune(base, TuneSettings(trials=1, batch=1, params=["l_D"]), tmp_path, evaluate=Recorder(), report=None)
    assert (tmp_path / "history.png").exists() and not (tmp_path / "importances.png").exists()


@pytest.mark.slow
def test_rerunning_resumes_the_study_and_adds_trials(base, tmp_path):
    settings = TuneSettings(trials=3, batch=2, params=["lambda_2", "l_D"])
    tune(base, settings, tmp_path, evaluate=Recorder(), report=None)
    tune(base, settings, tmp_path, evaluate=Recorder(), report=None)
    trials = _study(tmp_path).trials
    assert [t.number for t in trials] == list(range(len(trials)))
    assert sum(t.state != TrialState.PRUNED for t in trials) == 6
    assert sum(bool(t.user_attrs.get("start")) for t in trials) == 1  # the base config is tried once
    with pytest.raises(TuneError, match="was created with another space"):
        tune(base, TuneSettings(trials=1, params=["l_D"]), tmp_path, evaluate=Recorder(), report=None)


def test_outputs_are_checked_before_the_study_or_any_simulation(base, tmp_path):
    (tmp_path / "best.yaml").mkdir()
    rec = Recorder()
    with pytest.raises(Exception, match="best.yaml is a folder"):
        tune(base, TuneSettings(trials=1, params=["l_D"]), tmp_path, evaluate=rec, report=None)
    assert rec.configs == [] and not (tmp_path / "study.db").exists()


# --- the command ------------------------------------------------------------------------------
nnosc = run_nnosc


def _one_line(code, err, expected=2):
    lines = err.strip().splitlines()
    assert code == expected and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.slow
def test_the_command_runs_real_batches_and_writes_a_loadable_best_yaml(tmp_path):
    code, _, err = nnosc("tune", "--trials", 3, "--batch", 2, "--out", tmp_path, "--params", "lambda_2", "l_D", *FAST)
    assert code == 0, err
    assert "3 trials added" in err and "best trial" in err
    study = _study(tmp_path)
    assert sum(t.state == TrialState.COMPLETE for t in study.trials) >= 2
    cfg = load_config(tmp_path / "best.yaml")
    assert cfg.controller.l_D == study.best_trial.params["l_D"]


def test_command_exit_codes(tmp_path, monkeypatch):
    line = _one_line(*nnosc("tune", "--storage", "nosuchdb://x/y", "--out", tmp_path, *FAST)[::2])
    assert line.startswith("nnosc tune: error: --storage nosuchdb://x/y: cannot open the study storage")
    line = _one_line(*nnosc("tune", "--params", "gain", "--out", tmp_path, *FAST)[::2])
    assert "unknown search parameter 'gain'" in line
    assert "empty range" in _one_line(*nnosc("tune", "--range", "l_D=9:1", "--out", tmp_path, *FAST)[::2])
    assert "--range" in _one_line(*nnosc("tune", "--range", "l_D", "--out", tmp_path, *FAST)[::2])
    assert "--trials" in _one_line(*nnosc("tune", "--trials", "0", *FAST)[::2])
    (tmp_path / "file").write_text("")
    assert "file" in _one_line(*nnosc("tune", "--out", tmp_path / "file", *FAST)[::2])
    assert "unknown key" in _one_line(*nnosc("tune", "--set", "warmup.nope=1", "--out", tmp_path, *FAST)[::2])
    # every robot diverges: no trial completes -> exit 1
    code, _, err = nnosc("tune", "--trials", 2, "--batch", 2, "--out", tmp_path / "d", *FAST, "--set",
                         "run.divergence_bound_m=1e-9", "--params", "l_D")  # fmt: skip
    assert code == 1 and "no trial has completed" in err
    assert {t.state for t in _study(tmp_path / "d").trials} == {TrialState.FAIL}


def test_the_command_line_does_not_load_optuna_at_start_up():
    code = (
        "import sys, torch_nnosc.cli; print(sorted(m for m in sys.modules if m.split('.')[0] in ('optuna', 'torch')))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "[]", proc


def _spawn(*args, sigint=False):
    return subprocess.Popen(
        [sys.executable, "-m", "torch_nnosc", "tune", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        # a background shell starts children with SIGINT ignored; restore it so Python handles Ctrl-C
        preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)) if sigint else None,
    )


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["sqlite", "journal"])
def test_two_processes_share_one_study_without_duplicate_trial_numbers(tmp_path, kind):
    storage = f"sqlite:///{tmp_path / 'shared.db'}" if kind == "sqlite" else str(tmp_path / "shared.journal")
    common = ["--trials", 4, "--batch", 2, "--storage", storage, "--study", "s", "--params", "lambda_2", *FAST]
    procs = [_spawn(*common, "--out", tmp_path / f"p{i}", "--seed", i) for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    if kind == "sqlite":
        store = storage
    else:
        store = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage))
    trials = optuna.load_study(study_name="s", storage=store).trials
    numbers = [t.number for t in trials]
    assert sorted(numbers) == list(range(len(trials)))  # no number used twice, none skipped
    assert sum(t.state in (TrialState.COMPLETE, TrialState.FAIL) for t in trials) == 8


@pytest.mark.slow
def test_ctrl_c_loses_only_the_running_batch_and_exits_130(tmp_path):
    proc = _spawn("--trials", 1000, "--batch", 2, "--out", tmp_path, "--params", "lambda_2", "--quiet",
                  "--set", "controller.compile=false", "--set", "warmup.passes=0", "--set", "warmup.seconds=1.5",
                  sigint=True)  # fmt: skip
    t0 = time.monotonic()
    running = None
    while running is None:  # after the first batch's outputs, wait for the next batch to be running
        assert proc.poll() is None and time.monotonic() - t0 < 120, proc.communicate()
        if (tmp_path / "trials.csv").exists():
            trials = _study(tmp_path).trials
            running = next((t.number for t in trials if t.state == TrialState.RUNNING and t.number >= 2), None)
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("interrupted: the running batch is lost")
    trials = {t.number: t for t in _study(tmp_path).trials}
    assert not [t for t in trials.values() if t.state == TrialState.RUNNING]
    assert trials[running].state == TrialState.FAIL and trials[running].user_attrs["failure"] == "interrupted"
    assert trials[0].state == trials[1].state == TrialState.COMPLETE  # the finished batch stays
