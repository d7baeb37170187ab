"""torch_nnosc.model.kinematics: FK and the basic Jacobian against MuJoCo and the Robotics Toolbox, J and
J̇ against finite differences, and the pose errors of eqs. 114-117."""

import math

import numpy as np
import pytest
import torch
from conftest import ROBOTS, random_poses, rotation, uniform_poses

from torch_nnosc.errors import NonFiniteError, ShapeError
from torch_nnosc.model.kinematics import (
    Kinematics,
    build_chain,
    jacobian_dot_from_jacobian,
    orientation_error,
    pose_error,
    rotation_angle,
)
from torch_nnosc.model.robot import load_robot


@pytest.fixture(scope="module")
def kin():
    return Kinematics()


@pytest.fixture(scope="module", params=ROBOTS)
def arm(request):
    return request.param, Kinematics(load_robot(request.param))


# --- against references ------------------------------------------------------------------------
@pytest.mark.parametrize("pose", ["qz", "qr", "qs", "qn"])
def test_pose_and_jacobian_match_robotics_toolbox(kin, toolbox, pose):
    ref = toolbox["poses"][pose]
    p, R, J = kin.fk_jacobian(ref["q"])
    T = np.array(ref["fkine"])
    np.testing.assert_allclose(p[0].numpy(), T[:3, 3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(R[0].numpy(), T[:3, :3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(J[0].numpy(), np.array(ref["jacob0"]), rtol=0, atol=1e-6)


def test_home_pose_points_the_tool_down(kin, home_q):
    p, R = kin.forward_kinematics(home_q)
    np.testing.assert_allclose(p[0].numpy(), [0.5963, -0.15005, 0.6575], atol=1e-3)
    np.testing.assert_allclose(R[0, :, 2].numpy(), [0, 0, -1], atol=1e-12)  # tool z axis straight down
    assert torch.linalg.svdvals(kin.jacobian(home_q))[0, -1] > 0.05  # far from singular


@pytest.mark.parametrize("name", ROBOTS)
def test_home_keyframe_points_the_tool_down(name):
    kin = Kinematics(load_robot(name))
    R = kin.forward_kinematics(kin.robot.keyframe("home")).R
    np.testing.assert_allclose(R[0, :, 2].numpy(), [0, 0, -1], atol=1e-5)


def test_fk_and_jacobian_equal_mujoco_site(arm, mujoco_reference):
    """Site position, orientation and mj_jacSite at 10 poses over the joint range, to 1e-9."""
    name, kin = arm
    ref = mujoco_reference(name)
    q = uniform_poses(10, seed=3, robot=name)
    p, R, J = kin.fk_jacobian(q)
    assert p.shape == (10, 3) and R.shape == (10, 3, 3) and J.shape == (10, 6, kin.n_dof)
    for k in range(10):
        t = ref.terms(q[k])
        np.testing.assert_allclose(p[k].numpy(), t.p, rtol=0, atol=1e-9)
        np.testing.assert_allclose(R[k].numpy(), t.R, rtol=0, atol=1e-9)
        np.testing.assert_allclose(J[k].numpy(), t.J, rtol=0, atol=1e-9)


def test_jacobian_equals_finite_differences_of_forward_kinematics(arm):
    name, kin = arm
    q = random_poses(4, seed=2, robot=name)
    J = kin.jacobian(q)
    h = 1e-6
    for i in range(kin.n_dof):
        dq = torch.zeros_like(q)
        dq[:, i] = h
        (pp, Rp), (pm, Rm) = kin.forward_kinematics(q + dq), kin.forward_kinematics(q - dq)
        lin = (pp - pm) / (2 * h)
        ang = orientation_error(Rp, Rm) / (2 * h)  # rotation taking R(q-h) to R(q+h), per radian
        torch.testing.assert_close(J[:, :3, i], lin, rtol=0, atol=1e-8)
        torch.testing.assert_close(J[:, 3:, i], ang, rtol=0, atol=1e-8)


def test_jacobian_dot_equals_finite_differences(arm):
    """J̇ = Σ ∂J/∂q_k q̇_k (closed form) vs the central difference of J along q̇."""
    name, kin = arm
    q = random_poses(4, seed=3, robot=name)
    qd = torch.randn(4, kin.n_dof, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    h = 1e-6
    fd = (kin.jacobian(q + h * qd) - kin.jacobian(q - h * qd)) / (2 * h)
    assert float(fd.abs().max()) > 0.1
    torch.testing.assert_close(kin.jacobian_dot(q, qd), fd, rtol=0, atol=1e-8)
    torch.testing.assert_close(jacobian_dot_from_jacobian(kin.jacobian(q), qd), fd, rtol=0, atol=1e-8)
    torch.testing.assert_close(kin.jdot_qdot(q, qd), (fd @ qd.unsqueeze(-1)).squeeze(-1), rtol=0, atol=1e-8)


def test_jacobian_dot_from_jacobian_is_zero_at_rest(kin):
    J = kin.jacobian(random_poses(2))
    assert float(jacobian_dot_from_jacobian(J, torch.zeros(2, 6, dtype=torch.float64)).abs().max()) == 0.0


# --- one forward-kinematics pass ---------------------------------------------------------------
def test_transforms_tensor_stacked_path_equals_single_calls(arm):
    """One pass for q and q̂ stacked (as the observer does) equals separate FK and J calls."""
    name, kin = arm
    q = random_poses(3, seed=4, robot=name)
    q_hat = random_poses(3, seed=5, robot=name)
    T = kin.transforms_tensor(torch.cat([q, q_hat]))
    assert T.shape[1:] == (6, 4, 4)
    p, R = kin.pose_from_transforms(T[:, :3])
    p_hat, R_hat = kin.pose_from_transforms(T[:, 3:])
    J = kin.jacobian_from_transforms(T[:, :3])
    p1, R1, J1 = kin.fk_jacobian(q)
    p2, R2 = kin.forward_kinematics(q_hat)
    torch.testing.assert_close(p, p1, rtol=0, atol=1e-15)
    torch.testing.assert_close(R, R1, rtol=0, atol=1e-15)
    torch.testing.assert_close(J, J1, rtol=0, atol=1e-15)
    torch.testing.assert_close(p_hat, p2, rtol=0, atol=1e-15)
    torch.testing.assert_close(R_hat, R2, rtol=0, atol=1e-15)
    for b in range(3):
        pb, Rb, Jb = kin.fk_jacobian(q[b])
        torch.testing.assert_close(p[b : b + 1], pb, rtol=0, atol=1e-15)
        torch.testing.assert_close(J[b : b + 1], Jb, rtol=0, atol=1e-15)


def test_chain_ends_at_the_ee_site(arm):
    name, kin = arm
    chain = build_chain(kin.robot)
    assert chain.get_joint_parameter_names() == list(kin.robot.joint_names)
    assert len(chain.get_joint_parameter_names()) == kin.n_dof


# --- pose errors (eqs. 114-117) and the rotation angle ------------------------------------------
def test_orientation_error_eq115_is_the_small_rotation():
    Rb = rotation([0.3, -0.2, 0.9], 0.7)
    w = torch.tensor([1e-4, -2e-4, 3e-4], dtype=torch.float64)
    Ra = rotation(w, float(w.norm())) @ Rb
    torch.testing.assert_close(orientation_error(Ra, Rb), w, rtol=1e-3, atol=1e-10)
    assert float(orientation_error(Rb, Rb).abs().max()) < 1e-15


def test_pose_error_eq117_stacks_position_and_orientation():
    Rb = rotation([0, 0, 1], 0.2)
    e = pose_error(torch.tensor([1.0, 2.0, 3.0]).double(), Rb, torch.tensor([0.5, 2.0, 2.0]).double(), Rb)
    torch.testing.assert_close(e, torch.tensor([0.5, 0.0, 1.0, 0, 0, 0], dtype=torch.float64))


@pytest.mark.parametrize("angle", [0.01, 0.4, 1.0, 1.5])
def test_rotation_angle_is_the_angle_of_ra_rbT(angle):
    Rb = rotation([1, 2, 3], 0.4)
    for axis in ([-1, 0.5, 0.2], [0, 0, 1], [0.3, -0.8, 0.5]):
        Ra = rotation(axis, angle) @ Rb
        assert float(rotation_angle(Ra, Rb)) == pytest.approx(angle, rel=1e-12)
        assert float(rotation_angle(Rb, Ra)) == pytest.approx(angle, rel=1e-12)


def test_rotation_angle_is_exact_for_tiny_angles_and_zero_for_identical_rotations():
    """1e-8 rad is resolved to 1e-15 rad (acos of the trace would return 0 there); R vs R gives 0, not NaN."""
    Rb = rotation([1, 2, 3], 0.4)
    for axis in ([-1, 0.5, 0.2], [0, 0, 1], [1, 0, 0]):
        for angle in (1e-8, 1e-6):
            value = float(rotation_angle(rotation(axis, angle) @ Rb, Rb))
            assert abs(value - angle) < 1e-15 + 1e-7 * angle
    zero = rotation_angle(Rb, Rb)
    assert torch.isfinite(zero) and float(zero) < 1e-15
    assert float(rotation_angle(torch.eye(3, dtype=torch.float64), torch.eye(3, dtype=torch.float64))) == 0.0


def test_rotation_angle_is_batched_and_broadcast():
    Rb = rotation([1, 2, 3], 0.4)
    Ra = torch.stack([rotation([0, 1, 0], a) @ Rb for a in (0.1, 0.2, 0.3)])
    out = rotation_angle(Ra, Rb)
    assert out.shape == (3,)
    torch.testing.assert_close(out, torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64), rtol=1e-12, atol=0)
    assert rotation_angle(Ra.reshape(1, 3, 3, 3), Ra.reshape(1, 3, 3, 3)).shape == (1, 3)


def test_rotation_angle_past_half_pi_and_near_pi():
    """Angles up to π for a generic axis (the old version's check included 3.0 rad): never above π."""
    Rb = rotation([1, 2, 3], 0.4)
    for angle in (2.0, 3.0, math.pi - 1e-3, math.pi - 1e-6, math.pi):
        Ra = rotation([-1, 0.5, 0.2], angle) @ Rb
        assert float(rotation_angle(Ra, Rb)) == pytest.approx(angle, abs=1e-7)


# --- dtypes, devices and input checks -------------------------------------------------------------
def test_batched_equals_loop_and_float32_works(kin):
    q = random_poses(5, seed=5)
    p, R, J = kin.fk_jacobian(q)
    for b in range(5):
        pb, Rb, Jb = kin.fk_jacobian(q[b])
        torch.testing.assert_close(p[b : b + 1], pb, rtol=0, atol=1e-15)
        torch.testing.assert_close(J[b : b + 1], Jb, rtol=0, atol=1e-15)
    kin32 = Kinematics(dtype=torch.float32)
    p32, R32, J32 = kin32.fk_jacobian(q)
    assert p32.dtype == J32.dtype == torch.float32
    torch.testing.assert_close(J32.double(), J, rtol=0, atol=1e-5)


def test_to_moves_the_module():
    k = Kinematics().to(torch.float32)
    assert k.dtype == torch.float32 and k.jacobian(random_poses(1)).dtype == torch.float32
    assert k.q_lower.dtype == torch.float32


def test_within_limits(arm):
    name, kin = arm
    lo, hi = kin.robot.joint_limits.T
    q = torch.tensor(np.stack([0.5 * (lo + hi), hi + 0.01, lo + 0.005]), dtype=torch.float64)
    assert kin.within_limits(q).tolist() == [True, False, True]
    assert kin.within_limits(q, margin=0.01).tolist() == [True, False, False]


def test_bad_inputs_raise_typed_errors(kin):
    with pytest.raises(ShapeError, match=r"expected shape \(B, 6\), got \(2, 5\)"):
        kin.jacobian(torch.zeros(2, 5))
    with pytest.raises(NonFiniteError, match="q: non-finite values in batch rows \\[1\\]"):
        kin.forward_kinematics(torch.tensor([[0.0] * 6, [math.nan] + [0.0] * 5]))
    with pytest.raises(ShapeError, match="qd"):
        kin.jacobian_dot(torch.zeros(2, 6), torch.zeros(3, 6))


def test_panda_shapes():
    """n = 7: q (B, 7), J (B, 6, 7), J̇ (B, 6, 7); a 6-joint q is refused."""
    kin = Kinematics(load_robot("panda"))
    q = random_poses(2, seed=6, robot="panda")
    p, R, J = kin.fk_jacobian(q)
    assert kin.n_dof == 7 and p.shape == (2, 3) and R.shape == (2, 3, 3) and J.shape == (2, 6, 7)
    assert kin.jacobian_dot(q, torch.ones(2, 7)).shape == (2, 6, 7)
    assert kin.jdot_qdot(q, torch.ones(2, 7)).shape == (2, 6)
    assert torch.linalg.matrix_rank(J).tolist() == [6, 6]
    with pytest.raises(ShapeError, match=r"\(B, 7\)"):
        kin.jacobian(torch.zeros(2, 6))
