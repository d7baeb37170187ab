"""torch_nnosc.model.dynamics: the RNEA against the Robotics Toolbox and MuJoCo, the Christoffel matrix
against autograd of M(q), and the task-space terms (eqs. 1-5, 14, 16) for n = 6 and n = 7."""

import numpy as np
import pytest
import torch
from conftest import ROBOTS, random_poses

from torch_nnosc.errors import ShapeError, SingularityError
from torch_nnosc.model.dynamics import RigidBodyDynamics, TaskSpaceDynamics
from torch_nnosc.model.robot import load_robot


@pytest.fixture(scope="module")
def dyn():
    return RigidBodyDynamics()


@pytest.fixture(scope="module")
def task():
    return TaskSpaceDynamics()


@pytest.fixture(scope="module")
def panda_task():
    return TaskSpaceDynamics(load_robot("panda"))


def _motion(t: torch.Tensor, q0: torch.Tensor):
    """A smooth joint motion q(t) = q0 + a sin(w t + phi) and its velocity, (T, n) each."""
    n = q0.shape[-1]
    a = torch.tensor([0.3, 0.2, 0.25, 0.5, 0.3, 0.6, 0.4][:n], dtype=torch.float64)
    w = torch.tensor([1.0, 1.3, 0.7, 2.0, 1.7, 2.3, 1.1][:n], dtype=torch.float64)
    phi = torch.tensor([0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0][:n], dtype=torch.float64)
    arg = w * t[:, None] + phi
    return q0 + a * torch.sin(arg), a * w * torch.cos(arg)


def _christoffel_by_autograd(dyn, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
    """Independent oracle: B_ij = Σ_k ½(∂_k M_ij + ∂_j M_ik − ∂_i M_jk) q̇_k from autograd of M(q)."""
    dM = torch.autograd.functional.jacobian(lambda x: dyn.mass_matrix_tensor(x.unsqueeze(0))[0], q)  # (i, j, k)
    gamma = 0.5 * (dM + dM.permute(0, 2, 1) - dM.permute(2, 0, 1))
    return torch.einsum("ijk,k->ij", gamma, qd)


@pytest.mark.parametrize("pose", ["qz", "qr", "qs", "qn"])
def test_mass_matrix_and_gravity_match_robotics_toolbox(dyn, toolbox, pose):
    ref = toolbox["poses"][pose]
    M = dyn.mass_matrix(ref["q"])[0].numpy()
    g = dyn.gravity(ref["q"])[0].numpy()
    M_ref, g_ref = np.array(ref["M"]), np.array(ref["g"])
    assert np.abs(M - M_ref).max() <= 1e-6 * np.abs(M_ref).max()
    assert np.abs(g - g_ref).max() <= 1e-6 * np.abs(g_ref).max()


@pytest.mark.parametrize("name", ROBOTS)
def test_mass_matrix_and_bias_match_mujoco(name, mujoco_reference):
    dyn = RigidBodyDynamics(load_robot(name))
    ref = mujoco_reference(name)
    gen = torch.Generator().manual_seed(7)
    for q in random_poses(4, seed=7, robot=name):
        qd = torch.randn(dyn.n_dof, generator=gen, dtype=torch.float64)
        t = ref.terms(q.numpy(), qd.numpy())
        np.testing.assert_allclose(dyn.mass_matrix(q)[0].numpy(), t.M, rtol=0, atol=1e-12)
        bias = dyn.coriolis_force(q, qd) + dyn.gravity(q)
        np.testing.assert_allclose(bias[0].numpy(), t.bias, rtol=0, atol=1e-11)


@pytest.mark.parametrize("name", ["puma560", "panda"])
def test_coriolis_matrix_is_christoffel_and_reproduces_the_rnea(name):
    dyn = RigidBodyDynamics(load_robot(name))
    q = random_poses(1, seed=8, robot=name)[0]
    qd = torch.randn(dyn.n_dof, dtype=torch.float64, generator=torch.Generator().manual_seed(8))
    C = dyn.coriolis_matrix(q, qd)[0]
    torch.testing.assert_close(C, _christoffel_by_autograd(dyn, q, qd), rtol=0, atol=1e-10)
    torch.testing.assert_close(C @ qd, dyn.coriolis_force(q, qd)[0], rtol=0, atol=1e-12)


def test_joint_space_mdot_minus_2b_is_skew(dyn):
    q = random_poses(3, seed=9)
    qd = torch.randn(3, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(9))
    h = 1e-6
    Mdot = (dyn.mass_matrix(q + h * qd) - dyn.mass_matrix(q - h * qd)) / (2 * h)
    S = Mdot - 2 * dyn.coriolis_matrix(q, qd)
    assert float((S + S.transpose(1, 2)).abs().max()) < 1e-8
    assert float(S.abs().max()) > 1e-3  # not trivially zero


def test_joint_space_christoffel_symmetry(dyn):
    gen = torch.Generator().manual_seed(11)
    q = random_poses(1, seed=11)
    y, z = torch.randn(2, 1, 6, dtype=torch.float64, generator=gen)
    a = dyn.coriolis_matrix(q, y) @ z.unsqueeze(-1)
    b = dyn.coriolis_matrix(q, z) @ y.unsqueeze(-1)
    torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


def test_inverse_dynamics_with_acceleration_is_m_qdd_plus_bias(dyn):
    q = random_poses(2, seed=15)
    gen = torch.Generator().manual_seed(15)
    qd, qdd = torch.randn(2, 2, 6, dtype=torch.float64, generator=gen)
    tau = dyn.inverse_dynamics(q, qd, qdd)
    expected = (dyn.mass_matrix(q) @ qdd.unsqueeze(-1)).squeeze(-1) + dyn.coriolis_force(q, qd) + dyn.gravity(q)
    torch.testing.assert_close(tau, expected, rtol=0, atol=1e-11)
    torch.testing.assert_close(
        dyn.inverse_dynamics(q, qd, qdd, gravity=False), expected - dyn.gravity(q), rtol=0, atol=1e-11
    )
    torch.testing.assert_close(
        dyn.inverse_dynamics(q, qd, qdd, friction=True), tau + dyn.friction(qd), rtol=0, atol=1e-12
    )


# --- task space (eqs. 2-5) -------------------------------------------------------------------------
def test_task_space_inertia_equals_mujoco(task, panda_task, mujoco_reference):
    """Mx from the library vs (J M⁻¹ Jᵀ)⁻¹ from mj_fullM and mj_jacSite, for n = 6 and n = 7."""
    for model, name in ((task, "puma560"), (panda_task, "panda")):
        q = random_poses(3, seed=16, robot=name)
        Mx = model.mass(q)
        for k in range(3):
            ref = mujoco_reference(name).task_inertia(q[k].numpy())
            np.testing.assert_allclose(Mx[k].numpy(), ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_task_space_inertia_is_symmetric_positive_definite_along_a_motion(task, home_q):
    q, _ = _motion(torch.linspace(0, 6, 25, dtype=torch.float64), home_q)
    Mx = task.mass(q)
    torch.testing.assert_close(Mx, Mx.transpose(1, 2), rtol=0, atol=1e-9)
    assert float(torch.linalg.eigvalsh(Mx).min()) > 0


@pytest.mark.parametrize("name", ["puma560", "panda"])
def test_task_space_mdot_minus_2bx_is_skew_eq14(name):
    model = TaskSpaceDynamics(load_robot(name))
    home = torch.tensor(model.kinematics.robot.keyframe("home"), dtype=torch.float64)
    h = 1e-6
    for t in (0.3, 1.1, 2.9):
        t = torch.tensor([t - h, t, t + h], dtype=torch.float64)
        q, qd = _motion(t, home)
        Mx = model.mass(q)
        Mx_dot = (Mx[2] - Mx[0]) / (2 * h)
        S = Mx_dot - 2 * model.coriolis(q[1], qd[1])[0]
        assert float((S + S.T).abs().max()) < 1e-6 * float(S.abs().max())


def test_bx_symmetry_eq16_holds_for_translations_and_otherwise_up_to_the_angular_cross_term(task):
    """Property 3.7 with the basic Jacobian: Bx(q,y)z − Bx(q,z)y = −Mx [0; ω_y × ω_z].

    The linear rows of J are the gradient of the position, so their part of J̇ is symmetric;
    the angular rows are not a gradient, which leaves ω_y × ω_z. For y, z without an angular part
    (the paper's constant-orientation task) eq. (16) holds exactly."""
    gen = torch.Generator().manual_seed(10)
    q = random_poses(1, seed=10)
    y, z = torch.randn(2, 1, 6, dtype=torch.float64, generator=gen)
    lhs = (task.coriolis_task(q, y) @ z.unsqueeze(-1) - task.coriolis_task(q, z) @ y.unsqueeze(-1)).squeeze(-1)
    cross = torch.cat([torch.zeros(1, 3, dtype=torch.float64), torch.linalg.cross(y[:, 3:], z[:, 3:])], dim=-1)
    rhs = -(task.mass(q) @ cross.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(lhs, rhs, rtol=1e-7, atol=1e-9)
    y[:, 3:] = 0.0
    z[:, 3:] = 0.0
    sym = (task.coriolis_task(q, y) @ z.unsqueeze(-1) - task.coriolis_task(q, z) @ y.unsqueeze(-1)).squeeze(-1)
    assert float(sym.abs().max()) < 1e-9


def test_task_space_terms_are_consistent(task):
    q = random_poses(2, seed=12)
    qd = torch.randn(2, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(12))
    t = task.terms(q, qd)
    xd = (t.J @ qd.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(t.Bx_xd, (task.coriolis(q, qd) @ xd.unsqueeze(-1)).squeeze(-1), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(t.gx, task.gravity(q), rtol=1e-12, atol=1e-12)
    # tau = J^T F reproduces the joint-space inverse dynamics (eq. 1 mapped back to the joints)
    qdd = torch.randn(2, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(13))
    xdd = (t.J @ qdd.unsqueeze(-1)).squeeze(-1) + task.kinematics.jdot_qdot(q, qd)
    F = task.inverse_dynamics(q, qd, xdd)
    tau = (t.J.transpose(1, 2) @ F.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(tau, task.joint.inverse_dynamics(q, qd, qdd, friction=True), rtol=1e-8, atol=1e-8)


def test_redundant_task_terms_use_the_dynamically_consistent_inverse(panda_task):
    """n = 7: Jᵀ gx equals the part of g the task feels, J̄ᵀ g with J̄ = M⁻¹ Jᵀ Mx, and J J̄ = I."""
    q = random_poses(2, seed=17, robot="panda")
    qd = torch.randn(2, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(17))
    t = panda_task.terms(q, qd)
    assert t.Mx.shape == (2, 6, 6) and t.J.shape == (2, 6, 7) and t.gx.shape == t.Bx_xd.shape == (2, 6)
    M = panda_task.joint.mass_matrix(q)
    J_bar = torch.linalg.solve(M, t.J.transpose(1, 2)) @ t.Mx
    torch.testing.assert_close(t.J @ J_bar, torch.eye(6, dtype=torch.float64).expand(2, 6, 6), rtol=0, atol=1e-9)
    g = panda_task.joint.gravity(q)
    torch.testing.assert_close(t.gx, (J_bar.transpose(1, 2) @ g.unsqueeze(-1)).squeeze(-1), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(
        t.tau_x, (J_bar.transpose(1, 2) @ panda_task.joint.friction(qd).unsqueeze(-1)).squeeze(-1), rtol=1e-9, atol=1e-9
    )
    # Bx ẋ = J̄ᵀ B q̇ − Mx J̇ q̇ equals the matrix Bx of eq. (3) times ẋ for a q̇ without self-motion
    qd = (J_bar @ torch.randn(2, 6, 1, dtype=torch.float64, generator=torch.Generator().manual_seed(18))).squeeze(-1)
    t = panda_task.terms(q, qd)
    xd = (t.J @ qd.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(
        t.Bx_xd, (panda_task.coriolis(q, qd) @ xd.unsqueeze(-1)).squeeze(-1), rtol=1e-8, atol=1e-8
    )


def test_a_pose_near_a_singularity_raises_unless_unchecked(toolbox):
    q = torch.tensor([toolbox["poses"]["qn"]["q"]] * 2, dtype=torch.float64)
    q[1, 4] = 1e-5  # q5 ≈ 0: next to the wrist singularity
    with pytest.raises(SingularityError, match=r"batch rows \[1\]: smallest singular value"):
        TaskSpaceDynamics().mass(q)
    Mx = TaskSpaceDynamics(check_singular=False).mass(q[:1])
    assert torch.isfinite(Mx).all()


def test_an_exactly_singular_pose_raises_a_singularity_error(toolbox):
    q = toolbox["poses"]["qz"]["q"]  # q5 = 0: wrist singularity, J Jᵀ exactly singular
    with pytest.raises(SingularityError, match=r"batch rows \[0\]"):
        TaskSpaceDynamics().mass(q)


def test_friction_eq6_against_toolbox_parameters(dyn, toolbox):
    robot = dyn.robot
    qd = torch.tensor([[0.5, -0.3, 0.0, -1.0, 0.05, -2.0]], dtype=torch.float64)
    expected = []
    for j, (lk, v) in enumerate(zip(toolbox["links"], qd[0].tolist(), strict=True)):
        G = abs(lk["G"])
        coulomb = lk["Tc"][0] * G if v > 0 else -lk["Tc"][1] * G
        sgn = float(np.sign(v))
        level = coulomb + robot.stiction[j] * np.exp(-robot.stribeck_decay[j] * v * v)
        expected.append(lk["B"] * G * G * v + level * sgn)
    np.testing.assert_allclose(dyn.friction(qd)[0].numpy(), expected, rtol=1e-12)


def test_friction_smoothing_is_a_ramp_inside_the_band(dyn):
    r = dyn.robot
    qd = np.array([[0.005, -0.0025, 0.0, 0.001, -0.009, 0.02]])
    level = np.where(qd >= 0, r.coulomb_pos, r.coulomb_neg) + r.stiction * np.exp(-r.stribeck_decay * qd**2)
    expected = r.viscous * qd + level * np.clip(qd / 0.01, -1, 1)
    np.testing.assert_allclose(dyn.friction(qd, smoothing_velocity=0.01).numpy(), expected, rtol=1e-12, atol=1e-15)


def test_batched_equals_loop_and_float32(dyn):
    q = random_poses(3, seed=14)
    qd = torch.randn(3, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(14))
    M = dyn.mass_matrix(q)
    h = dyn.coriolis_force(q, qd)
    for b in range(3):
        torch.testing.assert_close(M[b : b + 1], dyn.mass_matrix(q[b]), rtol=0, atol=1e-14)
        torch.testing.assert_close(h[b : b + 1], dyn.coriolis_force(q[b], qd[b]), rtol=0, atol=1e-13)
    dyn32 = RigidBodyDynamics(dtype=torch.float32)
    M32 = dyn32.mass_matrix(q)
    assert M32.dtype == torch.float32
    torch.testing.assert_close(M32.double(), M, rtol=1e-5, atol=1e-5)
    assert RigidBodyDynamics().to(torch.float32).gravity(q).dtype == torch.float32


def test_bad_shapes_raise(dyn):
    with pytest.raises(ShapeError, match=r"qd: expected shape \(2, 6\)"):
        dyn.coriolis_force(torch.zeros(2, 6), torch.zeros(3, 6))
    with pytest.raises(ShapeError, match="q"):
        RigidBodyDynamics(load_robot("panda")).gravity(torch.zeros(1, 6))
