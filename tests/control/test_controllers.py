"""The three controllers at the call level: shapes, errors, the paper's equations rebuilt here from
their formulas, per-robot gains, the redundant-arm posture term, and closed-loop sanity runs."""

import copy
import functools
import json
import math

import mujoco
import numpy as np
import pytest
import torch

from torch_nnosc.control.controllers import LagrangianController, NNFilteredController, NNObserverController
from torch_nnosc.control.specs import NetworkGains, NetworkSpec, ObserverGains
from torch_nnosc.errors import ConfigError, NonFiniteError, ShapeError, SingularityError
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.robot import load_robot
from torch_nnosc.model.targets import TaskTarget
from torch_nnosc.sim.plant import Plant
from torch_nnosc.workflow.build import build_controller, build_plant, build_trajectory
from torch_nnosc.workflow.config import config_from_dict, config_to_dict, load_config

PRESETS = ("nn_observer", "nn_filtered", "lagrangian")
NN = ("nn_observer", "nn_filtered")
DT = 1e-3


@pytest.fixture
def home(home_q):
    """The PUMA's home pose, a fresh tensor per test (the shared fixture must never be mutated)."""
    return home_q.clone()


def _setup(name: str, batch: int = 1, overrides=(), robot=None):
    cfg = load_config(name, ["controller.compile=false", *overrides], robot=robot)
    controller = build_controller(cfg, batch)
    plant = build_plant(cfg, batch)
    traj, path = _trajectory(cfg.robot.model, json.dumps(config_to_dict(cfg.trajectory), sort_keys=True))
    return cfg, controller, plant, traj, path


@functools.cache
def _trajectory(robot: str, trajectory: str):
    """build_trajectory of a robot's trajectory section, once per module (its path check takes ~1 s)."""
    return build_trajectory(config_from_dict({"robot": {"model": robot}, "trajectory": json.loads(trajectory)}))


def _hold_target(kin: Kinematics, q) -> TaskTarget:
    """Hold the pose FK(q) at rest."""
    p, R = kin.forward_kinematics(q)
    z = torch.zeros(p.shape[0], 6, dtype=p.dtype)
    return TaskTarget(p, R, z, z)


def _run(controller, plant, traj, q0, steps):
    """Closed loop from q0 at rest; returns the last reading and the sampled targets (steps + 1)."""
    target = traj.sample(torch.arange(steps + 1) * DT)
    q = plant.reset(q0)
    controller.reset()
    for k in range(steps):
        q = plant.step(controller(q, target.row(k, plant.batch_size)))
    return q, target


def _state(controller) -> dict:
    return {k: v.clone() for k, v in controller.state_dict().items()}


def _assert_same_state(a: dict, b: dict):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


# --- independent rebuilds of the paper's formulas -------------------------------------------------
def _dphi(Ra, Rb):
    """Eq. (115): δϕ = −½ Σᵢ sᵢ(a) × sᵢ(b), columns sᵢ of the rotations."""
    return -0.5 * sum(torch.linalg.cross(Ra[..., :, i], Rb[..., :, i], dim=-1) for i in range(3))


def _net(W, V, z, slope=1.0):
    """Eq. (38)-(40): u = Wᵀ σ(a Vᵀ z) with σ the logistic function."""
    h = 1.0 / (1.0 + torch.exp(-slope * torch.einsum("bi,bik->bk", z, V)))
    return torch.einsum("bk,bk...->b...", h, W)


def _mv(A, x):
    return (A @ x.unsqueeze(-1)).squeeze(-1)


# --- call shape, errors -----------------------------------------------------------------------------
@pytest.mark.parametrize("name", PRESETS)
def test_one_call_shape_for_all_three(name):
    """(B, n) in, (B, n) float64 out; a batch-1 target broadcasts; shape and NaN errors name the argument."""
    _, c, plant, traj, path = _setup(name, batch=3)
    q = plant.reset(path.q[0])
    c.reset()
    target = traj.sample(torch.zeros(1))
    tau = c(q, target)
    assert tau.shape == (3, 6) and tau.dtype == torch.float64 and torch.isfinite(tau).all()
    with pytest.raises(ShapeError, match=r"q_measured: expected shape \(3, 6\)"):
        c(q[:, :5], target)
    with pytest.raises(ShapeError, match="target.p"):
        c(q, TaskTarget(torch.zeros(2, 3), target.R, target.xd_dot, target.xd_ddot))
    bad = q.clone()
    bad[1, 2] = math.nan
    with pytest.raises(NonFiniteError, match=r"q_measured: non-finite values in batch rows \[1\]"):
        c(bad, target)


@pytest.mark.parametrize("name", PRESETS)
def test_forwards_fast_path_and_its_general_path_give_the_same_torques(name):
    """Contiguous tensors of the controller's dtype and shapes go to the kernel as they are; every
    other form (numpy, a transposed view, a Parameter, a tuple target, a target of mixed batches, a
    list) takes the converting path. Two copies fed the same readings, one in each form, give the same torques
    and end with the same state."""
    _, fast, plant, traj, path = _setup(name, batch=2)
    slow = copy.deepcopy(fast)
    q = plant.reset(path.q[0])
    fast.reset()
    slow.reset()
    targets = traj.sample(torch.arange(6) * 1e-3)
    forms = [
        lambda q, t: (q.numpy(), t),
        lambda q, t: (q.T.contiguous().T, t),  # a transposed view: not contiguous
        lambda q, t: (torch.nn.Parameter(q.clone(), requires_grad=False), t),
        lambda q, t: (q, tuple(t)),
        lambda q, t: (q, TaskTarget(t.p.expand(2, 3), t.R, t.xd_dot, t.xd_ddot)),  # batches 2 and 1
        lambda q, t: (q.tolist(), t),
    ]
    for k, form in enumerate(forms):
        t = targets.row(k, 1)
        q_slow, t_slow = form(q, t)
        assert fast._inputs_ready(q, t) and not slow._inputs_ready(q_slow, t_slow)
        tau = fast(q, t)
        torch.testing.assert_close(slow(q_slow, t_slow), tau, rtol=0, atol=0)
        q = plant.step(tau)
    _assert_same_state(_state(fast), _state(slow))


def test_controllers_hold_no_plant():
    """A controller sees encoder readings only: no Plant object anywhere in its module tree."""
    for name in PRESETS:
        c = build_controller(load_config(name, ["controller.compile=false"]))
        assert not any(isinstance(v, Plant) for m in c.modules() for v in vars(m).values())


@pytest.mark.parametrize("name", PRESETS)
def test_bad_input_raises_and_changes_nothing(name, home):
    """NaN in q, a NaN target, a singular pose and (NN) a step that would overflow each raise their
    typed error and leave weights, observer and filters as they were: the next good call gives what a
    copy that never saw the bad calls gives."""
    _, c, plant, traj, path = _setup(name)
    q, target = _run(c, plant, traj, path.q[0], 150)
    t = target.row(150, 1)
    twin = copy.deepcopy(c)
    before = _state(c)
    bad_q = q.clone()
    bad_q[0, 3] = math.nan
    with pytest.raises(NonFiniteError, match="q_measured"):
        c(bad_q, t)
    _assert_same_state(before, _state(c))
    with pytest.raises(NonFiniteError, match="target.p"):
        c(q, TaskTarget(torch.full((1, 3), math.nan, dtype=torch.float64), t.R, t.xd_dot, t.xd_ddot))
    _assert_same_state(before, _state(c))
    q_sing = home.clone()[None]
    q_sing[0, 4] = 0.0  # q5 = 0: the PUMA's wrist singularity
    with pytest.raises(SingularityError, match="near a singularity"):
        c(q_sing, _hold_target(c.kinematics, q_sing))
    _assert_same_state(before, _state(c))
    if name != "lagrangian":
        with torch.no_grad():
            c.networks.nets["g"].W.fill_(1e308)  # ĝx overflows: a non-finite torque
        huge = _state(c)
        with pytest.raises(NonFiniteError, match="non-finite torques or state"):
            c(q, t)
        _assert_same_state(huge, _state(c))
        c.networks.nets["g"].W.copy_(before["networks.nets.g.W"])
        _assert_same_state(before, _state(c))
    torch.testing.assert_close(c(q, t), twin(q, t), rtol=0, atol=0)
    _assert_same_state(_state(twin), _state(c))


@pytest.mark.parametrize("name", PRESETS)
def test_singular_jacobian_raises_a_singularity_error(name, toolbox):
    """The toolbox's qz pose (all joints zero: a singular PUMA) is refused with SingularityError."""
    _, c, *_ = _setup(name)
    q = torch.tensor(toolbox["poses"]["qz"]["q"], dtype=torch.float64)
    assert float(torch.linalg.svdvals(Kinematics(c.robot).jacobian(q)).min()) < 1e-9  # the reference: singular
    with pytest.raises(SingularityError, match="near a singularity"):
        c(q, _hold_target(c.kinematics, q))


# --- eq. (17): every force comes from the networks ------------------------------------------------------
@pytest.mark.parametrize("name", NN)
def test_zero_weights_give_zero_torque_anywhere_and_adapt_only_off_target(name, home):
    """Section 4.1, no Kv·r term: with all weights zero F = 0, so τ = 0 exactly, at the target *and*
    away from it (where the model-based baseline pushes). Adapting at the target (s = 0 up to
    round-off) keeps weights and torque at round-off; one step away from it makes the weights, and
    the next torque, clearly non-zero."""
    _, c, *_ = _setup(name)
    at_target = _hold_target(c.kinematics, home)
    q_off = home + torch.tensor([0.02, -0.02, 0.01, 0.0, 0.0, 0.0], dtype=torch.float64)
    c.adapt = False
    for q in (home, q_off, q_off + 0.01):
        assert float(c(q.clone(), at_target).abs().max()) == 0.0
        assert float(c.last["F"].abs().max()) == 0.0
    assert float(c.last["s"].abs().max()) > 0.0
    _, lag, *_ = _setup("lagrangian")
    assert float(lag(q_off, at_target).abs().max()) > 1.0  # gravity and PD: not zero

    c.adapt = True
    c.reset()
    for _ in range(5):
        assert float(c(home.clone(), at_target).abs().max()) < 1e-20
    assert all(float(v.max()) < 1e-20 for v in c.networks.weight_norms().values())
    c.reset()
    assert float(c(q_off.clone(), at_target).abs().max()) < 1e-20  # F uses the weights before the update
    assert float(c.networks.weight_norms()["W_g"].max()) > 1e-6
    assert float(c(q_off.clone(), at_target).abs().max()) > 1e-3


@pytest.mark.parametrize("name", ["nn_filtered", "lagrangian"])
def test_the_controller_keeps_no_reference_to_the_callers_reading(name, home):
    """A reading passed to the controller is the caller's: reset() must not change it, and feeding one
    buffer updated in place must give the velocity estimate of fresh tensors (a backward difference)."""
    _, fresh, *_ = _setup(name)
    _, reused, *_ = _setup(name)
    target = _hold_target(fresh.kinematics, home)
    buffer = home.clone()[None]
    for k in range(5):
        reading = (home + 1e-3 * k)[None]
        fresh(reading.clone(), target)
        buffer.copy_(reading)
        reused(buffer, target)
    assert float(fresh.last["qhat_dot"].abs().min()) > 0.1  # [rad/s]: 1 mrad per ms, filtered
    torch.testing.assert_close(reused.last["qhat_dot"], fresh.last["qhat_dot"], rtol=0, atol=0)
    q = home.clone()
    fresh(q, target)
    fresh.reset()
    assert torch.equal(q, home)


def test_first_update_changes_only_output_weights(home):
    """From zero weights, eqs. (72)/(74)/(76)/(78) give V̇ = 0 (they are proportional to Ŵ): only Ŵ moves."""
    _, c, *_ = _setup("nn_observer")
    q = home.clone()
    c(q, _hold_target(c.kinematics, q))
    q2 = q + torch.tensor([1e-3, -1e-3, 0, 0, 0, 0], dtype=torch.float64)  # the arm sagged a little
    c(q2, _hold_target(c.kinematics, q))
    norms = c.networks.weight_norms()
    assert float(norms["W_g"]) > 1e-9 and float(norms["W_M"]) > 1e-9
    # V̇ ∝ Ŵ before the step, which is zero up to the round-off of s at the held target
    assert float(norms["V_g"]) < 1e-12 * float(norms["W_g"]) and float(norms["V_M"]) < 1e-12 * float(norms["W_M"])


def test_adaptation_switch_freezes_the_weights_and_switches_back(home):
    """adapt = False freezes the weights even off target; switching it back resumes adaptation."""
    _, c, *_ = _setup("nn_observer")
    c.adapt = False
    target = _hold_target(c.kinematics, home)
    for dq in (0.0, 1e-3, 2e-3):
        c(home + dq, target)
    assert all(float(v) == 0.0 for v in c.networks.weight_norms().values())
    c.adapt = True
    c(home + 3e-3, target)
    assert float(c.networks.weight_norms()["W_g"]) > 0.0


def test_observer_state_is_in_the_state_dict():
    """Weights, gains and observer state are buffers (saved with the controller); nothing is a Parameter."""
    _, c, *_ = _setup("nn_observer")
    keys = set(c.state_dict())
    assert {"observer.z", "observer.q_hat", "observer.initialized", "lambda_1", "observer.l_D"} <= keys
    assert {"networks.nets.M.W", "networks.nets.tau.V", "gains.g.F", "gains.M.kappa"} <= keys
    assert list(c.parameters()) == []
    _, f, *_ = _setup("nn_filtered")
    assert {"velocity_filter.q_prev", "velocity_filter.stages", "lam"} <= set(f.state_dict())


def test_to_float32_moves_every_buffer(home):
    """.to(float32) converts every floating buffer, and the call computes in float32."""
    _, c, *_ = _setup("nn_observer")
    c32 = c.to(torch.float32)
    assert all(b.dtype in (torch.float32, torch.bool) for b in c32.buffers())
    tau = c32(home.float(), _hold_target(Kinematics(dtype=torch.float32), home.float()))
    assert tau.dtype == torch.float32


# --- the equations, rebuilt independently ------------------------------------------------------------
def test_observer_step_is_eqs_17_to_22_31_32_112():
    """After 0.4 s of closed loop (non-zero weights, x̃ ≠ 0), one call of the observer controller
    against eqs. (113)-(117), (31), (18)-(22), (38)-(40), (17), τ = JᵀF, (112), (32) and the ĝx law
    (75), each rebuilt here from the paper's formula with the gains read from the config and the
    state read before the call."""
    cfg, c, plant, traj, path = _setup("nn_observer")
    q, target = _run(c, plant, traj, path.q[0], 400)
    t = target.row(400, 1)
    pre = _state(c)
    tau = c(q, t)
    last = c.last

    kin = Kinematics(c.robot)
    cc, nw = cfg.controller, cfg.networks
    L1 = torch.tensor(cc.lambda_1, dtype=torch.float64)
    L2, lD = float(cc.lambda_2), float(cc.l_D)
    xM = torch.tensor(cc.xdot_max, dtype=torch.float64)
    p, R = kin.forward_kinematics(q)
    J = kin.jacobian(q)
    p_hat, R_hat = kin.forward_kinematics(pre["observer.q_hat"])
    z = pre["observer.z"]
    x_tilde = torch.cat([p - p_hat, _dphi(R, R_hat)], -1)  # (114)-(117)
    xhat_dot = torch.clamp(z + (lD + L2) * x_tilde, -xM, xM)  # (31), clamp of section 4.5
    xr_dot = t.xd_dot + L1 * torch.cat([t.p - p_hat, _dphi(t.R, R_hat)], -1)  # (18): xd − x̂
    x0_dot = xhat_dot - L2 * x_tilde  # (19)
    xr_ddot = t.xd_ddot + L1 * (t.xd_dot - xhat_dot)  # (21)
    s = xr_dot - x0_dot  # (22)
    F_star = xr_ddot + L1 * s  # (20)
    qhat_dot = torch.linalg.solve(J, xhat_dot.unsqueeze(-1)).squeeze(-1)  # (112)
    zq = torch.cat([torch.ones(1, 1, dtype=torch.float64), torch.sin(q), torch.cos(q)], -1)
    M_hat = _net(pre["networks.nets.M.W"], pre["networks.nets.M.V"], zq, nw.slope)
    g_hat = _net(pre["networks.nets.g.W"], pre["networks.nets.g.V"], zq, nw.slope)
    B_hat = _net(
        pre["networks.nets.B.W"],
        pre["networks.nets.B.V"],
        torch.cat([zq, x0_dot / nw.task_velocity_scale], -1),
        nw.slope,
    )
    tau_hat = _net(
        pre["networks.nets.tau.W"],
        pre["networks.nets.tau.V"],
        torch.cat([zq, qhat_dot / nw.joint_velocity_scale], -1),
        nw.slope,
    )
    F = _mv(M_hat, F_star) + _mv(B_hat, xr_dot) + g_hat + tau_hat  # (17)

    ref = {
        "x_tilde": x_tilde,
        "xhat_dot": xhat_dot,
        "xr_dot": xr_dot,
        "x0_dot": x0_dot,
        "s": s,
        "F_star": F_star,
        "qhat_dot": qhat_dot,
        "M_hat": M_hat,
        "B_hat": B_hat,
        "g_hat": g_hat,
        "tau_hat": tau_hat,
        "F": F,
        "J": J,
    }
    assert float(x_tilde.abs().max()) > 0 and float(g_hat.abs().max()) > 1.0  # a non-trivial state
    for key, value in ref.items():
        torch.testing.assert_close(last[key], value, rtol=1e-10, atol=1e-12, msg=key)
    torch.testing.assert_close(tau, _mv(J.transpose(-1, -2), F), rtol=1e-10, atol=1e-12)  # τ = Jᵀ F
    torch.testing.assert_close(c.observer.z, z + DT * (xr_ddot + lD * L2 * x_tilde), rtol=1e-12, atol=1e-12)  # (32)
    torch.testing.assert_close(c.observer.q_hat, pre["observer.q_hat"] + DT * qhat_dot, rtol=1e-12, atol=1e-12)
    # (75): ŵ̇g,i = Fg,i (σg sᵢ − κ ŵg,i), with F_rows scaling the rows and the shared κ
    sigma = 1.0 / (1.0 + torch.exp(-nw.slope * torch.einsum("bi,bik->bk", zq, pre["networks.nets.g.V"])))
    Fg = nw.g.F * torch.tensor(nw.g.F_rows, dtype=torch.float64)
    W_g = pre["networks.nets.g.W"]
    kappa = nw.kappa if nw.g.kappa is None else nw.g.kappa
    W_dot = Fg * (sigma[:, :, None] * s[:, None, :] - kappa * W_g)
    torch.testing.assert_close(c.networks.nets["g"].W, W_g + DT * W_dot, rtol=1e-12, atol=1e-12)


def test_filtered_step_is_eqs_118_to_122():
    """One call of the filtered-velocity controller against the backward difference + first-order
    low-pass (α = 1 − exp(−2π f_c dt)), x̂̇ = J q̂̇, eqs. (119)-(122), (118) and τ = JᵀF, rebuilt here."""
    cfg, c, plant, traj, path = _setup("nn_filtered")
    q, target = _run(c, plant, traj, path.q[0], 400)
    t = target.row(400, 1)
    pre = _state(c)
    tau = c(q, t)
    last = c.last

    kin = Kinematics(c.robot)
    cc, nw = cfg.controller, cfg.networks
    assert cc.filter_order == 1
    lam = torch.tensor(cc.lam, dtype=torch.float64)
    alpha = 1.0 - math.exp(-2.0 * math.pi * cc.filter_cutoff_hz * DT)
    y_prev = pre["velocity_filter.stages"][0]
    qd = y_prev + alpha * ((q - pre["velocity_filter.q_prev"]) / DT - y_prev)
    p, R = kin.forward_kinematics(q)
    J = kin.jacobian(q)
    xhat_dot = _mv(J, qd)
    e = torch.cat([t.p - p, _dphi(t.R, R)], -1)
    xr_dot = t.xd_dot + lam * e  # (119)
    xr_ddot = t.xd_ddot + lam * (t.xd_dot - xhat_dot)  # (121)
    r = xr_dot - xhat_dot  # (122)
    F_star = xr_ddot + lam * r  # (120)
    zq = torch.cat([torch.ones(1, 1, dtype=torch.float64), torch.sin(q), torch.cos(q)], -1)
    M_hat = _net(pre["networks.nets.M.W"], pre["networks.nets.M.V"], zq, nw.slope)
    g_hat = _net(pre["networks.nets.g.W"], pre["networks.nets.g.V"], zq, nw.slope)
    B_hat = _net(
        pre["networks.nets.B.W"],
        pre["networks.nets.B.V"],
        torch.cat([zq, xhat_dot / nw.task_velocity_scale], -1),
        nw.slope,
    )
    tau_hat = _net(
        pre["networks.nets.tau.W"],
        pre["networks.nets.tau.V"],
        torch.cat([zq, qd / nw.joint_velocity_scale], -1),
        nw.slope,
    )
    F = _mv(M_hat, F_star) + _mv(B_hat, xr_dot) + g_hat + tau_hat  # (118)

    ref = {
        "qhat_dot": qd,
        "xhat_dot": xhat_dot,
        "xr_dot": xr_dot,
        "s": r,
        "F_star": F_star,
        "M_hat": M_hat,
        "B_hat": B_hat,
        "g_hat": g_hat,
        "tau_hat": tau_hat,
        "F": F,
    }
    assert float(g_hat.abs().max()) > 1.0
    for key, value in ref.items():
        torch.testing.assert_close(last[key], value, rtol=1e-10, atol=1e-12, msg=key)
    torch.testing.assert_close(tau, _mv(J.transpose(-1, -2), F), rtol=1e-10, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["puma560", "ur5e"])
def test_lagrangian_is_inverse_dynamics_with_mujocos_model(robot):
    """n = 6: τ = M J⁻¹ (a* − J̇ q̂̇) + c(q, q̂̇) + g(q) with a* = ẍd + Kv (ẋd − J q̂̇) + Kp e, where M
    (mj_fullM) and c + g (qfrc_bias) come from MuJoCo on the robot's own model file and J̇ q̂̇ from a
    central difference of J along q̂̇ (section 8, Khatib 1987)."""
    cfg, c, plant, traj, path = _setup("lagrangian", robot=robot)
    q, target = _run(c, plant, traj, path.q[0], 400)
    t = target.row(400, 1)
    tau = c(q, t)
    qd = c.last["qhat_dot"]
    kin = Kinematics(c.robot)
    p, R = kin.forward_kinematics(q)
    J = kin.jacobian(q)
    e = torch.cat([t.p - p, _dphi(t.R, R)], -1)
    Kp = torch.tensor(cfg.controller.Kp, dtype=torch.float64)
    Kv = torch.tensor(cfg.controller.Kv, dtype=torch.float64)
    a_star = t.xd_ddot + Kv * (t.xd_dot - _mv(J, qd)) + Kp * e
    h = 1e-6
    Jdot_qd = _mv((kin.jacobian(q + h * qd) - kin.jacobian(q - h * qd)) / (2 * h), qd)
    m = mujoco.MjModel.from_xml_path(str(c.robot.path))
    d = mujoco.MjData(m)
    d.qpos[:] = q[0].numpy()
    d.qvel[:] = qd[0].numpy()
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    qdd = np.linalg.solve(J[0].numpy(), (a_star - Jdot_qd)[0].numpy())
    expected = M @ qdd + d.qfrc_bias
    assert float(np.abs(qd.numpy()).max()) > 0.05  # the arm is moving: c(q, q̇) matters
    np.testing.assert_allclose(tau[0].numpy(), expected, rtol=1e-8, atol=1e-8 * np.abs(expected).max())
    torch.testing.assert_close(c.last["e"], e, rtol=1e-12, atol=1e-14)


# --- n = 7 ----------------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", PRESETS)
def test_panda_runs_end_to_end_with_its_posture_term(name):
    """n = 7: 0.3 s of closed loop at B = 2 gives (2, 7) torques, follows the circle and keeps the
    arm near its home posture (null-space term active)."""
    cfg, c, plant, traj, path = _setup(name, batch=2, robot="panda")
    assert c.n_dof == 7 and c.robot.is_redundant
    target = traj.sample(torch.arange(300) * DT)
    q = plant.reset(path.q[0])
    c.reset()
    worst = 0.0
    for k in range(300):
        tau = c(q, target.row(k, 2))
        assert tau.shape == (2, 7) and torch.isfinite(tau).all()
        q = plant.step(tau)
        p, _ = plant.ee_pose_ground_truth()
        worst = max(worst, float((p - target.p[k]).norm(dim=-1).max()))
    assert q.shape == (2, 7)
    assert worst < 0.01  # [m]
    home = c.robot.keyframe("home")
    assert np.abs(plant.joint_positions - home).max() < 0.2  # [rad]: the self-motion stays near home


@pytest.mark.parametrize("name", NN)
def test_nn_posture_torque_lies_in_the_kinematic_null_space(name):
    """With zero weights F = 0, so the NN controllers' torque is their whole posture term
    (I − J⁺J) Kp (q_home − q) (q̇_f = 0 on the first call). It equals that projection with an
    undamped pseudo-inverse up to the damping's λ²/σ² and gives J τ ≈ 0 to the same order."""
    cfg, c, *_ = _setup(name, batch=2, robot="panda")
    home = torch.tensor(c.robot.keyframe("home"), dtype=torch.float64)
    q = torch.stack([home + 0.1, home - 0.05])
    tau = c(q, _hold_target(c.kinematics, q))
    assert float(c.last["F"].abs().max()) == 0.0
    J = Kinematics(c.robot).jacobian(q)
    tau0 = cfg.controller.null_space.Kp * (home - q)
    N = torch.eye(7, dtype=torch.float64) - torch.linalg.pinv(J) @ J
    damping = (cfg.controller.min_singular_value / torch.linalg.svdvals(J).min(dim=-1).values) ** 2  # λ²/σ²
    assert float(tau.norm(dim=-1).min()) > 0.1
    for b in range(2):
        bound = 1.01 * float(damping[b])
        assert float((tau[b] - N[b] @ tau0[b]).norm()) <= bound * float(tau0[b].norm())
        assert float(_mv(J, tau)[b].norm()) <= bound * float(_mv(J, tau0)[b].norm())


def test_lagrangian_posture_torque_is_dynamically_consistent():
    """The baseline's posture term (I − Jᵀ J̄ᵀ) τ₀ adds no task acceleration: J M⁻¹ Δτ ≈ 0 with M from
    MuJoCo's mj_fullM, Δτ the torque change when only the posture gain changes (Khatib 1987)."""
    taus = {}
    for kp in (20.0, 45.0):
        _, c, *_ = _setup("lagrangian", batch=2, robot="panda", overrides=[f"controller.null_space.Kp={kp}"])
        home = torch.tensor(c.robot.keyframe("home"), dtype=torch.float64)
        q = torch.stack([home + 0.1, home - 0.05])
        taus[kp] = c(q, _hold_target(c.kinematics, q))
    delta = (taus[45.0] - taus[20.0]).numpy()
    J = Kinematics(c.robot).jacobian(q).numpy()
    m = mujoco.MjModel.from_xml_path(str(c.robot.path))
    d = mujoco.MjData(m)
    for b in range(2):
        d.qpos[:7] = q[b].numpy()
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        assert np.linalg.norm(delta[b]) > 0.1
        assert np.abs(J[b] @ np.linalg.solve(M[:7, :7], delta[b])).max() < 1e-9 * np.linalg.norm(delta[b])
        assert np.abs(J[b] @ delta[b]).max() > 1e-3  # not the kinematic projector: J Δτ ≠ 0


def test_zero_posture_gain_builds():
    """A zero posture gain validates in the config (non-negative), so it must build a controller."""
    _, c, *_ = _setup("lagrangian", robot="panda", overrides=["controller.null_space.Kp=0"])
    assert float(c.ns_Kp.abs().max()) == 0.0


# --- batches and per-robot gains -----------------------------------------------------------------------
_L1 = [[30, 30, 30, 10, 10, 10], [20, 25, 30, 8, 9, 10], [35, 35, 28, 12, 10, 11]]
_LD = [300, 250, 350]
_GF = [8000, 6000, 9000]
_KP = [[900, 900, 900, 100, 100, 100], [700, 800, 900, 80, 90, 100], [1000, 900, 950, 110, 100, 90]]


def _gain_overrides(name: str, robot: int | None):
    """--set overrides of three gain sets: per robot (robot None) or robot's own as plain values."""

    def pick(values):
        return f"{{per_robot: {values}}}" if robot is None else str(values[robot])

    if name == "nn_observer":
        out = [f"controller.lambda_1={pick(_L1)}", f"controller.l_D={pick(_LD)}", f"networks.g.F={pick(_GF)}"]
    elif name == "nn_filtered":
        out = [f"controller.lam={pick(_L1)}", f"networks.g.F={pick(_GF)}"]
    else:
        out = [f"controller.Kp={pick(_KP)}"]
    return out + (["run.batch_size=3"] if robot is None else [])


@pytest.mark.slow
@pytest.mark.parametrize("name", PRESETS)
def test_batch_with_per_robot_gains_equals_three_single_robots(name):
    """B = 3 robots with three gain sets ({per_robot: [...]}) and three start poses, 0.4 s of closed
    loop: each robot's torques equal a single-robot run with its own gains, step by step (1e-12)."""
    steps = 400
    cfg, cb, pb, traj, path = _setup(name, overrides=_gain_overrides(name, None), batch=3)
    target = traj.sample(torch.arange(steps) * DT)
    q0 = torch.stack([path.q[0], path.q[0] + 0.01, path.q[0] - 0.01])
    qb = pb.reset(q0)
    cb.reset()
    taus = []
    for k in range(steps):
        tau = cb(qb, target.row(k, 3))
        taus.append(tau)
        qb = pb.step(tau)
    spread = max(float((taus[k][0] - taus[k][1]).abs().max()) for k in range(steps))
    assert spread > 1e-3  # the gain sets (and starts) really differ
    for b in range(3):
        _, cs, ps, *_ = _setup(name, overrides=_gain_overrides(name, b))
        qs = ps.reset(q0[b])
        cs.reset()
        for k in range(steps):
            tau = cs(qs, target.row(k, 1))
            torch.testing.assert_close(tau, taus[k][b : b + 1], rtol=1e-12, atol=1e-12)
            qs = ps.step(tau)


def test_per_robot_gains_from_specs_equal_the_config_route(home):
    """ObserverGains / NetworkGains given per robot ((B, 6) and (B, 1) for task-axis gains, (B,) for a
    network's scalar gain) build the same controller as the config's {per_robot: [...]} form: the same
    gain buffers and the same torques. A (B,) list for a six-axis gain is refused (documented rule)."""
    cfg = load_config("nn_observer", ["controller.compile=false", *_gain_overrides("nn_observer", None)])
    from_cfg = build_controller(cfg)
    nets = dict(NetworkSpec().gains)
    nets["g"] = NetworkGains(F=torch.tensor(_GF, dtype=torch.float64), kappa=1e-3, F_rows=nets["g"].F_rows)
    direct = NNObserverController(
        load_robot("puma560"),
        batch_size=3,
        networks=NetworkSpec(gains=nets),
        gains=ObserverGains(lambda_1=torch.tensor(_L1, dtype=torch.float64), l_D=[[v] for v in _LD]),
    )
    for key in ("lambda_1", "observer.l_D", "observer.lambda_2", "gains.g.F", "gains.M.F"):
        torch.testing.assert_close(direct.state_dict()[key], from_cfg.state_dict()[key], rtol=0, atol=0, msg=key)
    assert float(direct.lambda_1[1, 0]) == 20.0 and float(direct.observer.l_D[2, 0]) == 350.0
    q = torch.stack([home, home + 0.01, home - 0.01])
    target = _hold_target(direct.kinematics, home)
    for _ in range(3):
        torch.testing.assert_close(direct(q, target), from_cfg(q, target), rtol=0, atol=0)
    with pytest.raises(ConfigError, match=r"l_D must be one value or 6 values, or one per robot"):
        NNObserverController(load_robot("puma560"), batch_size=3, gains=ObserverGains(l_D=_LD))


# --- closed-loop sanity -------------------------------------------------------------------------------
@pytest.mark.slow
def test_float32_controller_tracks_like_float64():
    """run.dtype=float32 tracks the circle like float64 over 0.8 s (the tool within 0.5 mm of it)."""
    tool, worst = {}, {}
    for dtype in ("float64", "float32"):
        cfg, c, plant, traj, path = _setup("nn_observer", overrides=[f"run.dtype={dtype}"])
        assert c.dtype == getattr(torch, dtype)
        q = plant.reset(path.q[0])
        c.reset()
        target = traj.sample(torch.arange(800) * DT).to(c.dtype)
        worst[dtype] = 0.0
        for k in range(800):
            p, _ = plant.ee_pose_ground_truth()
            worst[dtype] = max(worst[dtype], float((p[0].double() - target.p[k].double()).norm()))
            q = plant.step(c(q, target.row(k, 1)))
        tool[dtype] = plant.ee_pose_ground_truth()[0][0].double()
    assert worst["float32"] < 5e-3 and worst["float64"] < 5e-3
    assert float((tool["float32"] - tool["float64"]).norm()) < 5e-4  # [m]


@pytest.mark.slow
def test_observer_tracks_the_true_task_velocity():
    """x̂̇ against the plant's ground truth ẋ = J q̇ along the circle over 2 s, after the 1 s ramp
    (the controller never sees ẋ)."""
    _, c, plant, traj, path = _setup("nn_observer")
    n, first = 2000, 1000
    target = traj.sample(torch.arange(n) * DT)
    q = plant.reset(path.q[0])
    c.reset()
    err, speed = [], []
    for k in range(n):
        tau = c(q, target.row(k, 1))
        truth = plant.ground_truth()
        xdot = c.last["J"][0] @ truth.qd[0]
        err.append((c.last["xhat_dot"][0] - xdot).numpy())
        speed.append(xdot.numpy())
        q = plant.step(tau)
    err, speed = np.array(err[first:]), np.array(speed[first:])
    lin_err = np.linalg.norm(err[:, :3], axis=1)
    rms_speed = np.sqrt((np.linalg.norm(speed[:, :3], axis=1) ** 2).mean())
    assert rms_speed > 0.1  # [m/s]: the tool is moving
    assert np.sqrt((lin_err**2).mean()) < 0.1 * rms_speed  # a few % of the 0.24 m/s tool speed
    assert lin_err.max() < 0.05  # [m/s], bounded
    assert np.linalg.norm(err[:, 3:], axis=1).max() < 0.15  # [rad/s], encoder-quantisation level


@pytest.mark.slow
def test_lagrangian_with_a_perfect_plant_tracks_closely():
    """Frictionless plant, exact encoders, a fast velocity filter: the model-based baseline then
    leaves only the residual of the filter lag over 2 s (the model itself is exact)."""
    _, c, plant, traj, path = _setup(
        "lagrangian",
        overrides=[
            "plant.friction=false",
            "plant.quantize=false",
            "controller.filter_cutoff_hz=200",
            "controller.filter_order=1",
        ],
    )
    n = 2000
    target = traj.sample(torch.arange(n) * DT)
    q = plant.reset(path.q[0])
    c.reset()
    worst = 0.0
    for k in range(n):
        p, _ = plant.ee_pose_ground_truth()
        worst = max(worst, float((p[0] - target.p[k]).norm()))
        q = plant.step(c(q, target.row(k, 1)))
    assert worst < 5e-4


def test_constructors_take_the_robot_and_specs_directly(home):
    """The three classes build without a config (default specs) and name their controller type."""
    robot = load_robot("puma560")
    for cls, name in (
        (NNObserverController, "nn_observer"),
        (NNFilteredController, "nn_filtered"),
        (LagrangianController, "lagrangian"),
    ):
        c = cls(robot, batch_size=2)
        assert name == c.CONTROLLER_TYPE and not c.compiled
        tau = c(torch.stack([home, home]), _hold_target(c.kinematics, home))
        assert tau.shape == (2, 6) and torch.isfinite(tau).all()
