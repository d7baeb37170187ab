"""torch_nnosc.control.trajectory: desired paths (derivatives against finite differences, geometry against
the analytic circle) and their validation before a run (workspace, joint limits, singularities)."""

import math

import pytest
import torch

from torch_nnosc.control.trajectory import (
    Circle,
    FigureEight,
    PointToPoint,
    Sweep,
    make_trajectory,
    validate_trajectory,
)
from torch_nnosc.errors import ConfigError, TrajectoryError
from torch_nnosc.model.kinematics import Kinematics, pose_error
from torch_nnosc.model.robot import load_robot


@pytest.fixture(scope="module")
def kin():
    return Kinematics()


@pytest.fixture(scope="module")
def start(kin, home_q):
    p, R = kin.forward_kinematics(home_q)
    return p[0], R[0]


def _fd_check(traj, t0=0.3, h=1e-5):
    t = torch.tensor([t0 - h, t0, t0 + h], dtype=torch.float64)
    s = traj.sample(t)
    v = (s.p[2] - s.p[0]) / (2 * h)
    a = (s.xd_dot[2, :3] - s.xd_dot[0, :3]) / (2 * h)
    torch.testing.assert_close(s.xd_dot[1, :3], v, rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(s.xd_ddot[1, :3], a, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("cls", [Circle, FigureEight, PointToPoint, Sweep])
def test_starts_at_rest_at_the_start_pose_and_derivatives_are_consistent(cls, start):
    traj = cls(*start)
    s = traj.sample(torch.zeros(1))
    torch.testing.assert_close(s.p[0], start[0].double())
    assert float(s.xd_dot.abs().max()) == 0.0 and float(s.xd_ddot.abs().max()) == 0.0
    for t0 in (0.3, 0.9, 1.7, 3.1):
        _fd_check(traj, t0)
    assert float(s.R[0].sub(start[1]).abs().max()) == 0.0  # constant orientation, tool down
    later = traj.sample(torch.tensor([0.7, 2.3]))
    assert float(later.xd_dot[:, 3:].abs().max()) == 0.0 and float(later.xd_ddot[:, 3:].abs().max()) == 0.0


def test_sample_shapes(start):
    s = Circle(*start).sample(torch.linspace(0, 1, 7))
    assert s.p.shape == (7, 3) and s.R.shape == (7, 3, 3) and s.xd_dot.shape == s.xd_ddot.shape == (7, 6)
    row = s.row(3, batch=4)
    assert row.p.shape == (4, 3) and row.R.shape == (4, 3, 3)
    torch.testing.assert_close(row.p[2], s.p[3])


def test_circle_geometry(start):
    traj = Circle(*start, radius=0.075, period=2.0, ramp=1.0)
    t = torch.linspace(5.0, 7.0, 201, dtype=torch.float64)
    s = traj.sample(t)
    centre = start[0].double() - torch.tensor([0.075, 0.0, 0.0], dtype=torch.float64)
    torch.testing.assert_close((s.p - centre).norm(dim=1), torch.full((201,), 0.075, dtype=torch.float64))
    torch.testing.assert_close(s.p[:, 2], torch.full((201,), float(start[0][2]), dtype=torch.float64))  # horizontal
    speed = s.xd_dot[:, :3].norm(dim=1)
    torch.testing.assert_close(speed, torch.full((201,), 2 * math.pi * 0.075 / 2.0, dtype=torch.float64))
    # centripetal acceleration v²/r towards the centre after the ramp
    acc = s.xd_ddot[:, :3]
    torch.testing.assert_close(acc.norm(dim=1), speed**2 / 0.075, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close((acc * (centre - s.p)).sum(1) / (acc.norm(dim=1) * 0.075), torch.ones(201).double())
    # after the ramp the path repeats every period
    torch.testing.assert_close(traj.sample(torch.tensor([4.2])).p, traj.sample(torch.tensor([6.2])).p)


@pytest.mark.parametrize("plane,normal", [("xy", 2), ("xz", 1), ("yz", 0)])
def test_planes(start, plane, normal):
    s = Circle(*start, plane=plane).sample(torch.linspace(0, 4, 50))
    assert float((s.p[:, normal] - start[0][normal]).abs().max()) == 0.0
    assert float((s.p - start[0]).abs().max()) > 0.1


def test_point_to_point_reaches_and_holds_the_displacement(start):
    d = torch.tensor([0.1, -0.05, 0.02], dtype=torch.float64)
    traj = PointToPoint(*start, displacement=d, duration=2.0)
    s = traj.sample(torch.tensor([1.0, 2.0, 3.0]))
    torch.testing.assert_close(s.p[0], start[0] + 0.5 * d)  # the quintic is half-way at half time
    torch.testing.assert_close(s.p[1:], (start[0] + d).expand(2, 3))
    assert float(s.xd_dot[1:].abs().max()) == 0.0 and float(s.xd_ddot[1:].abs().max()) == 0.0


def test_sweep_visits_the_cube_corners_at_rest_one_axis_per_move_and_repeats(start):
    traj = Sweep(*start, size=0.05, period=2.0)  # cube edge 0.1 m, one edge per second
    assert traj.period == 8.0
    corners = traj.sample(torch.arange(9, dtype=torch.float64))
    offsets = corners.p - start[0].double()
    expected = torch.tensor(Sweep.CORNERS + (Sweep.CORNERS[0],), dtype=torch.float64) * 0.1
    torch.testing.assert_close(offsets, expected, rtol=0, atol=1e-15)
    assert float(corners.xd_dot.abs().max()) == 0.0 and float(corners.xd_ddot.abs().max()) < 1e-12  # at rest
    assert len({tuple(c) for c in Sweep.CORNERS}) == 8  # every corner once per loop
    for a, b in zip(Sweep.CORNERS, Sweep.CORNERS[1:] + Sweep.CORNERS[:1], strict=True):
        assert sum(x != y for x, y in zip(a, b, strict=True)) == 1  # each move along one axis
    mid = traj.sample(torch.tensor([0.5, 8.5]))
    torch.testing.assert_close(mid.p[0], mid.p[1])  # periodic
    torch.testing.assert_close(mid.p[0] - start[0].double(), torch.tensor([-0.05, 0.0, 0.0], dtype=torch.float64))
    speed = traj.sample(torch.linspace(0, 8, 801)).xd_dot[:, :3].norm(dim=1)
    assert float(speed.max()) == pytest.approx(1.875 * 0.1 / 1.0, rel=1e-3)  # quintic peak 15/8 · edge / time


def test_make_trajectory_and_bad_arguments(start):
    assert isinstance(make_trajectory("figure_eight", *start), FigureEight)
    assert make_trajectory("circle", *start, size=0.05).radius == 0.05
    assert isinstance(make_trajectory("sweep", *start), Sweep)
    with pytest.raises(ConfigError, match="trajectory shape"):
        make_trajectory("spiral", *start)
    with pytest.raises(ConfigError, match="trajectory plane"):
        Circle(*start, plane="xw")
    with pytest.raises(ConfigError, match="period"):
        Circle(*start, period=0.0)
    with pytest.raises(ConfigError, match="finite"):
        Circle(torch.tensor([math.nan, 0, 0]), start[1])


# --- validation before a run ---------------------------------------------------------------------
def test_the_home_circle_is_valid_and_starts_at_home(kin, start, home_q):
    """IK along the path: q[0] is the home pose and every sample reaches its target (eq. 117 error)."""
    traj = Circle(*start)
    path = validate_trajectory(traj, kin, 3.0, home_q, check_dt=0.05)
    torch.testing.assert_close(path.q[0], home_q)
    assert path.q.shape == (61, 6) and path.t.shape == (61,)
    target = traj.sample(path.t)
    p, R = kin.forward_kinematics(path.q)
    assert float(pose_error(target.p, target.R, p, R).abs().max()) < 1e-6
    assert path.min_singular_value > 0.02
    s_min = torch.linalg.svdvals(kin.jacobian(path.q))[:, -1]
    assert path.min_singular_value == pytest.approx(float(s_min.min()), rel=1e-9)
    assert 0 < path.max_joint_margin_used < math.pi


@pytest.mark.parametrize("name", ["ur5e", "panda"])
def test_the_home_circle_of_the_other_robots_is_valid(name):
    robot = load_robot(name)
    kin = Kinematics(robot)
    home = torch.tensor(robot.keyframe("home"), dtype=torch.float64)
    p, R = kin.forward_kinematics(home)
    path = validate_trajectory(Circle(p[0], R[0]), kin, 3.0, home, check_dt=0.1)
    assert path.q.shape == (31, robot.n_dof)
    pq, _ = kin.forward_kinematics(path.q)
    torch.testing.assert_close(pq, Circle(p[0], R[0]).sample(path.t).p, rtol=0, atol=1e-6)


def test_a_circle_outside_the_workspace_is_refused(kin, start, home_q):
    with pytest.raises(TrajectoryError, match=r"leaves the workspace at t = [\d.]+ s, desired position \["):
        validate_trajectory(Circle(*start, radius=0.9), kin, 3.0, home_q, check_dt=0.05)


def test_joint_limits_are_checked(kin, start, home_q):
    # pulling the tool in towards the base folds the elbow onto its limit
    traj = PointToPoint(*start, displacement=(-0.3, 0.0, 0.0), duration=3.0)
    with pytest.raises(TrajectoryError, match=r"exceeds the limits of joint 3 at t = 2\.\d+ s, desired position \["):
        validate_trajectory(traj, kin, 3.0, home_q)


def test_a_path_near_a_singularity_is_refused(kin, start, home_q):
    # pushing the tool out stretches the arm towards the elbow singularity
    traj = PointToPoint(*start, displacement=(0.3, 0.0, 0.0), duration=3.0)
    with pytest.raises(TrajectoryError, match=r"near a singularity at t = 2\.\d+ s, desired position \[0\.8"):
        validate_trajectory(traj, kin, 3.0, home_q)


def test_validation_arguments_are_checked(kin, start, home_q):
    with pytest.raises(ConfigError, match="too many"):
        validate_trajectory(Circle(*start), kin, 1e4, home_q, check_dt=1e-3)
    with pytest.raises(ConfigError, match="check_dt"):
        validate_trajectory(Circle(*start), kin, 1.0, home_q, check_dt=0.0)
