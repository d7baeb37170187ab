"""Honest status (issue 24, item 5): a run that saturated on more than ``run.saturation_limit`` of its
steps is "saturated", never "ok"; every command says so and exits 1; Table 1 copies no measured row
from a warm-up pass that failed.

The saturating arm is the PUMA 560 with every motor's ctrlrange cut to ±2 N m (gravity alone needs
tens of N m at joints 2 and 3) and a divergence bound it cannot cross, so the run stays finite and
within its bound while nearly every step saturates. Runs are 0.3 s (a run must saturate for
``SATURATION_GRACE_S`` = 0.25 s to be called saturated), B <= 2, compile off.
"""

from __future__ import annotations

import json
import math
import re

import pytest
from conftest import run_nnosc

from torch_nnosc.errors import ConfigError
from torch_nnosc.model.robot import robot_path
from torch_nnosc.workflow.config import load_config
from torch_nnosc.workflow.experiment import (
    SATURATION_GRACE_S,
    Experiment,
    closed_loop_run,
    format_table1,
    run_table1,
)

FAST = ["controller.compile=false", "logging.tensorboard=false", "logging.progress=false", "warmup.seconds=0.3"]
CLI_FAST = ["--quiet", *(arg for key in FAST for arg in ("--set", key))]
FAR = "run.divergence_bound_m=10"  # a bound the weak arm cannot cross in 0.3 s: it saturates, not diverges


@pytest.fixture(scope="module")
def weak_puma(tmp_path_factory):
    """The PUMA 560's MJCF with every motor's torque limit at 2 N m."""
    xml = robot_path("puma560").read_text()
    weak = re.sub(r'(<motor name="motor\d" joint="joint\d" ctrlrange=")[^"]+"', r'\1-2 2"', xml)
    assert weak.count('ctrlrange="-2 2"') == 6
    path = tmp_path_factory.mktemp("weak") / "weak_puma.xml"
    path.write_text(weak)
    return path


def _run(weak_puma, name="nn_observer", extra=()):
    return Experiment(load_config(name, [*FAST, FAR, *extra], robot=str(weak_puma))).run().metrics


@pytest.fixture(scope="module")
def saturated(weak_puma):
    """The observer's 0.3 s run on the weak arm, default limit."""
    return _run(weak_puma)


# --- the run's status ---------------------------------------------------------------------------------
def test_a_saturating_run_is_saturated_with_the_share_the_limit_and_the_joint(weak_puma, saturated):
    m = saturated
    assert m.saturation_fraction > 0.5 and m.diverged_robots == 0 and math.isfinite(m.max_pos_mm)
    assert m.status == "saturated"
    assert f"saturated on {100 * m.saturation_fraction:.1f} % of the steps" in m.message
    assert "more than run.saturation_limit = 0.05 (5 %)" in m.message
    names = Experiment(load_config("nn_observer", FAST, robot=str(weak_puma))).plant.robot.joint_names
    worst = max(range(len(names)), key=lambda j: m.joint_saturation_fraction[j])
    assert f"most on {names[worst]} ({100 * m.joint_saturation_fraction[worst]:.1f} %)" in m.message
    assert "--set run.saturation_limit=1" in m.message
    assert m.saturation_limit == 0.05 and len(m.joint_saturation_fraction) == 6
    assert m.to_dict()["status"] == "saturated"  # what metrics.json holds


def test_one_turns_the_check_off(weak_puma, saturated):
    off = _run(weak_puma, extra=["run.saturation_limit=1.0"])
    assert off.status == "ok" and off.message == "" and off.saturation_fraction == saturated.saturation_fraction
    assert len(off.warnings) == 1 and "within run.saturation_limit = 1 (100 %)" in off.warnings[0]


@pytest.mark.slow
def test_the_rule_is_more_than_the_limit(weak_puma, saturated):
    """A limit just below the run's share: saturated; at the share: ok (the rule is "more than")."""
    share = saturated.saturation_fraction
    assert 0.1 < share < 1.0
    below = _run(weak_puma, extra=[f"run.saturation_limit={share - 1e-3}"])
    assert below.status == "saturated" and below.saturation_fraction == share
    at = _run(weak_puma, extra=[f"run.saturation_limit={share}"])
    assert at.status == "ok" and at.message == "" and "within run.saturation_limit" in at.warnings[0]


def test_a_burst_shorter_than_the_grace_is_a_warning_not_the_status(weak_puma):
    """0.2 s of the weak arm saturate on every step, but for less than SATURATION_GRACE_S in all: ok,
    with a warning that says why; the same arm over 0.3 s is saturated (above)."""
    assert SATURATION_GRACE_S == 0.25
    m = _run(weak_puma, "lagrangian", ["warmup.seconds=0.2"])
    assert m.saturation_fraction == 1.0 and m.status == "ok" and m.message == ""
    assert len(m.warnings) == 1
    assert "more than run.saturation_limit = 0.05 (5 %) but for 0.200 s in all, under the 0.25 s" in m.warnings[0]


@pytest.mark.slow
def test_the_start_transient_of_a_short_preset_pass_is_not_saturated():
    """The Panda's observer preset from zero weights saturates in one burst (about 0.1 s at the start):
    a 1 s pass is past 5 % of its steps, but ok, with the warning."""
    m = Experiment(load_config("nn_observer", [*FAST, "warmup.seconds=1.0"], robot="panda")).run().metrics
    assert m.saturation_fraction > 0.05 and m.saturation_fraction * 1.0 < SATURATION_GRACE_S
    assert m.status == "ok" and any("under the 0.25 s" in w for w in m.warnings)


@pytest.mark.slow
def test_a_batch_names_the_robots_past_the_limit(weak_puma):
    """B = 2 with another Λ1 each: the robots' shares differ; with a limit between them only the
    robot above it is named, and the batch (its worst robot) is saturated."""
    extra = ["run.batch_size=2", "controller.lambda_1={per_robot: [30, 1]}"]
    shares = _run(weak_puma, extra=extra).per_robot_saturation_fraction
    assert shares[0] > shares[1] > 0.05
    m = _run(weak_puma, extra=[*extra, f"run.saturation_limit={(shares[0] + shares[1]) / 2}"])
    assert m.status == "saturated" and m.saturation_fraction == shares[0]
    assert f"saturated on {100 * shares[0]:.1f} % of the steps (robots [0]), more than" in m.message


def test_divergence_wins_over_saturation(weak_puma):
    """The weak arm with a 1 mm bound: it crosses the bound (diverged), and the saturation that
    caused it is a warning, not the status."""
    m = _run(weak_puma, "lagrangian", ["run.divergence_bound_m=0.001"])
    assert m.status == "diverged" and "divergence bound" in m.message
    assert any("saturated on" in w for w in m.warnings)


def test_a_run_within_its_limits_stays_ok():
    m = Experiment(load_config("lagrangian", [*FAST, "warmup.seconds=0.1"])).run().metrics
    assert m.status == "ok" and m.saturation_fraction == 0.0 and m.warnings == []


@pytest.mark.parametrize("value", ["-0.1", "2", ".nan", "nan", "true"])
def test_a_bad_saturation_limit_is_refused_naming_the_key(value):
    with pytest.raises(ConfigError, match=r"run\.saturation_limit: "):
        load_config("lagrangian", [f"run.saturation_limit={value}"])


def test_the_library_refuses_a_bad_saturation_limit_before_running():
    exp = Experiment(load_config("lagrangian", FAST))
    with pytest.raises(ConfigError, match="saturation_limit: must be a share in"):
        closed_loop_run(exp.plant, exp.controller, exp.trajectory, 0.1, exp.q0, saturation_limit=math.nan)


# --- the commands ---------------------------------------------------------------------------------------
def _error_lines(err: str) -> list[str]:
    return [li for li in err.splitlines() if "saturated on" in li and "% of the steps" in li]


@pytest.mark.slow
def test_train_saves_a_saturated_pass_stops_and_exits_1(weak_puma, tmp_path):
    out = tmp_path / "t"
    argv = ["train", "--robot", weak_puma, "--out", out, *CLI_FAST, "--set", FAR, "--set", "warmup.passes=2"]
    code, _, err = run_nnosc(*argv)
    assert code == 1 and "Traceback" not in err, err
    line = next(li for li in err.splitlines() if li.startswith("pass 1:"))
    assert line.rstrip().endswith(" %, saturated"), line
    reason = [li for li in _error_lines(err) if li.startswith("pass 1 saturated: ")]
    assert len(reason) == 1 and "run.saturation_limit" in reason[0], err
    assert not any(li.startswith("pass 2:") for li in err.splitlines())  # the warm-up stopped
    metrics = json.loads((out / "metrics.json").read_text())
    assert [p["status"] for p in metrics["passes"]] == ["saturated"] and metrics["last_pt_pass"] == 1
    assert (out / "last.pt").is_file() and (out / "pass_01.pt").is_file()  # finite weights are kept

    code, stdout, err = run_nnosc("eval", "--checkpoint", out / "last.pt", "--out", tmp_path / "e", *CLI_FAST)
    assert code == 1 and "Traceback" not in err, err
    assert re.search(r"\(saturated \d+ %: not ok\) \| \d", stdout), stdout  # flagged, with its numbers
    assert any(li.startswith("run saturated: ") for li in _error_lines(err)), err
    assert json.loads((tmp_path / "e" / "metrics.json").read_text())["metrics"]["status"] == "saturated"


def test_train_with_the_check_off_exits_0(weak_puma, tmp_path):
    argv = ["train", "--robot", weak_puma, "--out", tmp_path / "t", *CLI_FAST, "--set", FAR]
    code, _, err = run_nnosc(*argv, "--set", "run.saturation_limit=1.0", "--set", "warmup.passes=1")
    assert code == 0, err
    line = next(li for li in err.splitlines() if li.startswith("pass 1:"))
    assert ", ok; WARNING: the commanded torque saturated on" in line, line


def test_a_bad_saturation_limit_exits_2_naming_the_key(tmp_path):
    code, _, err = run_nnosc("train", "--out", tmp_path / "t", *CLI_FAST, "--set", "run.saturation_limit=-0.1")
    assert code == 2 and "run.saturation_limit" in err and len(err.strip().splitlines()) == 1, err


# --- Table 1 ----------------------------------------------------------------------------------------------
def _assert_not_measured(row: dict, status: str) -> None:
    assert row["status"] == status and row["failed_pass"] == 1 and row["measured"] is None
    assert all(math.isnan(row[k]) for k in ("max_pos_mm", "max_ori_deg", "rms_pos_mm"))
    assert len(row["passes"]) == 1 and row["passes"][0]["status"] == status
    assert row["message"] == row["passes"][0]["message"] != ""


def test_compare_copies_no_measured_row_from_a_diverged_warm_up_pass():
    """The observer with a 0.5 mm bound diverges in its first pass (the arm sags from zero weights):
    no measured run, the row says which pass and why, the table shows no numbers; the baseline is
    measured as usual."""
    configs = {
        "nn_observer": load_config("nn_observer", [*FAST, "warmup.passes=2", "run.divergence_bound_m=0.0005"]),
        "lagrangian": load_config("lagrangian", FAST),
    }
    result = run_table1(configs, report=None)
    obs, lag = result["controllers"]["nn_observer"], result["controllers"]["lagrangian"]
    _assert_not_measured(obs, "diverged")
    assert "divergence bound" in obs["message"]
    assert lag["status"] == "ok" and lag["failed_pass"] is None and lag["measured"]["max_pos_mm"] == lag["max_pos_mm"]
    table = format_table1(json.loads(json.dumps(result)))
    row = next(li for li in table.splitlines() if "velocity observer" in li)
    assert "(diverged in warm-up pass 1: not measured) | - | - | - |" in row, row


@pytest.mark.slow
def test_compare_of_a_saturating_arm_marks_the_rows_and_exits_1(weak_puma, tmp_path):
    argv = ["compare", "--robot", weak_puma, "--controllers", "nn_observer", "lagrangian", "--passes", "2"]
    code, stdout, err = run_nnosc(*argv, *CLI_FAST, "--set", FAR, "--json", tmp_path / "c.json")
    assert code == 1 and "Traceback" not in err, err
    result = json.loads((tmp_path / "c.json").read_text())
    _assert_not_measured(result["controllers"]["nn_observer"], "saturated")
    lag = result["controllers"]["lagrangian"]  # no warm-up: its measured run is measured, and saturated
    assert lag["status"] == "saturated" and lag["measured"]["status"] == "saturated" and lag["max_pos_mm"] > 0
    assert "(saturated in warm-up pass 1: not measured)" in stdout
    assert re.search(r"Lagrangian inverse dynamics \(saturated \d+ %: not ok\) \| \d", stdout), stdout
    reasons = _error_lines(err)
    assert any(li.startswith("nn_observer: warm-up pass 1 saturated (no measured run): ") for li in reasons), err
    assert any(li.startswith("lagrangian: the measured run saturated: ") for li in reasons), err


def test_the_limit_does_not_split_a_tune_study():
    """The tune objective scores saturation itself (1000 mm per unit share) and reads no status: a study
    resumed with another run.saturation_limit is the same experiment."""
    from torch_nnosc.workflow import tune

    space, settings = tune.search_space("nn_observer", ["l_D"]), tune.TuneSettings()
    prints = [
        tune._fingerprint(load_config("nn_observer", [*FAST, f"run.saturation_limit={v}"]), space, settings)
        for v in (0.05, 1.0)
    ]
    assert prints[0] == prints[1] and "run.saturation_limit" not in prints[0]["config"]
