"""torch_nnosc.hardware.franka against franky-sim (a MuJoCo FR3 behind libfranka's protocol): the embedded
fr3 model's kinematics against the robot's own O_T_EE, the typed errors, and the robot's clock."""

from __future__ import annotations

import math
import sys
import time

import numpy as np
import pytest

from torch_nnosc.errors import NonFiniteError, RobotError, ShapeError
from torch_nnosc.hardware.franky_sim import free_loopback_host
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.robot import load_robot

franka = pytest.mark.franka  # needs pylibfranka (and, with the fixture, franky-sim)

# franky-sim's start pose (and the fr3 model's "home" keyframe)
START_Q = np.array([0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785])
# joint PD gains of libfranka's joint impedance example [N m/rad], [N m s/rad]
KP = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
KD = np.array([50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0])


def _pylibfranka():
    return pytest.importorskip("pylibfranka", reason="pylibfranka is not installed (pip install torch-nnosc[franka])")


def _poses(n: int, seed: int = 3, spread: float = 0.5, margin: float = 0.15) -> np.ndarray:
    """(n, 7) [rad] waypoints around the start pose, each joint inside its range by ``margin``."""
    lo, hi = load_robot("fr3").joint_limits.T
    rng = np.random.default_rng(seed)
    q = START_Q + rng.uniform(-spread, spread, size=(n, 7))
    return np.clip(q, lo + margin, hi - margin)


def _pd(robot, q_d: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Joint PD toward ``q_d`` (the robot adds gravity), within the torque limits."""
    tau = KP * (q_d - q) - KD * robot.dq()
    return np.clip(tau, -robot.torque_limits, robot.torque_limits)


@franka
@pytest.mark.slow
def test_fk_of_the_fr3_model_equals_the_robots_own_o_t_ee(franky_sim):
    """A joint PD drives the arm toward 20 waypoints (a quintic path, 0.25 s each; it lags the path,
    which does not matter here); at the end of each segment (20 ticks, 20 distinct poses, every joint
    moving) the embedded fr3 model's FK of the measured q equals the O_T_EE the robot reports in that
    state, to 1e-6 m and 1e-6 (both are float32 on the wire)."""
    from torch_nnosc.hardware.franka import FrankaRobot

    waypoints = _poses(20)
    kin = Kinematics(load_robot("fr3"))
    segment = 250  # ticks (0.25 s)
    measured_q, reported = [], []
    with FrankaRobot(franky_sim) as robot:
        start = robot.initial_q()
        for target in waypoints:
            for k in range(segment):
                s = k / (segment - 1)
                blend = 10 * s**3 - 15 * s**4 + 6 * s**5
                q_d = start + blend * (target - start)
                reading = robot.read()
                if k == segment - 1:
                    measured_q.append(reading.q.copy())
                    reported.append(robot.ee_pose())
                robot.write(_pd(robot, q_d, reading.q))
            start = target
    q = np.array(measured_q)
    T = np.array(reported)
    assert len(q) == 20
    lo, hi = load_robot("fr3").joint_limits.T
    assert np.all((q > lo) & (q < hi))
    gaps = np.linalg.norm(q[:, None] - q[None], axis=-1)[np.triu_indices(len(q), 1)]
    assert gaps.min() > 0.05  # 20 distinct poses
    assert np.ptp(q, axis=0).min() > 0.2  # every joint moved: the poses span the path, not one posture
    pose = kin.forward_kinematics(q)
    p, R = pose.p.numpy(), pose.R.numpy()
    np.testing.assert_allclose(T[:, 3, :3], 0.0, atol=0)
    np.testing.assert_allclose(T[:, 3, 3], 1.0, atol=0)
    assert np.abs(p - T[:, :3, 3]).max() < 1e-6, np.abs(p - T[:, :3, 3]).max()
    assert np.abs(R - T[:, :3, :3]).max() < 1e-6, np.abs(R - T[:, :3, :3]).max()


@franka
def test_no_server_is_a_quick_robot_error():
    """Nothing listens at the host: a RobotError naming it and libfranka's message, within a second."""
    _pylibfranka()
    from torch_nnosc.hardware.franka import FrankaRobot

    host = free_loopback_host()
    t0 = time.monotonic()
    with pytest.raises(RobotError, match=rf"cannot connect to a Franka at '{host}': libfranka: .*refused"):
        FrankaRobot(host)
    assert time.monotonic() - t0 < 1.0


def test_missing_pylibfranka_is_a_robot_error_with_the_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "pylibfranka", None)  # import pylibfranka raises ImportError
    from torch_nnosc.hardware.franka import FrankaRobot

    with pytest.raises(RobotError, match=r"pip install torch-nnosc\[franka\]"):
        FrankaRobot("127.0.0.1")


def test_a_description_without_gravity_compensation_is_refused(monkeypatch):
    """A controller built from a description that does not know the robot adds gravity would add it twice."""
    from torch_nnosc.errors import ModelFileError
    from torch_nnosc.hardware.franka import FrankaRobot

    with pytest.raises(ModelFileError, match="gravity_compensated"):
        FrankaRobot("127.0.0.1", description=load_robot("panda"))
    with pytest.raises(ModelFileError, match="7 joints"):
        FrankaRobot("127.0.0.1", description=load_robot("ur5e"))


@franka
@pytest.mark.slow
def test_the_period_is_one_tick_and_a_late_client_shows_in_it(franky_sim):
    """At steady state libfranka reports 1 ms between states; a client 5 ms late sees the ticks it
    missed in ``period`` (franky-sim runs on with the old torque: it has no deadline watchdog)."""
    from torch_nnosc.hardware.franka import FrankaRobot

    late_at, n = 1500, 2000
    periods, times = np.zeros(n), np.zeros(n)
    with FrankaRobot(franky_sim) as robot:
        for i in range(n):
            reading = robot.read()
            periods[i], times[i] = reading.period, reading.t
            robot.write(_pd(robot, START_Q, reading.q))
            if i == late_at - 1:
                time.sleep(0.005)
        with pytest.raises(RobotError, match="write without a read"):
            robot.write(np.zeros(7))
        robot.read()
        with pytest.raises(ShapeError):
            robot.write(np.zeros(6))
        with pytest.raises(NonFiniteError):
            robot.write(np.full(7, math.nan))
        robot.write(np.zeros(7))
    robot.close()  # idempotent
    with pytest.raises(RobotError, match="closed"):
        robot.read()
    assert periods[0] == 0.0 and times[0] == 0.0  # libfranka: no previous state
    steady = periods[100:late_at]
    assert np.median(steady) == pytest.approx(1e-3, abs=1e-9)
    assert np.mean(np.isclose(steady, 1e-3, atol=1e-9)) > 0.95, np.unique(steady, return_counts=True)
    # 5 ms of wall clock is 3.5-5 ticks of a server at 0.7-1x real time
    assert periods[late_at] >= 3e-3, periods[late_at - 2 : late_at + 3]
    np.testing.assert_allclose(np.diff(times), periods[1:], atol=1e-9)  # t is the robot's clock


@franka
@pytest.mark.slow
def test_a_server_that_stops_under_the_client_is_a_robot_error(franky_server):
    """The server goes away mid-run: the next read is a RobotError (libfranka's UDP receive timeout,
    about 1 s), torque control is not restarted, and close() still returns."""
    from torch_nnosc.hardware.franka import FrankaRobot

    robot = FrankaRobot(franky_server.host)
    for _ in range(50):
        reading = robot.read()
        robot.write(_pd(robot, START_Q, reading.q))
    franky_server.stop()
    t0 = time.monotonic()
    with pytest.raises(RobotError, match="lost during read: libfranka: UDP receive: Timeout"):
        for _ in range(5000):
            robot.read()
            robot.write(np.zeros(7))
    assert time.monotonic() - t0 < 3.0
    with pytest.raises(RobotError, match="torque control has ended"):
        robot.read()
    robot.close()
    robot.close()


def test_bad_arguments_are_config_errors():
    from torch_nnosc.errors import ConfigError
    from torch_nnosc.hardware.franka import FrankaRobot

    for kwargs in ({"collision_torque": [1.0] * 6}, {"collision_force": -1.0}, {"description": "fr3"}):
        with pytest.raises(ConfigError):
            FrankaRobot("127.0.0.1", **kwargs)
    with pytest.raises(ConfigError, match="host"):
        FrankaRobot("")


@pytest.mark.slow
def test_the_server_dies_with_its_parent_even_on_sigkill(tmp_path):
    """A process that started franky-sim is SIGKILLed (no cleanup runs): the server goes too."""
    import signal
    import subprocess

    from torch_nnosc.hardware.franky_sim import available

    ok, why = available()
    if not ok:
        pytest.skip(why)
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from torch_nnosc.hardware.franky_sim import FrankySim; "
            f"s = FrankySim.start(log={str(tmp_path / 'server.log')!r}); print(s.proc.pid, flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    server = int(child.stdout.readline())
    child.send_signal(signal.SIGKILL)
    child.wait()

    def alive(pid: int) -> bool:
        try:
            with open(f"/proc/{pid}/status") as fh:
                return "State:\tZ" not in fh.read()  # a zombie has died (it waits for a reaper)
        except FileNotFoundError:
            return False

    deadline = time.monotonic() + 5.0
    while alive(server) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive(server)


@franka
@pytest.mark.slow
def test_a_description_whose_tool_is_not_the_robots_is_refused_at_connect(franky_sim, tmp_path):
    """The description's tool frame 2 cm off the robot's own O_T_EE (another end effector set in
    Desk, or another arm): refused before torque control, naming the gap."""
    from torch_nnosc.hardware.franka import FrankaRobot
    from torch_nnosc.model.robot import robot_path

    text = robot_path("fr3").read_text()
    assert '<site name="ee" pos="0 0 0.1034"/>' in text
    moved = tmp_path / "fr3_long_tool.xml"
    moved.write_text(text.replace('<site name="ee" pos="0 0 0.1034"/>', '<site name="ee" pos="0 0 0.1234"/>'))
    with pytest.raises(RobotError, match=r"20\.0 mm from the description's 'ee'"):
        FrankaRobot(franky_sim, description=load_robot(moved))
    with FrankaRobot(franky_sim) as robot:  # the embedded model agrees with the robot
        assert robot.initial_q().shape == (7,)
