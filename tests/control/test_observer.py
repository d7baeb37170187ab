"""torch_nnosc.control.observer: the pure steps of eqs. 31-32 and 112-117, driven by a known joint motion
q(t) (its velocity and acceleration known in closed form), and the module's state."""

import math

import pytest
import torch

from torch_nnosc.control.observer import (
    VelocityObserver,
    joint_velocity_eq112,
    observer_advance_eq32,
    observer_initialise,
    observer_velocity_eq31,
)
from torch_nnosc.control.specs import ObserverGains
from torch_nnosc.model.kinematics import Kinematics, jacobian_dot_from_jacobian, pose_error
from torch_nnosc.model.linalg import jacobian_inverse_tensor
from torch_nnosc.model.robot import load_robot

F64 = torch.float64
XDOT_MAX = torch.tensor([[1.0, 1.0, 1.0, 3.0, 3.0, 3.0]], dtype=F64)


def _motion(t: float, q0: torch.Tensor, scale: float = 1.0):
    """q(t) = q0 + a sin(w t + φ), with q̇ and q̈: ``(1, n)`` each (a smooth known motion)."""
    n = q0.shape[-1]
    a = scale * torch.tensor([0.08, 0.05, 0.06, 0.12, 0.08, 0.15, 0.1][:n], dtype=F64)
    w = torch.tensor([2.0, 2.6, 1.4, 4.0, 3.4, 4.6, 2.2][:n], dtype=F64)
    phi = torch.tensor([0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0][:n], dtype=F64)
    arg = w * t + phi
    return tuple(x.unsqueeze(0) for x in (q0 + a * torch.sin(arg), a * w * torch.cos(arg), -a * w * w * torch.sin(arg)))


def _run_observer(kin, seconds, dt, l_D=300.0, lambda_2=60.0, null_space=True, scale=1.0):
    """Feed the observer the true task acceleration ẍ = J q̈ + J̇ q̇ as ẍr (eq. 32), starting from
    x̂ = x, x̂̇ = 0 while the arm already moves. Returns per step (t, |x̃|, |x̂̇ − ẋ|, |q̂ − q|), max norms."""
    n = kin.n_dof
    q0 = torch.tensor(kin.robot.keyframe("home"), dtype=F64)
    lD, L2 = torch.full((1, 6), l_D, dtype=F64), torch.full((1, 6), lambda_2, dtype=F64)
    z, q_hat, init = torch.zeros(1, 6, dtype=F64), torch.zeros(1, n, dtype=F64), torch.zeros(1, dtype=torch.bool)
    redundant = n > 6
    out = []
    for k in range(int(round(seconds / dt))):
        q, qd, qdd = _motion(k * dt, q0, scale)
        z, q_hat = observer_initialise(z, q_hat, init, q)
        init = torch.ones_like(init)
        p, R, J = kin.fk_jacobian(q)
        p_hat, R_hat = kin.forward_kinematics(q_hat)
        x_tilde = pose_error(p, R, p_hat, R_hat)  # (114)-(117)
        xhat_dot = observer_velocity_eq31(z, x_tilde, lD, L2, XDOT_MAX)  # (31)
        x_dot = (J @ qd.unsqueeze(-1)).squeeze(-1)
        x_ddot = ((J @ qdd.unsqueeze(-1)) + jacobian_dot_from_jacobian(J, qd) @ qd.unsqueeze(-1)).squeeze(-1)
        J_inv, _ = jacobian_inverse_tensor(J, 1e-3 if redundant else 0.0)
        null_rate = lD.min(dim=-1).values if (redundant and null_space) else None
        qhat_dot = joint_velocity_eq112(J, J_inv, xhat_dot, q, q_hat, null_rate)  # (112)
        out.append(
            (
                k * dt,
                float(x_tilde.abs().max()),
                float((xhat_dot - x_dot).abs().max()),
                float((q_hat - q).abs().max()),
                float(x_dot[:, :3].abs().max()),
            )
        )
        z, q_hat = observer_advance_eq32(z, q_hat, x_ddot, x_tilde, qhat_dot, lD, L2, dt)  # (32), q̂ = ∫ q̂̇
    return out


@pytest.mark.parametrize("name", ["puma560", "panda"])
def test_observer_error_converges_for_a_known_motion(name):
    """x̂̇(0) = 0 while ẋ(0) ≠ 0: the error decays at the rates lD, Λ2 to a residual of first order in dt
    (forward Euler: halving dt halves the velocity residual), and x̃ → 0."""
    kin = Kinematics(load_robot(name))
    coarse = _run_observer(kin, 0.3, 1e-3)
    fine = _run_observer(kin, 0.3, 5e-4)
    assert coarse[0][2] > 0.2  # a real initial velocity error
    assert max(s[4] for s in coarse) < 0.8  # below the clamp ẋM = 1 m/s: eq. (31) without saturation
    late = [s for s in coarse if s[0] >= 0.2]
    late_fine = [s for s in fine if s[0] >= 0.2]
    assert max(s[1] for s in late) < 2e-5  # x̃ → 0 (0.2 s = 12 time constants 1/Λ2)
    v_coarse, v_fine = max(s[2] for s in late), max(s[2] for s in late_fine)
    assert v_coarse < 5e-3 * coarse[0][2] / 0.2
    assert 1.6 < v_coarse / v_fine < 2.4  # O(dt): the discrete observer converges to ẋ as dt → 0
    assert max(s[3] for s in late) < 5e-4  # q̂ tracks q (for n = 7 with the null-space lag q̇_null / min(lD))


def test_null_space_correction_keeps_q_hat_on_the_measured_q_for_n7():
    """Panda (n = 7): with the (I − J⁺J)(q − q̂) min(lD) term q̂ stays within 2e-3 rad of q (5e-4 after the
    transient); without it q̂ drifts along the self-motion (the task-space error x̃ stays small either way)."""
    kin = Kinematics(load_robot("panda"))
    with_ns = _run_observer(kin, 0.3, 1e-3, null_space=True)
    without = _run_observer(kin, 0.3, 1e-3, null_space=False)
    assert max(s[3] for s in with_ns) < 2e-3
    assert max(s[3] for s in with_ns if s[0] > 0.2) < 5e-4
    assert max(s[3] for s in without if s[0] > 0.2) > 10 * max(s[3] for s in with_ns if s[0] > 0.2)
    assert max(s[1] for s in without if s[0] > 0.2) < 1e-4


# --- the pure steps one by one ------------------------------------------------------------------
def test_eq31_velocity_and_saturation():
    """x̂̇ = z + (lD + Λ2) x̃ element-wise, clamped to ±ẋM only where it exceeds ẋM."""
    z = torch.tensor([[0.1, -0.2, 0.0, 0.0, 5.0, 0.0], [0.0, 0.0, -2.0, 0.0, 0.0, -4.0]], dtype=F64)
    x_tilde = torch.tensor([[1e-4, 0.0, 0.0, 2e-3, 0.0, -1e-4], [0.0, 1e-2, 0.0, 0.0, 0.0, 0.0]], dtype=F64)
    lD = torch.tensor([[300.0] * 6, [100.0] * 6], dtype=F64)
    L2 = torch.full((2, 6), 60.0, dtype=F64)
    xM = XDOT_MAX.expand(2, 6)
    out = observer_velocity_eq31(z, x_tilde, lD, L2, xM)
    raw = z + (lD + L2) * x_tilde
    inside = raw.abs() <= xM
    torch.testing.assert_close(out[inside], raw[inside], rtol=0, atol=0)
    torch.testing.assert_close(out[~inside], (torch.sign(raw) * xM)[~inside], rtol=0, atol=0)
    assert out[0, 4] == 3.0 and out[1, 2] == -1.0 and out[1, 5] == -3.0 and out[1, 1] == 1.0
    assert int((~inside).sum()) == 4


def test_eq32_and_eq112_integration(home_q):
    kin = Kinematics()
    q = home_q.unsqueeze(0)
    J = kin.jacobian(q)
    J_inv, _ = jacobian_inverse_tensor(J)
    xr_ddot = torch.tensor([[0.5, 0.0, -0.2, 0.0, 0.1, 0.0]], dtype=F64)
    x_tilde = torch.tensor([[1e-4, 2e-4, 0.0, 0.0, 0.0, 1e-4]], dtype=F64)
    xhat_dot = torch.tensor([[0.1, 0.0, 0.0, 0.0, 0.0, 0.2]], dtype=F64)
    qhat_dot = joint_velocity_eq112(J, J_inv, xhat_dot, q, q + 0.01, None)
    torch.testing.assert_close((J @ qhat_dot.unsqueeze(-1)).squeeze(-1), xhat_dot)  # q̂̇ = J⁻¹ x̂̇
    torch.testing.assert_close(qhat_dot, torch.linalg.solve(J, xhat_dot.unsqueeze(-1)).squeeze(-1))
    z0, qh0 = torch.full((1, 6), 0.3, dtype=F64), q.clone()
    lD, L2 = torch.full((1, 6), 300.0, dtype=F64), torch.full((1, 6), 60.0, dtype=F64)
    z1, qh1 = observer_advance_eq32(z0, qh0, xr_ddot, x_tilde, qhat_dot, lD, L2, 1e-3)
    torch.testing.assert_close(z1, z0 + 1e-3 * (xr_ddot + 300.0 * 60.0 * x_tilde))
    torch.testing.assert_close(qh1, qh0 + 1e-3 * qhat_dot)


def test_eq112_null_space_term_for_n7():
    """n = 7: q̂̇ = J⁺ x̂̇ + (I − J⁺J)(q − q̂)·rate; the extra term is invisible in task space (J times it ≈ 0)."""
    kin = Kinematics(load_robot("panda"))
    q = torch.tensor(kin.robot.keyframe("home"), dtype=F64).unsqueeze(0)
    J = kin.jacobian(q)
    J_inv, _ = jacobian_inverse_tensor(J, 0.0)
    xhat_dot = torch.tensor([[0.1, -0.2, 0.05, 0.3, 0.0, -0.1]], dtype=F64)
    q_hat = q + torch.linspace(-0.01, 0.01, 7, dtype=F64)
    plain = joint_velocity_eq112(J, J_inv, xhat_dot, q, q_hat, None)
    pulled = joint_velocity_eq112(J, J_inv, xhat_dot, q, q_hat, torch.tensor([300.0], dtype=F64))
    assert plain.shape == pulled.shape == (1, 7)
    torch.testing.assert_close(plain, (torch.linalg.pinv(J) @ xhat_dot.unsqueeze(-1)).squeeze(-1))
    P = torch.eye(7, dtype=F64) - torch.linalg.pinv(J[0]) @ J[0]
    torch.testing.assert_close(pulled - plain, 300.0 * (P @ (q - q_hat)[0]).unsqueeze(0), rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(J @ (pulled - plain).unsqueeze(-1), torch.zeros(1, 6, 1, dtype=F64), atol=1e-12, rtol=0)
    assert float((pulled - plain).abs().max()) > 0.1


def test_initialisation_starts_at_the_measurement_at_rest(home_q):
    """Robots not yet initialised get q̂ = q (x̂ = x) and z = 0 (x̂̇ = 0); the others keep their state."""
    q = torch.stack([home_q, home_q + 0.05])
    z = torch.ones(2, 6, dtype=F64)
    q_hat = torch.full((2, 6), 0.3, dtype=F64)
    z1, qh1 = observer_initialise(z, q_hat, torch.tensor([False, True]), q)
    torch.testing.assert_close(qh1[0], home_q, rtol=0, atol=0)
    assert float(z1[0].abs().max()) == 0.0
    torch.testing.assert_close(qh1[1], q_hat[1], rtol=0, atol=0)
    torch.testing.assert_close(z1[1], z[1], rtol=0, atol=0)
    kin = Kinematics()
    p, R = kin.forward_kinematics(q[:1])
    ph, Rh = kin.forward_kinematics(qh1[:1])
    assert float(pose_error(p, R, ph, Rh).abs().max()) < 1e-15  # x̃(0) = 0


# --- the module ---------------------------------------------------------------------------------
def test_module_state_gains_and_reset():
    obs = VelocityObserver(7, ObserverGains(l_D=[[300.0] * 6, [200.0] * 6], lambda_2=60.0), batch_size=2)
    assert obs.q_hat.shape == (2, 7) and obs.z.shape == (2, 6) and obs.l_D.shape == (2, 6)
    assert {"z", "q_hat", "initialized", "l_D", "lambda_2", "xdot_max"} <= set(obs.state_dict())
    assert obs.rate == 360.0
    torch.testing.assert_close(obs.xdot_max, XDOT_MAX.expand(2, 6))
    with torch.no_grad():
        obs.z.fill_(1.0)
        obs.initialized.fill_(True)
    obs.reset()
    assert not bool(obs.initialized.any()) and float(obs.z.abs().max()) == 0.0
    assert math.isclose(VelocityObserver(6, ObserverGains()).rate, 360.0)
