"""torch_nnosc.control.stability: Proposition 4.1's numbers (eqs. 79-80) on the PUMA's home circle, against
the eigenvalues of Mx = (J M⁻¹ Jᵀ)⁻¹ computed from MuJoCo's own mj_fullM and mj_jacSite."""

import numpy as np
import pytest
import torch

from torch_nnosc.control.specs import ObserverGains
from torch_nnosc.control.stability import proposition_4_1
from torch_nnosc.control.trajectory import Circle, validate_trajectory
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.robot import load_robot


@pytest.fixture(scope="module")
def home_circle():
    """(robot, q (K, 6)): the paper's circle from the home pose, one ramp and one period, every 50 ms."""
    robot = load_robot("puma560")
    kin = Kinematics(robot)
    home = torch.tensor(robot.keyframe("home"), dtype=torch.float64)
    p, R = kin.forward_kinematics(home)
    return robot, validate_trajectory(Circle(p[0], R[0]), kin, 3.0, home, check_dt=0.05).q


@pytest.fixture(scope="module")
def mujoco_eigenvalues(home_circle, mujoco_reference):
    robot, q = home_circle
    ref = mujoco_reference("puma560")
    return np.stack([np.linalg.eigvalsh(ref.task_inertia(qk)) for qk in q.numpy()])  # (K, 6)


def test_mx_eigenvalues_match_mujoco(home_circle, mujoco_eigenvalues):
    robot, q = home_circle
    report = proposition_4_1(robot, q, ObserverGains())
    assert report.Mx_min == pytest.approx(float(mujoco_eigenvalues.min()), rel=1e-9)
    assert report.Mx_max == pytest.approx(float(mujoco_eigenvalues.max()), rel=1e-9)
    assert 0 < report.Mx_min < report.Mx_max


def test_conditions_79_80_numbers(home_circle, mujoco_eigenvalues):
    """l_D needed by (80) at C1 → 0 is Mx_max Λ1,max / Mx_min; (79) holds for C1 < Λ1,min Mx_min."""
    robot, q = home_circle
    lo, hi = float(mujoco_eigenvalues.min()), float(mujoco_eigenvalues.max())
    report = proposition_4_1(robot, q, ObserverGains())
    assert (report.lambda_1_min, report.lambda_1_max, report.l_D_min) == (10.0, 30.0, 300.0)
    assert report.l_D_needed_80 == pytest.approx(hi * 30.0 / lo, rel=1e-9)
    assert report.C1_max_for_79 == pytest.approx(10.0 * lo, rel=1e-9)
    assert report.holds_80 == (hi * 30.0 / lo < 300.0)
    strong = proposition_4_1(robot, q, ObserverGains(l_D=1.01 * hi * 30.0 / lo))
    assert strong.holds_80 and strong.l_D_needed_80 == pytest.approx(report.l_D_needed_80, rel=1e-12)
    weak = proposition_4_1(robot, q, ObserverGains(l_D=0.99 * hi * 30.0 / lo))
    assert not weak.holds_80
    text = report.summary()
    assert f"{report.l_D_needed_80:.4g}" in text and ("does not hold" in text) == (not report.holds_80)
    assert set(report.to_dict()) == {
        "Mx_min",
        "Mx_max",
        "lambda_1_min",
        "lambda_1_max",
        "l_D_min",
        "C1_max_for_79",
        "l_D_needed_80",
        "holds_80",
    }


def test_per_robot_gains_report_the_worst_robot(home_circle):
    robot, q = home_circle
    gains = ObserverGains(lambda_1=[[30.0] * 3 + [10.0] * 3, [50.0] * 3 + [5.0] * 3], l_D=[[400.0] * 6, [250.0] * 6])
    report = proposition_4_1(robot, q, gains, batch=2)
    assert (report.lambda_1_min, report.lambda_1_max, report.l_D_min) == (5.0, 50.0, 250.0)
    assert report.l_D_needed_80 == pytest.approx(report.Mx_max * 50.0 / report.Mx_min, rel=1e-12)


def test_a_single_pose_and_the_panda(mujoco_reference):
    robot = load_robot("panda")
    q = torch.tensor(robot.keyframe("home"), dtype=torch.float64)
    report = proposition_4_1(robot, q, ObserverGains())
    eig = np.linalg.eigvalsh(mujoco_reference("panda").task_inertia(q.numpy()))
    assert report.Mx_min == pytest.approx(float(eig.min()), rel=1e-9)
    assert report.Mx_max == pytest.approx(float(eig.max()), rel=1e-9)
