"""Closed-loop runs, warm-up, Table 1 and the run metrics, all measured against the plant's ground truth."""

import json
import math

import numpy as np
import pytest
import torch

from torch_nnosc.errors import TrajectoryError
from torch_nnosc.workflow.config import load_config
from torch_nnosc.workflow.experiment import LABELS, PAPER_TABLE1, Experiment, RunMetrics, format_table1, run_table1

FAST = ["controller.compile=false", "logging.tensorboard=false", "logging.progress=false"]
DT = 1e-3
KV = [60, 60, 60, 20, 20, 20]  # the Lagrangian preset's Kv


def _cfg(name="nn_observer", extra=()):
    return load_config(name, [*FAST, *extra])


@pytest.mark.slow
def test_warmup_from_zero_weights_is_stable_and_learns():
    """Two 1.5 s passes from zero weights: both finite and bounded, the second (starting learned) better,
    weight norms within their bounds W_M, V_M, the model comparison recorded."""
    cfg = _cfg(extra=["warmup.passes=2", "warmup.seconds=1.5"])
    exp = Experiment(cfg)
    records = exp.warmup()
    assert [r.metrics.status for r in records] == ["ok", "ok"]
    first, second = records[0].metrics, records[1].metrics
    # pass 1 starts from zero weights (the arm sags before the networks hold it); pass 2 starts learned
    assert second.max_pos_mm < first.max_pos_mm
    assert first.max_pos_mm < 20.0 and first.saturation_fraction < 0.05
    for rec in records:
        assert np.isfinite(rec.e_pos).all() and np.isfinite(rec.torque).all()
        for name, series in rec.weight_norms.items():
            term = getattr(cfg.networks, name.split("_", 1)[1])
            bound = term.W_bound if name.startswith("W") else term.V_bound
            assert np.nanmax(series) <= bound
    m = second
    assert set(m.weight_norms) == {"W_M", "V_M", "W_B", "V_B", "W_g", "V_g", "W_tau", "V_tau"}
    assert m.weight_norms["W_g"] > 0
    assert math.isfinite(m.model_error["g_rel_mean"]) and math.isfinite(m.model_error["M_rel_mean"])


@pytest.mark.slow
@pytest.mark.parametrize("held_rows", [4, 4096], ids=["in-pieces", "one-batch"])
def test_the_model_comparison_matches_the_model_at_each_sampled_step(monkeypatch, held_rows):
    """ĝx and M̂x against the rigid-body model, evaluated in batches after the steps, equal the same
    relative errors computed at each sampled step from the plant's ground truth."""
    import torch

    import torch_nnosc.workflow.experiment as experiment
    from torch_nnosc.model.dynamics import TaskSpaceDynamics

    monkeypatch.setattr(experiment, "_MODEL_ROWS", held_rows)
    cfg = _cfg(extra=["run.batch_size=2", "logging.model_stride=50"])
    exp = Experiment(cfg)
    model = TaskSpaceDynamics(exp.plant.robot, dtype=torch.float64, check_singular=False)
    direct = {}

    def at_step(k, _q):
        if k % 50 == 0:
            truth, est = exp.plant.ground_truth(), exp.controller.last_terms
            terms = model.terms_tensor(truth.q.double(), truth.qd.double())
            g = (est.g.double() - terms.gx).norm(dim=-1) / terms.gx.norm(dim=-1)
            M = (est.M.double() - terms.Mx).flatten(1).norm(dim=-1) / terms.Mx.flatten(1).norm(dim=-1)
            direct[k // 50] = (g.numpy(), M.numpy())

    rec = exp.run(seconds=0.6, on_step=at_step)
    assert rec.g_rel.shape == (12, 2) and sorted(direct) == list(range(12))
    np.testing.assert_allclose(rec.g_rel, np.stack([direct[j][0] for j in range(12)]), rtol=1e-12, atol=0)
    np.testing.assert_allclose(rec.M_rel, np.stack([direct[j][1] for j in range(12)]), rtol=1e-12, atol=0)
    assert rec.metrics.model_error["g_rel_mean"] == pytest.approx(float(rec.g_rel.mean()))


@pytest.mark.slow
def test_metrics_are_computed_from_the_ground_truth():
    """max/RMS ‖e_pos‖ against the recorded MuJoCo tool positions; 'after the first period' starts at
    one trajectory period (here 1 s, so that a 1.5 s run has one)."""
    cfg = _cfg("lagrangian", ["warmup.seconds=1.5", "trajectory.period=1.0"])
    rec = Experiment(cfg).run()
    e = np.linalg.norm(rec.p_desired - rec.p_actual[:, 0], axis=1)
    m = rec.metrics
    assert m.max_pos_mm == pytest.approx(e.max() * 1e3)
    assert m.rms_pos_mm == pytest.approx(np.sqrt((e**2).mean()) * 1e3)
    assert m.max_pos_mm_after_first_period == pytest.approx(e[1000:].max() * 1e3)
    assert m.max_ori_deg == pytest.approx(math.degrees(rec.e_ori.max()))
    assert m.per_robot_max_pos_mm == pytest.approx([e.max() * 1e3])
    assert m.seconds == pytest.approx(1.5) and m.status == "ok" and m.diverged_robots == 0
    assert rec.t.shape == (1500,) and rec.torque.shape == (150, 1, 6)  # every 10th step


@pytest.mark.slow
def test_divergence_stops_with_a_clear_status():
    """A velocity gain far beyond what the filtered velocity's lag allows: the loop is unstable, the
    run stops when the error crosses the bound, with a message, and nothing non-finite was recorded."""
    cfg = _cfg("lagrangian", ["warmup.seconds=1.0", "controller.Kv=5000", "run.divergence_bound_m=0.02"])
    rec = Experiment(cfg).run()
    m = rec.metrics
    assert m.status == "diverged" and m.diverged_robots == 1
    assert "exceeds the divergence bound 20 mm at t = " in m.message
    assert 0 < m.seconds < 1.0
    n = int(round(m.seconds / DT))
    assert np.isfinite(rec.e_pos[:n]).all()


@pytest.mark.slow
def test_one_diverging_robot_leaves_the_others_metrics_unchanged():
    """B = 3 with Kv {per_robot: [preset, 5000, preset]}: robot 1 diverges, the run goes on for the
    others, and their errors equal a single-robot run with the preset over the whole second."""
    cfg = _cfg(
        "lagrangian",
        [
            "warmup.seconds=1.0",
            "run.batch_size=3",
            "run.divergence_bound_m=0.02",
            f"controller.Kv={{per_robot: [{KV}, 5000, {KV}]}}",
        ],
    )
    rec = Experiment(cfg).run()
    m = rec.metrics
    assert m.status == "diverged" and m.diverged_robots == 1 and "robots [1]" in m.message
    assert m.seconds == pytest.approx(1.0)
    single = Experiment(_cfg("lagrangian", ["warmup.seconds=1.0"])).run()
    for b in (0, 2):
        np.testing.assert_allclose(rec.e_pos[:, b], single.e_pos[:, 0], rtol=1e-9, atol=1e-12)
        assert m.per_robot_max_pos_mm[b] == pytest.approx(single.metrics.max_pos_mm, rel=1e-9)
    assert m.per_robot_max_pos_mm[1] <= 20.0 + 1e-6  # its metrics stop at the bound


@pytest.mark.slow
def test_one_robot_at_a_singularity_leaves_the_others_running():
    """B = 3 with Λ1 {per_robot: [30, 3000, 30]}: robot 1 swings into a singular pose; only it should
    count as diverged, and the others should finish the run with their single-robot errors."""
    cfg = _cfg(extra=["warmup.seconds=0.6", "run.batch_size=3", "controller.lambda_1={per_robot: [30, 3000, 30]}"])
    m = Experiment(cfg).run().metrics
    assert m.status == "diverged"
    assert m.diverged_robots == 1
    assert m.seconds == pytest.approx(0.6)
    single = Experiment(_cfg(extra=["warmup.seconds=0.6", "controller.lambda_1=30"])).run().metrics
    assert m.per_robot_max_pos_mm[0] == pytest.approx(single.max_pos_mm, rel=1e-9)


def test_a_bad_trajectory_is_refused_before_any_simulation():
    with pytest.raises(TrajectoryError, match="leaves the workspace at t = "):
        Experiment(_cfg(extra=["trajectory.size=0.9"]))


@pytest.mark.slow
def test_payload_is_unknown_to_the_controller_but_felt():
    """A 3 kg payload from the start: the model-based controller does not know it, the tool hangs lower."""
    light = Experiment(_cfg("lagrangian", ["warmup.seconds=1.0"])).run()
    heavy = Experiment(_cfg("lagrangian", ["warmup.seconds=1.0", "plant.payload_mass=3.0"])).run()

    def sag(r):
        return float(np.mean(r.p_desired[500:, 2] - r.p_actual[500:, 0, 2]))  # [m], z error

    # about 29 N / (Kp Mx) lower
    assert sag(heavy) > sag(light) + 1e-3
    assert light.metrics.payload == {} and heavy.metrics.payload == {}  # no pick-up inside the run


@pytest.mark.slow
def test_payload_recovery_metrics():
    """Observer on the PUMA, 5 kg picked up at 1.0 s of a 2.0 s run: the recovery keys are present and
    equal their definitions recomputed from the ground-truth error; the recovery is finite."""
    cfg = _cfg(extra=["warmup.seconds=2.0", "plant.payload_mass=5.0", "plant.payload_at=1.0"])
    rec = Experiment(cfg).run()
    m = rec.metrics
    assert m.status == "ok"
    p = m.payload
    assert set(p) == {"payload_at_s", "level_mm", "peak_mm", "recovery_s", "lasting_mm"}
    assert p["payload_at_s"] == 1.0
    e = rec.e_pos[:, 0]
    k0 = 1000
    level = e[k0 - 1000 : k0].max()
    assert p["level_mm"] == pytest.approx(level * 1e3)
    assert p["peak_mm"] == pytest.approx(e[k0:].max() * 1e3)
    assert p["lasting_mm"] == pytest.approx(e[max(k0, len(e) - int(round(cfg.trajectory.period / DT))) :].max() * 1e3)
    over = np.flatnonzero(e[k0:] > 2 * level)
    expected = (over.max() + 1) * DT if over.size else 0.0
    assert p["recovery_s"] is not None and math.isfinite(p["recovery_s"])
    assert p["recovery_s"] == pytest.approx(expected, abs=1e-12) and 0.0 <= p["recovery_s"] < 1.0
    table = format_table1(
        {
            "controllers": {
                "obs": {
                    "type": "nn_observer",
                    "max_pos_mm": m.max_pos_mm,
                    "max_ori_deg": m.max_ori_deg,
                    "rms_pos_mm": m.rms_pos_mm,
                    "status": m.status,
                    "payload": p,
                }
            }
        }
    )
    assert "payload peak (mm)" in table and "recovery (s)" in table


@pytest.mark.slow
def test_the_payload_is_picked_up_at_payload_at():
    """Before payload_at the run equals a run without payload; after it, the payload is felt."""
    plain = Experiment(_cfg("lagrangian", ["warmup.seconds=0.7"])).run()
    late = Experiment(
        _cfg("lagrangian", ["warmup.seconds=0.7", "plant.payload_mass=5.0", "plant.payload_at=0.5"])
    ).run()
    np.testing.assert_allclose(late.e_pos[:500, 0], plain.e_pos[:500, 0], rtol=1e-9, atol=1e-12)
    assert np.abs(late.e_pos[600:, 0] - plain.e_pos[600:, 0]).max() > 1e-4  # [m]


def test_a_payload_at_the_first_step_does_not_crash_the_metrics():
    cfg = _cfg("lagrangian", ["warmup.seconds=0.05", "plant.payload_mass=1.0", "plant.payload_at=0.0004"])
    assert Experiment(cfg).run().metrics.status == "ok"


@pytest.mark.slow
def test_table1_ordering_on_a_short_run():
    """One 1 s measured run per default preset, from zero weights (no warm-up pass): the observer's
    max position error is below the baseline's, which is below the filtered controller's, and in
    orientation observer < filtered < baseline — the paper's Table 1 orderings.

    Why 1 s from zero weights: the largest error of such a run comes in the speed ramp (t ≈ 0.6 s)
    while the networks are still learning, and there the filtered preset is 3.7 times off the
    observer (a factor 2 is asserted). That gap is the presets' tuning, not the method: the filtered
    preset needs much stronger leakage (κ = 0.05, κ_M = κ_B = 1 against 0.001 and 0.02) and a 10 times
    lower F_M to stay free of torque chatter, so it learns more slowly (with the observer's leakages it
    tracks as well). Longer runs after warm-up shrink the gap (one pass: 1.6 times), and shorter runs
    (0.5 s) end before the ramp's peak and flip the orientation ordering."""
    configs = {
        n: _cfg(n, ["warmup.passes=0", "warmup.seconds=1.0"]) for n in ("nn_observer", "nn_filtered", "lagrangian")
    }
    result = run_table1(configs, report=None)
    r = result["controllers"]
    assert all(v["status"] == "ok" for v in r.values())
    obs, filt, lag = r["nn_observer"], r["nn_filtered"], r["lagrangian"]
    assert 2 * obs["max_pos_mm"] < filt["max_pos_mm"]
    assert obs["max_pos_mm"] < lag["max_pos_mm"] < filt["max_pos_mm"]
    assert obs["max_ori_deg"] < filt["max_ori_deg"] < lag["max_ori_deg"]
    assert result["paper"] == PAPER_TABLE1
    table = format_table1(result)
    for name in configs:
        assert LABELS[name] in table
    assert "6.80 / 6.58" in table and "28.80 / 7.83" in table and "7.90 / 11.16" in table


@pytest.mark.slow
def test_table1_structure():
    """Learning controllers get their warm-up passes, the baseline none; the result is plain data."""
    configs = {n: _cfg(n, ["warmup.passes=1", "warmup.seconds=0.3"]) for n in ("nn_observer", "lagrangian")}
    result = run_table1(configs, report=None)
    assert set(result["controllers"]) == {"nn_observer", "lagrangian"}
    obs = result["controllers"]["nn_observer"]
    assert {"max_pos_mm", "max_ori_deg", "rms_pos_mm", "passes", "measured", "status", "payload"} <= set(obs)
    assert len(obs["passes"]) == 1 and len(result["controllers"]["lagrangian"]["passes"]) == 0
    assert obs["measured"]["max_pos_mm"] == obs["max_pos_mm"]
    assert obs["failed_pass"] is None and obs["status"] == obs["measured"]["status"] == "ok"
    assert json.loads(json.dumps(result))["controllers"]["lagrangian"]["type"] == "lagrangian"
    assert result["machine"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()


def test_run_metrics_round_trip_through_plain_data():
    """to_dict → JSON → from_dict gives the same metrics (NaN fields and nested dicts included);
    unknown keys of a newer writer are ignored."""
    m = RunMetrics(
        status="diverged",
        message="x",
        seconds=1.5,
        max_pos_mm=3.25,
        rms_pos_mm=1.0,
        max_ori_deg=0.5,
        per_robot_max_pos_mm=[3.25, 1.0],
        diverged_robots=1,
        payload={"payload_at_s": 1.0, "level_mm": 1.0, "peak_mm": 2.0, "recovery_s": None, "lasting_mm": 1.5},
        weight_norms={"W_g": 3.0},
        model_error={"g_rel_mean": 0.1},
    )
    data = json.loads(json.dumps(m.to_dict()))
    back = RunMetrics.from_dict({**data, "from_the_future": 1})
    assert back.to_dict().keys() == m.to_dict().keys()
    for key, value in m.to_dict().items():
        other = getattr(back, key)
        if isinstance(value, float) and math.isnan(value):
            assert math.isnan(other), key
        else:
            assert other == value, key
    assert math.isnan(back.null_space_max_rad)
    assert RunMetrics.from_dict({}).status == "ok"
