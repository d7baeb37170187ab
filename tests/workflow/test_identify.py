"""Identification (torch_nnosc.workflow.identify): the pure refit on synthetic data with known answers, the
low-pass, the regression target, the new features, and ``identify`` end to end on a short run."""

import copy
import math

import numpy as np
import pytest
import torch

from torch_nnosc.errors import CheckpointError, ConfigError, NonFiniteError, OutputError, ShapeError, TrajectoryError
from torch_nnosc.workflow import identify as ident
from torch_nnosc.workflow.checkpoint import load_checkpoint, load_controller
from torch_nnosc.workflow.config import IdentifyConfig

SPEC = IdentifyConfig()


def _features(B, N, k, seed):
    gen = torch.Generator().manual_seed(seed)
    return torch.rand(B, N, k, generator=gen, dtype=torch.float64)


# --- refit_output_layers ------------------------------------------------------------------------------
def test_refit_recovers_known_weights_from_exact_data():
    B, N = 2, 3000
    Phi_g, Phi_tau = _features(B, N, 10, 0), _features(B, N, 8, 1)
    gen = torch.Generator().manual_seed(2)
    W_g, W_tau = (torch.randn(B, k, 6, generator=gen, dtype=torch.float64) * 20 for k in (10, 8))
    Y = Phi_g @ W_g + Phi_tau @ W_tau
    got_g, got_tau, report = ident.refit_output_layers(Phi_g, Phi_tau, Y, ridge=0.0)
    torch.testing.assert_close(got_g, W_g, rtol=0, atol=1e-7)
    torch.testing.assert_close(got_tau, W_tau, rtol=0, atol=1e-7)
    assert report.residual_rel.max() < 1e-10 and report.rows == N
    assert np.all(report.condition < ident.COND_WARNING) and not report.warnings
    assert np.isnan(report.constraint_rms).all()  # no constraint rows given


def test_refit_with_noise_is_unbiased_and_the_ridge_shrinks():
    B, N = 1, 20000
    Phi_g, Phi_tau = _features(B, N, 6, 3), _features(B, N, 4, 4)
    W_g = torch.full((B, 6, 3), 5.0, dtype=torch.float64)
    W_tau = -torch.ones(B, 4, 3, dtype=torch.float64)
    gen = torch.Generator().manual_seed(5)
    Y = Phi_g @ W_g + Phi_tau @ W_tau + 0.01 * torch.randn(B, N, 3, generator=gen, dtype=torch.float64)
    got_g, got_tau, report = ident.refit_output_layers(Phi_g, Phi_tau, Y, ridge=0.0)
    assert float((got_g - W_g).abs().max()) < 0.05 and float((got_tau - W_tau).abs().max()) < 0.05
    norms = []
    for ridge in (0.0, 1e-2, 1.0):
        g, t, rep = ident.refit_output_layers(Phi_g, Phi_tau, Y, ridge=ridge)
        norms.append((float(torch.cat([g, t], 1).norm()), float(rep.residual_rel.max())))
    assert norms[0][0] > norms[1][0] > norms[2][0]  # the ridge shrinks the weights ...
    assert norms[0][1] < norms[1][1] < norms[2][1]  # ... and costs residual


def _gravity_and_coulomb(seed=0, N=4000):
    """y = g(q) + c·sign(q̇): ĝ's features see q only, τ̂'s see a steep sign of q̇ (σ = ½ at rest), so a
    constant can be carried by either network: only the constraint rows say which."""
    gen = torch.Generator().manual_seed(seed)
    q = torch.rand(1, N, 1, generator=gen, dtype=torch.float64) * 2 - 1
    qd = torch.randn(1, N, 1, generator=gen, dtype=torch.float64)
    Phi_g = torch.cat([torch.ones_like(q), q, q**2], dim=-1)  # g(q) = 3 + 2q − q²
    Phi_tau = torch.sigmoid(torch.cat([50 * qd, -50 * qd], dim=-1))  # ≈ (1 ± sign q̇)/2: they sum to 1
    y = (3 + 2 * q - q**2) + 4.0 * (Phi_tau[..., :1] - Phi_tau[..., 1:])  # Coulomb of ±4 around zero
    Phi_tau0 = torch.sigmoid(torch.zeros(1, 500, 2, dtype=torch.float64))
    return Phi_g, Phi_tau, y, Phi_tau0, q


def test_constraint_rows_make_the_friction_network_zero_at_rest():
    Phi_g, Phi_tau, Y, Phi_tau0, q = _gravity_and_coulomb()
    W_g, W_tau, report = ident.refit_output_layers(Phi_g, Phi_tau, Y, Phi_tau0, ridge=1e-6, constraint_weight=1.0)
    assert report.constraint_rms[0] < 0.05  # τ̂x(q, 0) ≈ 0 (was 4 N without, below)
    assert not report.warnings and report.condition[0] < 1e4  # the rows make the problem well posed
    g_true = 3 + 2 * q - q**2
    assert float(((Phi_g @ W_g) - g_true).abs().max()) < 0.05  # so the constant went to gravity
    free_g, free_tau, free = ident.refit_output_layers(Phi_g, Phi_tau, Y, None, ridge=1e-2)
    tau0_free = float((Phi_tau0 @ free_tau).abs().mean())
    assert tau0_free > 1.0  # without the rows the constant is split by the ridge
    assert float(((Phi_g @ free_g) - g_true).abs().max()) > 0.5


def test_bad_conditioning_is_reported_not_hidden():
    Phi_g = _features(1, 2000, 5, 6)
    Phi_g = torch.cat([Phi_g, Phi_g[..., :1] * (1 + 1e-9)], dim=-1)  # two columns the same direction
    Phi_tau = _features(1, 2000, 3, 7)
    Y = Phi_g[..., :3] * 2.0
    W_g, W_tau, report = ident.refit_output_layers(Phi_g, Phi_tau, Y, ridge=1e-2)
    assert report.condition[0] > ident.COND_WARNING
    assert report.condition_ridge[0] < 1e4  # what was solved is well posed ...
    assert report.warnings and "ill-conditioned" in report.warnings[0]  # ... and the user is told
    assert torch.isfinite(W_g).all() and torch.isfinite(W_tau).all()
    exact = torch.cat([_features(1, 2000, 5, 6)] * 2, dim=-1)  # exactly singular without a ridge: a typed error
    with pytest.raises(ConfigError, match="singular"):
        ident.refit_output_layers(exact, Phi_tau, Y, ridge=0.0)


@pytest.mark.parametrize(
    "change, error, match",
    [
        (lambda a: {**a, "Y": a["Y"][:, :-1]}, ShapeError, "rows do not match"),
        (lambda a: {**a, "Phi_g": a["Phi_g"][0]}, ShapeError, r"\(B, N, k\)"),
        (lambda a: {**a, "Y": a["Y"] * math.nan}, NonFiniteError, "Y holds NaN"),
        (lambda a: {**a, "Phi_tau0": a["Phi_tau0"] * math.inf}, NonFiniteError, "Phi_tau0 holds"),
        (lambda a: {**a, "ridge": -1.0}, ConfigError, "ridge"),
        (lambda a: {**a, "Phi_tau0": torch.zeros(1, 5, 2, dtype=torch.float64)}, ShapeError, "Phi_tau0"),
    ],
)
def test_refit_refuses_inconsistent_input(change, error, match):
    base = {
        "Phi_g": _features(1, 100, 3, 0),
        "Phi_tau": _features(1, 100, 3, 1),
        "Y": _features(1, 100, 6, 2),
        "Phi_tau0": _features(1, 10, 3, 3),
        "ridge": 1e-2,
    }
    args = change(base)
    with pytest.raises(error, match=match):
        ident.refit_output_layers(args["Phi_g"], args["Phi_tau"], args["Y"], args["Phi_tau0"], ridge=args["ridge"])


# --- the low-pass, the features and the target ----------------------------------------------------------
def test_low_pass_is_causal_starts_without_a_step_and_matches_first_order():
    dt, fc = 1e-3, 10.0
    a = math.exp(-2 * math.pi * fc * dt)
    const = np.full((200, 2), 3.5)
    np.testing.assert_allclose(ident.causal_low_pass(const, dt, fc), const, rtol=0, atol=1e-12)
    step = np.r_[np.zeros(10), np.ones(300)]
    y = ident.causal_low_pass(step, dt, fc)
    k = np.arange(300)
    np.testing.assert_allclose(y[10:], 1 - a ** (k + 1), rtol=0, atol=1e-12)
    x = np.random.default_rng(0).normal(size=(400, 3))
    changed = x.copy()
    changed[250:] += 10.0
    np.testing.assert_array_equal(ident.causal_low_pass(x, dt, fc)[:250], ident.causal_low_pass(changed, dt, fc)[:250])
    W = np.random.default_rng(1).normal(size=(3, 2))  # a linear filter commutes with the regression
    np.testing.assert_allclose(ident.causal_low_pass(x @ W, dt, fc), ident.causal_low_pass(x, dt, fc) @ W, atol=1e-12)


def test_new_features_have_one_sign_node_per_joint_and_follow_the_seed():
    V_g, V_tau = ident.identification_features(6, 10, 2, SPEC)
    assert V_g.shape == (2, 13, 10) and V_tau.shape == (2, 19, 10)
    torch.testing.assert_close(V_g[0], V_g[1])  # every robot the same draw
    for j in range(6):
        column = V_tau[0, :, j]
        assert column[13 + j] == SPEC.sign_gain and int((column != 0).sum()) == 1
    assert int((V_tau[0, :, 6:] != 0).sum()) == 19 * 4  # the other nodes random
    assert float(V_g.std()) == pytest.approx(SPEC.g_init_scale, rel=0.2)
    again, _ = ident.identification_features(6, 10, 2, SPEC)
    other, _ = ident.identification_features(6, 10, 2, IdentifyConfig(seed=1))
    torch.testing.assert_close(again, V_g, rtol=0, atol=0)
    assert not torch.equal(other, V_g)
    _, few = ident.identification_features(7, 4, 1, SPEC)  # fewer hidden nodes than joints: all sign nodes
    assert int((few[0] != 0).sum()) == 4


def _synthetic_log(N=3000, dt=1e-3, path="circle"):
    """A log of a 6-joint arm with a constant, well-conditioned J and known task force F(t)."""
    t = np.arange(N) * dt
    gen = np.random.default_rng(0)
    J = np.eye(6) + 0.2 * gen.normal(size=(6, 6))
    xd = np.stack([0.1 * np.sin(2 * np.pi * 0.5 * t + i) for i in range(6)], axis=-1)  # x̂̇
    F = np.stack([10 + np.cos(2 * np.pi * 0.3 * t + i) for i in range(6)], axis=-1)
    tau = F @ J  # τ = Jᵀ F, row form
    q = np.stack([0.3 * np.sin(t + i) for i in range(6)], axis=-1)
    return (
        ident.IdentificationLog(
            path,
            dt,
            q[:, None],
            np.zeros((N, 1, 6)),
            xd[:, None],
            xd[:, None],
            np.broadcast_to(J, (N, 1, 6, 6)).copy(),
            tau[:, None],
        ),
        F,
        xd,
        t,
    )


def _kept(M0=None):
    """Warm-up weights with V = 0 (σ = ½ on every node): M̂x = M0 and B̂x = 0 exactly."""
    kept = {
        "V_M": torch.zeros(1, 13, 10, dtype=torch.float64),
        "V_B": torch.zeros(1, 19, 10, dtype=torch.float64),
        "W_M": torch.zeros(1, 10, 6, 6, dtype=torch.float64),
        "W_B": torch.zeros(1, 10, 6, 6, dtype=torch.float64),
    }
    if M0 is not None:
        kept["W_M"][:] = torch.as_tensor(M0) / (0.5 * 10)
    return kept


def test_regression_target_is_the_applied_task_force_minus_the_kept_inertia():
    lg, F, xd, t = _synthetic_log()
    spec = IdentifyConfig(drop_seconds=0.5, decimate=1, cutoff_hz=10.0)
    V_g, V_tau = ident.identification_features(6, 10, 1, spec)
    kw = dict(slope=1.0, task_velocity_scale=0.25, joint_velocity_scale=0.5, spec=spec)
    _, _, Y, _ = ident.regression_rows([lg], _kept(), V_g, V_tau, **kw)
    drop = 500
    expected = ident.causal_low_pass(F, lg.dt, spec.cutoff_hz)[drop + 1 :]
    np.testing.assert_allclose(Y[0].numpy(), expected, rtol=0, atol=1e-9)  # F = J⁻ᵀ τ recovered
    M0 = np.diag([2.0, 3.0, 4.0, 0.1, 0.2, 0.3])
    _, _, Y_M, _ = ident.regression_rows([lg], _kept(M0), V_g, V_tau, **kw)
    xdd = np.stack([0.1 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t + i) for i in range(6)], axis=-1)
    expected_M = ident.causal_low_pass(F - xdd @ M0.T, lg.dt, spec.cutoff_hz)[drop + 1 :]
    np.testing.assert_allclose(Y_M[0].numpy(), expected_M, rtol=0, atol=2e-3)  # ẍ by backward difference
    long_drop = IdentifyConfig(drop_seconds=3.0)
    with pytest.raises(ConfigError, match="drop_seconds"):
        ident.regression_rows([lg], _kept(), V_g, V_tau, **{**kw, "spec": long_drop})


def test_regression_rows_and_refit_recover_a_known_model_through_the_real_features():
    """A log made by known ĝx, τ̂x networks on the new features (J = I, M̂x = B̂x = 0): the whole path —
    features, low-pass, drop, decimation, solve — gives back a model that predicts the applied force."""
    spec = IdentifyConfig(drop_seconds=0.5, decimate=5, ridge=0.0, constraint_weight=0.0)
    V_g, V_tau = ident.identification_features(6, 10, 1, spec)
    N, dt = 6000, 1e-3
    t = np.arange(N) * dt
    q = np.stack([0.8 * np.sin(2 * np.pi * (0.3 + 0.11 * i) * t + i) for i in range(6)], axis=-1)
    qd = np.gradient(q, dt, axis=0)
    gen = torch.Generator().manual_seed(9)
    W_g, W_tau = (torch.randn(1, 10, 6, generator=gen, dtype=torch.float64) * 10 for _ in range(2))
    qt, qdt = torch.from_numpy(q)[None], torch.from_numpy(qd)[None]
    zq = torch.cat([torch.ones(1, N, 1, dtype=torch.float64), qt.sin(), qt.cos()], dim=-1)
    phi_g = torch.sigmoid(zq @ V_g)
    phi_tau = torch.sigmoid(torch.cat([zq, qdt / 0.5], dim=-1) @ V_tau)
    F = (phi_g @ W_g + phi_tau @ W_tau)[0].numpy()  # (N, 6) the "applied" task force, J = I
    eye = np.broadcast_to(np.eye(6), (N, 1, 6, 6)).copy()
    lg = ident.IdentificationLog(
        "circle", dt, q[:, None], qd[:, None], np.zeros((N, 1, 6)), np.zeros((N, 1, 6)), eye, F[:, None]
    )
    kw = dict(slope=1.0, task_velocity_scale=0.25, joint_velocity_scale=0.5, spec=spec)
    Phi_g, Phi_tau, Y, _ = ident.regression_rows([lg], _kept(), V_g, V_tau, **kw)
    assert Phi_g.shape == (1, (N - 501 + 4) // 5, 10)
    got_g, got_tau, report = ident.refit_output_layers(Phi_g, Phi_tau, Y, ridge=0.0)
    assert report.residual_rel.max() < 1e-6  # the filtered regression holds exactly
    pred = (phi_g @ got_g + phi_tau @ got_tau)[0].numpy()
    np.testing.assert_allclose(pred[500:], F[500:], rtol=0, atol=1e-4 * np.abs(F).max())


# --- identify end to end --------------------------------------------------------------------------------
FAST = ["controller.compile=false", "warmup.seconds=0.3", "identify.seconds=0.6", "identify.drop_seconds=0.1"]


@pytest.fixture(scope="module")
def warm(tmp_path_factory):
    from conftest import run_nnosc

    out = tmp_path_factory.mktemp("identify") / "obs"
    args = ["train", "--out", out, "--quiet"] + [x for kv in FAST for x in ("--set", kv)]
    result = run_nnosc(*args, "--set", "warmup.passes=1")
    assert result.returncode == 0, result.stderr
    return out / "last.pt"


@pytest.mark.slow
def test_identify_writes_a_safe_checkpoint_that_keeps_M_and_B(warm, tmp_path):
    out = tmp_path / "identified.pt"
    result = ident.identify(warm, out, overrides=["identify.decimate=1"], report=None)
    assert result.out == out and set(result.runs) == {"circle", "figure_eight", "sweep"}
    ckpt = torch.load(out, weights_only=True)  # plain data only
    source = load_checkpoint(warm)
    report = ckpt["identification"]
    assert report["paths"] == ["circle", "figure_eight", "sweep"] and report["fit"]["rows"] > 0
    assert 0 < report["fit"]["residual_rel"][0] < 1 and report["fit"]["condition"][0] > 1
    for t in ("M", "B"):  # the warm-up's M̂x, B̂x are kept
        for p in ("W", "V"):
            key = f"networks.nets.{t}.{p}"
            torch.testing.assert_close(ckpt["state_dict"][key], source["state_dict"][key], rtol=0, atol=0)
    V_g, V_tau = ident.identification_features(6, 10, 1, result.config.identify)
    torch.testing.assert_close(ckpt["state_dict"]["networks.nets.g.V"], V_g, rtol=0, atol=0)
    torch.testing.assert_close(ckpt["state_dict"]["networks.nets.tau.V"], V_tau, rtol=0, atol=0)
    assert float(ckpt["state_dict"]["networks.nets.g.W"].abs().max()) > 0
    controller, _, _ = load_controller(out, adapt=False)  # it loads as a controller
    assert torch.equal(controller.networks.nets["g"].W, ckpt["state_dict"]["networks.nets.g.W"])


@pytest.mark.slow
def test_identify_paths_and_refusals(warm, tmp_path):
    result = ident.identify(warm, None, paths=["sweep"], report=None)
    assert list(result.runs) == ["sweep"] and result.out is None
    with pytest.raises(OutputError, match="must not replace its source"):
        ident.identify(warm, warm, report=None)
    ready = []
    with pytest.raises(TrajectoryError, match="trajectory"):  # checked before any run: on_ready never called
        ident.identify(warm, None, overrides=["trajectory.size=2.0"], report=None, on_ready=ready.append)
    assert ready == []
    with pytest.raises(ConfigError, match="identify.paths"):
        ident.identify(warm, None, paths=["circle", "circle"], report=None)
    lagrangian = tmp_path / "lag"
    from conftest import run_nnosc

    args = ["train", "--config", "lagrangian", "--out", lagrangian, "--quiet"]
    assert run_nnosc(*args, *[x for kv in FAST for x in ("--set", kv)], "--set", "warmup.passes=1").returncode == 0
    with pytest.raises(CheckpointError, match="no networks"):
        ident.identify(lagrangian / "last.pt", None, report=None)


@pytest.mark.slow
def test_identify_is_deterministic(warm):
    a = ident.identify(warm, None, paths=["circle"], report=None)
    b = ident.identify(warm, None, paths=["circle"], report=None)
    for t in ("g", "tau"):
        assert torch.equal(a.controller.networks.nets[t].W, b.controller.networks.nets[t].W)
    assert copy.deepcopy(a.fit.to_dict()) == b.fit.to_dict()


@pytest.mark.slow
@pytest.mark.parametrize("args", [["--robot", "panda"], ["--config", "nn_filtered"]], ids=["panda", "nn_filtered"])
def test_identify_on_a_redundant_arm_and_on_the_filtered_controller(args, tmp_path):
    """7 joints (J⁺ᵀτ as the target, seven sign nodes) and the filtered controller (B̂x sees x̂̇)."""
    from conftest import run_nnosc

    sets = [x for kv in FAST for x in ("--set", kv)]
    result = run_nnosc("train", *args, "--out", tmp_path / "run", "--quiet", *sets, "--set", "warmup.passes=1")
    assert result.returncode == 0, result.stderr
    out = tmp_path / "identified.pt"
    res = ident.identify(tmp_path / "run" / "last.pt", out, overrides=["identify.decimate=1"], report=None)
    n = res.controller.n_dof
    V_tau = res.controller.networks.nets["tau"].V[0]
    assert V_tau.shape == (1 + 3 * n, 10) and int((V_tau[:, :n] != 0).sum()) == n  # one sign node per joint
    assert np.isfinite(res.fit.residual_rel).all() and res.fit.rows > 0
    controller, _, cfg = load_controller(out, adapt=False)
    assert cfg.controller.type == res.config.controller.type and controller.robot.name == res.controller.robot.name
