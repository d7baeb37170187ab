"""torch_nnosc.model.ik: Newton inverse kinematics along a path, checked by forward kinematics."""

import pytest
import torch
from conftest import random_poses

from torch_nnosc.model.ik import IKFailure, newton_ik
from torch_nnosc.model.kinematics import Kinematics, pose_error
from torch_nnosc.model.robot import load_robot
from torch_nnosc.model.targets import TaskTarget


def _targets(kin, q):
    """Poses (as a TaskTarget, zero velocities) that the joint angles ``q (T, n)`` reach."""
    p, R = kin.forward_kinematics(q)
    zeros = torch.zeros(q.shape[0], 6, dtype=torch.float64)
    return TaskTarget(p, R, zeros, zeros)


@pytest.mark.parametrize("name", ["puma560", "ur5e", "panda"])
def test_solutions_reach_the_targets(name):
    """Targets along a smooth joint path: every solution's FK pose is within the tolerance (eq. 117)."""
    robot = load_robot(name)
    kin = Kinematics(robot)
    home = torch.tensor(robot.keyframe("home"), dtype=torch.float64)
    s = torch.linspace(0, 1, 8, dtype=torch.float64)[:, None]
    q_path = home + 0.3 * torch.sin(3 * s) * torch.linspace(1, -1, robot.n_dof, dtype=torch.float64)
    targets = _targets(kin, q_path)
    q = newton_ik(kin, targets, home, tolerance=1e-9)
    assert q.shape == (8, robot.n_dof) and q.dtype == torch.float64
    p, R = kin.forward_kinematics(q)
    assert float(pose_error(targets.p, targets.R, p, R).abs().max()) < 1e-9
    if robot.n_dof == 6:  # a square arm warm-started on its branch finds the path's own angles
        torch.testing.assert_close(q, q_path, rtol=0, atol=1e-7)


def test_warm_start_keeps_the_elbow_up_branch(home_q):
    kin = Kinematics()
    q_path = home_q + torch.linspace(0, 0.4, 10, dtype=torch.float64)[:, None] * torch.tensor([1, 0.5, -0.5, 0, 0.3, 0])
    q = newton_ik(kin, _targets(kin, q_path), home_q, tolerance=1e-10)
    assert float((q - q_path).abs().max()) < 1e-8
    assert bool((q[:, 2] < -2.0).all())  # elbow stays up (q3 near −π), not the mirrored solution


def test_on_solution_sees_each_sample_and_may_reject(home_q):
    kin = Kinematics()
    q_path = random_poses(4, seed=1, spread=0.05)
    seen = []
    newton_ik(kin, _targets(kin, q_path), home_q, on_solution=lambda k, q: seen.append((k, q.clone())))
    assert [k for k, _ in seen] == [0, 1, 2, 3] and seen[2][1].shape == (1, 6)

    def reject(k, q):
        if k == 2:
            raise RuntimeError("rejected")

    with pytest.raises(RuntimeError, match="rejected"):
        newton_ik(kin, _targets(kin, q_path), home_q, on_solution=reject)


def test_an_unreachable_target_is_an_ik_failure(home_q):
    kin = Kinematics()
    targets = _targets(kin, home_q.expand(3, 6).clone())
    targets = TaskTarget(targets.p.clone(), targets.R, targets.xd_dot, targets.xd_ddot)
    targets.p[2] = torch.tensor([3.0, 0.0, 0.5])  # 3 m away: outside the workspace
    with pytest.raises(IKFailure) as info:
        newton_ik(kin, targets, home_q, iterations=10)
    assert info.value.index == 2 and info.value.reason in ("no convergence", "singular")
    assert info.value.residual > 1e-3


def test_a_nearly_singular_start_is_an_ik_failure(toolbox):
    """Starting next to qz's wrist singularity (q5 = 1e-9, σ_min(J) < 1e-6)."""
    kin = Kinematics()
    q0 = torch.tensor(toolbox["poses"]["qz"]["q"], dtype=torch.float64)
    q0[4] = 1e-9
    target = _targets(kin, random_poses(1, seed=2))
    with pytest.raises(IKFailure) as info:
        newton_ik(kin, target, q0)
    assert info.value.index == 0 and info.value.reason == "singular"


def test_an_exactly_singular_start_is_an_ik_failure(toolbox):
    kin = Kinematics()
    qz = torch.tensor(toolbox["poses"]["qz"]["q"], dtype=torch.float64)
    with pytest.raises(IKFailure) as info:
        newton_ik(kin, _targets(kin, random_poses(1, seed=2)), qz)
    assert info.value.reason == "singular"
