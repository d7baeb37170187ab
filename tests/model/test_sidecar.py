"""What a model file lacks, given in its sidecar (issue 24, item 2), checked against MuJoCo's own
compile of the same arm; a physics step that does not divide the control period (item 3); the
friction a description reports is the friction the plant simulates (item 4)."""

import logging

import mujoco
import numpy as np
import pytest
from arm_files import BENT_HOME, STRAIGHT_HOME, six_joint_urdf, write_sidecar

from torch_nnosc.errors import ModelFileError
from torch_nnosc.model.robot import load_robot, model_spec
from torch_nnosc.sim.plant import Plant


def _unfused(spec: mujoco.MjSpec) -> mujoco.MjModel:
    """Compiled with every link kept (URDF's default fuses the fixed ones into their parents)."""
    spec.compiler.fusestatic = False
    return spec.compile()


@pytest.fixture
def arm(tmp_path):
    return six_joint_urdf(tmp_path / "arm.urdf")


def test_a_urdf_without_keyframes_takes_its_home_from_the_sidecar(arm):
    with pytest.raises(ModelFileError, match=r"no keyframe named 'home' \(known: none\); give home: \[\.\.\.\]"):
        load_robot(arm).keyframe("home")
    write_sidecar(arm, f"home: {BENT_HOME}\n")
    robot = load_robot(arm)
    np.testing.assert_array_equal(robot.keyframe("home"), BENT_HOME)
    assert robot.ee_site == "ee" and robot.n_dof == 6  # the deepest link (the tool) by default


@pytest.mark.parametrize(
    "home, needle",
    [
        (STRAIGHT_HOME, "home is at a singularity: the smallest singular value"),
        ([0.0, 0.0, 3.5, 0.0, 1.0, 0.0], "joint 'j3' at 3.5 rad is outside its range [-3, 3]"),
        ([0.1, 0.2], "home has 2 values for 6 joints|home needs 6 values"),
    ],
)
def test_a_home_that_is_singular_or_out_of_range_is_refused(arm, home, needle):
    write_sidecar(arm, f"home: {home}\n")
    with pytest.raises(ModelFileError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        load_robot(arm)


def test_torque_limits_from_the_sidecar_reach_the_plants_motors(tmp_path):
    arm = six_joint_urdf(tmp_path / "arm.urdf", effort=False)
    write_sidecar(arm, f"home: {BENT_HOME}\n")
    with pytest.raises(ModelFileError, match=r"no joint actuator drives j1.*give torque_limit: \[\.\.\.\]"):
        load_robot(arm)
    limits = [90.0, 90.0, 60.0, 25.0, 25.0, 12.0]
    write_sidecar(arm, f"home: {BENT_HOME}\ntorque_limit: {limits}\n")
    robot = load_robot(arm)
    np.testing.assert_array_equal(robot.torque_limit, limits)
    plant = Plant(1, robot)
    np.testing.assert_array_equal(plant.model.actuator_ctrlrange[:, 1], limits)


def test_locked_finger_joints_leave_the_arm_and_the_tool_where_mujoco_puts_them(tmp_path):
    arm = six_joint_urdf(tmp_path / "arm.urdf", fingers=True)
    write_sidecar(arm, f"home: {BENT_HOME}\n")
    with pytest.raises(ModelFileError, match=r"lock a hand's finger joints with lock: \[finger_left_joint"):
        load_robot(arm)
    write_sidecar(arm, f"home: {BENT_HOME}\nlock: {{finger_left_joint: 0.03, finger_right_joint: 0.01}}\nee: tool\n")
    robot = load_robot(arm)
    assert robot.n_dof == 6 and robot.joint_names == ("j1", "j2", "j3", "j4", "j5", "j6")
    # the locked model against the file compiled as it is, fingers held at the same openings
    locked, whole = _unfused(model_spec(arm, "tool")), _unfused(mujoco.MjSpec.from_file(str(arm)))
    d_locked, d_whole = mujoco.MjData(locked), mujoco.MjData(whole)
    d_locked.qpos[:] = BENT_HOME
    d_whole.qpos[:6] = BENT_HOME
    d_whole.qpos[whole.joint("finger_left_joint").qposadr[0]] = 0.03
    d_whole.qpos[whole.joint("finger_right_joint").qposadr[0]] = 0.01
    mujoco.mj_kinematics(locked, d_locked)
    mujoco.mj_kinematics(whole, d_whole)
    for link in ("tool", "finger_left", "finger_right"):
        np.testing.assert_allclose(d_locked.body(link).xpos, d_whole.body(link).xpos, atol=1e-12)
    np.testing.assert_allclose(locked.body_subtreemass[0], whole.body_subtreemass[0], rtol=1e-12)


def test_a_hinge_locked_at_an_angle_turns_its_body_about_the_axis(tmp_path):
    arm = six_joint_urdf(tmp_path / "arm.urdf")
    write_sidecar(arm, "lock: {j6: 0.7}\n")
    locked, whole = _unfused(model_spec(arm, "tool")), _unfused(mujoco.MjSpec.from_file(str(arm)))
    d_locked, d_whole = mujoco.MjData(locked), mujoco.MjData(whole)
    d_locked.qpos[:] = BENT_HOME[:5]
    d_whole.qpos[:] = [*BENT_HOME[:5], 0.7]
    mujoco.mj_kinematics(locked, d_locked)
    mujoco.mj_kinematics(whole, d_whole)
    np.testing.assert_allclose(d_locked.body("tool").xpos, d_whole.body("tool").xpos, atol=1e-12)
    np.testing.assert_allclose(d_locked.body("tool").xmat, d_whole.body("tool").xmat, atol=1e-12)


def test_friction_from_the_sidecar_is_reported_and_simulated_and_friction_false_removes_all(arm):
    write_sidecar(arm, f"home: {BENT_HOME}\ndamping: 0.25\nfrictionloss: [0.5, 0.5, 0.5, 0.1, 0.1, 0.1]\n")
    robot = load_robot(arm)
    assert robot.friction_summary() == "damping 0.25 N m s/rad, frictionloss [0.5, 0.5, 0.5, 0.1, 0.1, 0.1] N m"
    plant = Plant(1, robot)
    np.testing.assert_array_equal(plant.model.dof_damping, robot.viscous)
    np.testing.assert_array_equal(plant.model.dof_frictionloss, robot.frictionloss)
    frictionless = Plant(1, robot, friction=False)
    assert not frictionless.model.dof_damping.any() and not frictionless.model.dof_frictionloss.any()


def test_a_file_that_carries_frictionloss_reports_it():
    from pathlib import Path

    xarm = Path(__file__).resolve().parents[3] / "shared" / "robots" / "xarm7_nohand.xml"
    if not xarm.is_file():
        pytest.skip("../shared/robots is not here")
    robot = load_robot(xarm)
    np.testing.assert_array_equal(robot.frictionloss, np.ones(7))
    assert "frictionloss 1 N m" in robot.friction_summary()


@pytest.mark.parametrize(
    "text, needle",
    [
        ("torque_limits: [1]\n", "unknown robot fact 'torque_limits'"),
        ("torque_limit: [10, -1, 10, 10, 10, 10]\n", "torque_limit must be positive"),
        ("torque_limit: [10, 10]\n", "torque_limit needs 6 values"),
        ("damping: [1, 2]\n", "damping needs one value or 6"),
        ("frictionloss: -1\n", "frictionloss must be non-negative"),
        ("home: [0, 0, .nan, 0, 0, 0]\n", "home must be finite"),
        ("lock: {no_such_joint: 0}\n", "lock: no joint named 'no_such_joint'"),
        ("lock: {j6: true}\n", "lock.j6 must be a finite number"),
        ("ee: 3\n", "ee must be the name of a site"),
        ("- 1\n", "expected a mapping"),
    ],
)
def test_a_bad_sidecar_is_refused_naming_the_key(arm, text, needle):
    write_sidecar(arm, text)
    with pytest.raises(ModelFileError, match=needle.replace("(", r"\(").replace("[", r"\[")):
        load_robot(arm)


def test_a_physics_step_that_does_not_divide_the_period_is_chosen_and_said(tmp_path, caplog):
    from torch_nnosc.model.robot import robot_path

    text = robot_path("ur5e").read_text()
    assert 'timestep="0.0005"' in text
    model = tmp_path / "ur5e_2ms.xml"
    model.write_text(text.replace('timestep="0.0005"', 'timestep="0.0007"', 1))
    package = logging.getLogger("torch_nnosc")
    propagate = package.propagate
    with caplog.at_level(logging.INFO, logger="torch_nnosc.sim.plant"):
        package.propagate = True  # caplog listens at the root
        try:
            plant = Plant(1, model, control_period=1e-3)
        finally:
            package.propagate = propagate
    assert plant.model.opt.timestep == pytest.approx(0.0005) and plant.substeps == 2
    # one message (caplog may see a record twice: at the logger and, propagated, at the root)
    lines = sorted({r.getMessage() for r in caplog.records if "does not divide the control period" in r.getMessage()})
    assert len(lines) == 1 and "0.0007 s" in lines[0] and "0.0005 s" in lines[0], lines
    said = len(caplog.records)
    with caplog.at_level(logging.INFO, logger="torch_nnosc.sim.plant"):
        package.propagate = True
        try:
            Plant(1, model, control_period=1e-3)  # said once per process: a tuner builds a plant per batch
        finally:
            package.propagate = propagate
    assert not [r for r in caplog.records[said:] if "does not divide" in r.getMessage()]


def test_numbers_are_read_the_yaml_1_2_way(arm):
    """PyYAML (YAML 1.1) reads ``1e-3`` as text; the configs read it as a number, so does the sidecar."""
    write_sidecar(arm, f"home: {BENT_HOME}\ndamping: 1e-3\ntorque_limit: [8e1, 8e1, 8e1, 2e1, 2e1, 2e1]\n")
    robot = load_robot(arm)
    np.testing.assert_array_equal(robot.viscous, np.full(6, 1e-3))
    np.testing.assert_array_equal(robot.torque_limit, [80, 80, 80, 20, 20, 20])


def test_a_key_given_twice_is_refused(arm):
    write_sidecar(arm, f"home: {BENT_HOME}\ndamping: 1\ndamping: 2\n")
    with pytest.raises(ModelFileError, match="duplicate key 'damping'"):
        load_robot(arm)
