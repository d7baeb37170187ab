"""``nnosc tune`` starts where the arm is and checks what it hands over (issue 24, item 6).

* A redundant arm's search space scales its posture gains (``posture_Kp_scale``, ``posture_Kv_scale``:
  factors on the base config's per-joint ``controller.null_space`` gains, start 1); a six-joint arm's has none.
* Before ``best.yaml`` is written the best trial is re-run alone at the lengths the user will run; one
  that diverges or saturates is not handed over, the next best is (three in all), and with none
  confirmed no ``best.yaml`` is written (an earlier one is left as it was) and the command exits 1.

Every test but the command's replaces the simulation by a scripted stand-in (``evaluate=``); the
command's replace ``torch_nnosc.workflow.tune.evaluate_batch`` and run in this process."""

import json
import math
from pathlib import Path

import optuna
import pytest
from arm_files import BENT_HOME, six_joint_urdf, write_sidecar
from conftest import run_nnosc
from optuna.trial import TrialState

from torch_nnosc.errors import ConfigError, TuneError
from torch_nnosc.workflow import tune as tune_module
from torch_nnosc.workflow.config import PerRobot, load_config
from torch_nnosc.workflow.experiment import RunMetrics
from torch_nnosc.workflow.tune import (
    POSTURE_SPACE,
    RobotResult,
    TuneSettings,
    best_config,
    search_space,
    tune,
    with_gains,
)

BASE = ["controller.compile=false", "warmup.seconds=0.3"]
POSTURE = [p.name for p in POSTURE_SPACE]
XARM7 = Path(__file__).resolve().parents[3] / "shared" / "robots" / "xarm7_nohand.xml"  # a user's 7-joint file


def _study(out: Path, name: str = "nn_observer"):
    return optuna.load_study(study_name=name, storage=f"sqlite:///{out / 'study.db'}")


class Script:
    """Stands in for :func:`evaluate_batch`. A search batch (per-robot ``l_D``) scores robot b by its
    ``l_D``; a confirmation (one robot, plain gains) gets the next verdict of ``confirm`` ("ok" once
    they are used up)."""

    def __init__(self, confirm=()):
        self.batches, self.confirmations, self.script = [], [], list(confirm)

    def __call__(self, cfg, progress=None):
        l_D = cfg.controller.l_D
        if isinstance(l_D, PerRobot):
            self.batches.append(cfg)
            return [RobotResult(False, max_pos_mm=float(v)) for v in l_D.per_robot]
        assert cfg.run.batch_size == 1
        self.confirmations.append(cfg)
        verdict = self.script.pop(0) if self.script else "ok"
        if verdict == "diverged":
            return [RobotResult(True, message="diverged in warm-up pass 3/5: test", status="diverged")]
        message = "saturated in the measured run: test" if verdict == "saturated" else ""
        return [RobotResult(False, max_pos_mm=l_D / 100, saturation_fraction=0.3, message=message, status=verdict)]


def _tune(out, confirm=(), overrides=(), report=None, **settings):
    cfg = load_config(None, [*BASE, *overrides])
    script = Script(confirm)
    settings = {"trials": 4, "batch": 2, "params": ["l_D"], **settings}
    result = tune(cfg, TuneSettings(**settings), out, evaluate=script, report=report)
    return result, script


def _ranked(out: Path) -> list:
    done = [t for t in _study(out).trials if t.state == TrialState.COMPLETE]
    return sorted(done, key=lambda t: (t.value, t.number))


# --- the hand-over ----------------------------------------------------------------------------
def test_a_best_trial_whose_confirmation_diverges_is_not_handed_over_and_the_next_one_is(tmp_path):
    lines: list[str] = []
    result, script = _tune(tmp_path, confirm=["diverged", "ok"], report=lines.append)
    first, second = _ranked(tmp_path)[:2]
    assert result.best_number == first.number and result.handed_over == second.number
    # best first, each alone with its own gains
    assert [c.controller.l_D for c in script.confirmations] == [first.params["l_D"], second.params["l_D"]]
    assert load_config(tmp_path / "best.yaml").controller.l_D == second.params["l_D"]
    summary = json.loads((tmp_path / "best.json").read_text())
    assert summary["trial"] == summary["handed_over"] == second.number and summary["search_best"] == first.number
    conf = summary["confirmation"]
    assert conf["status"] == "confirmed" and conf["trial"] == second.number
    assert [(r["trial"], r["status"]) for r in conf["runs"]] == [(first.number, "diverged"), (second.number, "ok")]
    assert conf["runs"][0]["max_pos_mm"] is None and "diverged in warm-up pass 3/5" in conf["runs"][0]["message"]
    assert conf["runs"][1]["max_pos_mm"] == pytest.approx(second.params["l_D"] / 100)
    assert (conf["passes"], conf["seconds"]) == (5, 0.3) == (conf["runs"][1]["passes"], conf["runs"][1]["seconds"])
    header = (tmp_path / "best.yaml").read_text().split("\nname:")[0]
    assert f"trial {second.number} of " in header.splitlines()[0]
    assert "# Confirmed: re-run alone at 5 warm-up passes of 0.3 s + the measured run of 0.3 s (the lengths" in header
    assert f"Not handed over before it (best first): trial {first.number} diverged." in header
    runs = [li for li in lines if li.startswith("confirmation of trial")]
    assert len(runs) == 2 and runs[0].startswith(f"confirmation of trial {first.number} (search score ")
    assert "at 5 warm-up passes of 0.3 s + the measured run of 0.3 s: diverged" in runs[0]
    assert ": ok, max |e_pos| " in runs[1]


def test_a_saturated_confirmation_is_not_ok_and_three_are_tried_in_all(tmp_path):
    result, script = _tune(tmp_path, confirm=["saturated", "saturated", "ok"], trials=6)
    ranked = _ranked(tmp_path)
    assert result.handed_over == ranked[2].number and len(script.confirmations) == 3
    conf = json.loads((tmp_path / "best.json").read_text())["confirmation"]
    assert [r["status"] for r in conf["runs"]] == ["saturated", "saturated", "ok"]
    assert conf["runs"][0]["max_pos_mm"] == pytest.approx(ranked[0].params["l_D"] / 100)  # finite, but not ok


def test_with_none_confirmed_no_best_yaml_is_written_and_best_json_says_why(tmp_path):
    result, script = _tune(tmp_path, confirm=["diverged", "saturated", "diverged", "ok"], trials=6)
    assert len(script.confirmations) == 3  # never a fourth, though six trials completed
    assert result.handed_over is None and result.best_number == _ranked(tmp_path)[0].number
    assert not (tmp_path / "best.yaml").exists() and "best.yaml" not in [p.name for p in result.files]
    summary = json.loads((tmp_path / "best.json").read_text())
    conf = summary["confirmation"]
    assert summary["handed_over"] is None and conf["status"] == "none confirmed" and conf["trial"] is None
    assert [(r["trial"], r["status"]) for r in conf["runs"]] == [
        (t.number, s) for t, s in zip(_ranked(tmp_path), ["diverged", "saturated", "diverged"], strict=False)
    ]
    assert conf["best_yaml"] == "not written" and result.confirmation == conf


def test_an_earlier_confirmed_best_yaml_is_kept_and_said_to_be_from_earlier(tmp_path):
    first, _ = _tune(tmp_path)
    before = (tmp_path / "best.yaml").read_bytes()
    again, script = _tune(tmp_path, confirm=["diverged"] * 3)
    assert len(script.confirmations) == 3 and again.handed_over is None
    assert (tmp_path / "best.yaml").read_bytes() == before  # the user's earlier result stays
    note = again.confirmation["best_yaml"]
    assert note == (
        f"not written; the file there is from earlier (trial {first.handed_over} of study 'nn_observer', "
        "confirmed then) and is left as it was"
    )
    assert json.loads((tmp_path / "best.json").read_text())["confirmation"]["best_yaml"] == note


def test_a_best_yaml_that_is_not_the_tuners_is_left_alone(tmp_path):
    (tmp_path / "best.yaml").write_text("name: mine\n")
    result, _ = _tune(tmp_path, confirm=["diverged"] * 3)
    assert (tmp_path / "best.yaml").read_text() == "name: mine\n"
    assert result.confirmation["best_yaml"].endswith("is not nnosc tune's and is left as it was")


def test_the_confirmation_runs_the_base_configs_lengths_or_confirm_seconds(tmp_path):
    """The search measured 2 x 10 s (TuneSettings' default); the confirmation runs what best.yaml runs:
    the base config's passes of its seconds, or of confirm_seconds."""
    _, script = _tune(tmp_path / "own")
    (conf,) = script.confirmations
    assert {(c.warmup.passes, c.warmup.seconds) for c in script.batches} == {(2, 10.0)}
    assert (conf.warmup.passes, conf.warmup.seconds) == (5, 0.3)
    assert conf.run.batch_size == 1 and not conf.logging.tensorboard
    _, script = _tune(tmp_path / "short", confirm_seconds=0.2)
    (conf,) = script.confirmations
    assert (conf.warmup.passes, conf.warmup.seconds) == (5, 0.2)
    header = (tmp_path / "short" / "best.yaml").read_text()
    assert "passes of 0.2 s + the measured run of 0.2 s:\n#   ok, max |e_pos| " in header
    assert "nnosc train --config best.yaml --out DIR --set warmup.seconds=0.2 && nnosc eval" in header
    assert load_config(tmp_path / "short" / "best.yaml").warmup.seconds == 0.3  # the base config's, kept


def test_confirm_seconds_0_skips_the_confirmation_and_says_so(tmp_path):
    lines: list[str] = []
    result, script = _tune(tmp_path, confirm=["diverged"] * 3, confirm_seconds=0, report=lines.append)
    assert script.confirmations == [] and result.handed_over == result.best_number
    assert any(li.startswith("confirmation skipped (confirm seconds 0)") for li in lines)
    assert (
        "# Not confirmed: its re-run at the lengths this file runs was skipped" in (tmp_path / "best.yaml").read_text()
    )
    assert json.loads((tmp_path / "best.json").read_text())["confirmation"]["status"] == "skipped"


@pytest.mark.parametrize("seconds", [-1.0, math.nan, math.inf, True])
def test_a_bad_confirm_seconds_is_refused_before_any_simulation(tmp_path, seconds):
    with pytest.raises(TuneError, match="--confirm-seconds must be a finite number >= 0"):
        _tune(tmp_path, confirm_seconds=seconds)
    assert not (tmp_path / "study.db").exists()


def test_a_confirmation_length_the_config_refuses_fails_before_the_search(tmp_path):
    with pytest.raises(ConfigError, match="tune confirmation config: .*payload_at"):
        _tune(tmp_path, overrides=["plant.payload_mass=1", "plant.payload_at=0.25"], confirm_seconds=0.2)
    assert not (tmp_path / "study.db").exists()


def test_a_robot_is_saturated_by_the_runs_own_rule():
    m = RunMetrics(status="saturated", seconds=1.0, saturation_limit=0.05)
    m.per_robot_saturation_fraction = [0.5, 0.01, 0.2]  # 0.2 s saturated: under the 0.25 s grace
    assert [tune_module._robot_saturated(m, b, 3) for b in range(3)] == [True, False, False]
    assert tune_module._robot_saturated(m, 0, 1)
    assert not tune_module._robot_saturated(RunMetrics(status="ok"), 0, 1)
    assert not tune_module._robot_saturated(RunMetrics(status="diverged"), 0, 1)


# --- the command ------------------------------------------------------------------------------
FAST = ["--quiet", "--set", "controller.compile=false", "--set", "warmup.passes=0", "--set", "warmup.seconds=0.05"]


def test_the_command_exits_1_when_no_trial_confirms_and_writes_no_best_yaml(tmp_path, monkeypatch):
    script = Script(confirm=["diverged", "saturated", "diverged"])
    monkeypatch.setattr(tune_module, "evaluate_batch", script)
    code, _, err = run_nnosc("tune", "--trials", 4, "--batch", 2, "--params", "l_D", "--out", tmp_path, *FAST)
    assert code == 1 and "Traceback" not in err, err
    assert len(script.batches) == 2 and len(script.confirmations) == 3
    last = err.strip().splitlines()[-1]
    assert last.startswith("no trial handed over: re-run at 0 warm-up passes + the measured run of 0.05 s, trial ")
    assert (
        " diverged, trial " in last and " saturated, " in last and "; best.yaml not written; the runs are in " in last
    )
    assert sum("no trial handed over" in li for li in err.splitlines()) == 1
    assert sum(li.startswith("confirmation of trial") for li in err.splitlines()) == 3
    assert not (tmp_path / "best.yaml").exists() and (tmp_path / "best.json").exists()


def test_the_command_hands_over_a_confirmed_trial_or_skips_with_confirm_seconds_0(tmp_path, monkeypatch):
    script = Script(confirm=["diverged"])
    monkeypatch.setattr(tune_module, "evaluate_batch", script)
    code, _, err = run_nnosc("tune", "--trials", 2, "--batch", 2, "--params", "l_D", "--out", tmp_path, *FAST)
    assert code == 0, err
    ranked = _ranked(tmp_path)
    assert f"best.yaml holds trial {ranked[1].number}: the best trial whose confirmation is ok" in err
    assert load_config(tmp_path / "best.yaml").controller.l_D == ranked[1].params["l_D"]
    script = Script(confirm=["diverged"] * 3)
    monkeypatch.setattr(tune_module, "evaluate_batch", script)
    args = ["--trials", 2, "--batch", 2, "--params", "l_D", "--out", tmp_path / "skip", "--confirm-seconds", 0]
    code, _, err = run_nnosc("tune", *args, *FAST)
    assert code == 0 and script.confirmations == [] and "confirmation skipped" in err, err
    assert (tmp_path / "skip" / "best.yaml").exists()
    code, _, err = run_nnosc("tune", "--confirm-seconds", "-1", "--out", tmp_path / "bad", *FAST)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "argument --confirm-seconds" in err, err


# --- the posture gains of a redundant arm -----------------------------------------------------
@pytest.fixture
def resolvable(monkeypatch):
    """As if per-robot posture gains resolved per joint (the stand-in simulates nothing; see the xfail below)."""
    monkeypatch.setattr(tune_module, "_posture_problem", lambda *args: None)


def test_the_posture_factors_are_in_the_space_of_a_redundant_arm_only(tmp_path, resolvable):
    names = [p.name for p in search_space("nn_observer", redundant=True)]
    assert names[-2:] == POSTURE and POSTURE[0] not in [p.name for p in search_space("nn_observer")]
    for kind in ("nn_filtered", "lagrangian"):  # the posture term is every controller's
        assert [p.name for p in search_space(kind, redundant=True)][-2:] == POSTURE
    panda = load_config(None, BASE, robot="panda")
    script = Script()
    tune(panda, TuneSettings(trials=2, batch=2), tmp_path / "panda", evaluate=script, report=None)
    trials = [t for t in _study(tmp_path / "panda", panda.name).trials if t.state == TrialState.COMPLETE]
    assert all(set(POSTURE) <= set(t.params) for t in trials)
    start = next(t for t in trials if t.user_attrs.get("start"))
    assert [start.params[n] for n in POSTURE] == [1.0, 1.0]  # the base config's (the arm's) posture gains
    batch = script.batches[0]
    for b, t in enumerate(sorted(trials, key=lambda t: t.user_attrs["robot"])):
        assert batch.controller.null_space.Kp.per_robot[b] == pytest.approx(20.0 * t.params["posture_Kp_scale"])
        assert batch.controller.null_space.Kv.per_robot[b] == pytest.approx(4.0 * t.params["posture_Kv_scale"])
    ur5e = load_config(None, BASE, robot="ur5e")
    tune(ur5e, TuneSettings(trials=1, batch=1), tmp_path / "ur5e", evaluate=Script(), report=None)
    assert not set(POSTURE) & set(_study(tmp_path / "ur5e", ur5e.name).trials[0].params)
    with pytest.raises(TuneError, match="'posture_Kp_scale': the posture gains act on a redundant arm"):
        tune(ur5e, TuneSettings(params=["posture_Kp_scale"]), tmp_path / "no", evaluate=Script(), report=None)


def test_the_factors_scale_the_per_joint_lists_and_keep_their_shape():
    cfg = load_config(None, [*BASE, "controller.null_space.Kp=[20, 20, 20, 20, 10, 10, 5]"], robot="panda")
    space = search_space("nn_observer", ["l_D", *POSTURE], redundant=True)
    rows = [{"l_D": 300.0, "posture_Kp_scale": f, "posture_Kv_scale": 1 / f} for f in (0.5, 2.0)]
    batch = with_gains(cfg, space, rows).validate()
    assert batch.controller.null_space.Kp.per_robot == [[10, 10, 10, 10, 5, 5, 2.5], [40, 40, 40, 40, 20, 20, 10]]
    assert batch.controller.null_space.Kv.per_robot == [8.0, 2.0]
    best = best_config(cfg, space, rows[1])
    assert best.controller.null_space.Kp == [40, 40, 40, 40, 20, 20, 10] and best.controller.null_space.Kv == 2.0
    assert cfg.controller.null_space.Kp == [20, 20, 20, 20, 10, 10, 5]  # the base untouched
    start = tune_module._start_values(cfg, space)
    assert (start["posture_Kp_scale"], start["posture_Kv_scale"]) == (1.0, 1.0)
    narrow = search_space("nn_observer", POSTURE, {"posture_Kp_scale": (2.0, 5.0)}, redundant=True)
    assert tune_module._start_values(cfg, narrow)["posture_Kp_scale"] == 2.0  # clipped into its range
    with pytest.raises(TuneError, match="a scale factor sets the whole gain"):
        tune_module.SearchParam("x", "controller.null_space.Kp", 0.1, 1.0, part="translation", scale=True)


def test_a_factors_base_is_part_of_the_experiment(tmp_path, resolvable):
    """The trials vary the factor; the gain they ran is base x factor, so another base is another study
    (a searched gain's own base, lD here, still is not)."""
    settings = TuneSettings(trials=1, batch=1, params=["l_D", "posture_Kp_scale"])
    run = lambda *sets: tune(  # noqa: E731
        load_config(None, [*BASE, *sets], robot="panda"), settings, tmp_path, evaluate=Script(), report=None
    )
    run()
    run("controller.l_D=250")
    with pytest.raises(TuneError, match=r"another controller.null_space.Kp \(30.0 here, 20.0 in the study\)"):
        run("controller.null_space.Kp=30")
    space = tune_module._fingerprint(load_config(None, BASE), search_space("nn_observer"), settings)["space"]
    assert all("scale" not in p for p in space)  # the fingerprints of studies made before factors existed


@pytest.mark.parametrize("arm", ["six-joint URDF", "xArm7"])
def test_the_tuner_starts_from_the_gains_fitted_to_a_users_arm(tmp_path, resolvable, arm):
    """A user's arm without presets: load_config scales F_rows per task axis (and a 7-joint arm's posture
    gains per joint); the start trial runs exactly those."""
    if arm == "xArm7":
        if not XARM7.is_file():
            pytest.skip("../shared/robots is not here")
        model = XARM7
    else:
        model = six_joint_urdf(tmp_path / "arm.urdf")
        write_sidecar(model, f"home: {BENT_HOME}\n")
    cfg = load_config(None, BASE, robot=str(model))
    assert cfg.networks.g.F_rows != [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]  # fitted to the arm
    script = Script()
    tune(cfg, TuneSettings(trials=1, batch=1), tmp_path / "out", evaluate=script, report=None)
    (start,) = _study(tmp_path / "out").trials
    assert start.user_attrs.get("start") and start.state == TrialState.COMPLETE
    assert start.params["F_g"] == cfg.networks.g.F and start.params["lambda_1_rot"] == 10.0
    first = script.batches[0]
    assert first.networks.g.F_rows == cfg.networks.g.F_rows and first.networks.M.F_rows == cfg.networks.M.F_rows
    if arm == "xArm7":
        assert first.controller.null_space.Kp.per_robot == [cfg.controller.null_space.Kp]  # per joint, x 1
        assert len(cfg.controller.null_space.Kp) == 7
    else:
        assert not set(POSTURE) & set(start.params)


def test_without_per_robot_posture_gains_the_default_space_leaves_them_out(tmp_path, monkeypatch):
    monkeypatch.setattr(tune_module, "_posture_problem", lambda *args: "no per-joint rows here")
    panda = load_config(None, BASE, robot="panda")
    lines: list[str] = []
    tune(panda, TuneSettings(trials=1, batch=1), tmp_path, evaluate=Script(), report=lines.append)
    assert "the posture gains are not searched: no per-joint rows here" in lines
    assert not set(POSTURE) & set(_study(tmp_path, panda.name).trials[0].params)
    for given in ({"params": ["l_D", "posture_Kv_scale"]}, {"ranges": {"posture_Kp_scale": (0.5, 2.0)}}):
        with pytest.raises(TuneError, match=r"posture_K._scale: no per-joint rows here"):
            tune(panda, TuneSettings(**given), tmp_path / "named", evaluate=Script(), report=None)


def test_a_batch_config_gives_each_robot_its_own_per_joint_posture_gains():
    panda = load_config(None, BASE, robot="panda")
    assert tune_module._posture_problem(panda, POSTURE_SPACE, 7) is None
