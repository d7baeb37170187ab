"""torch_nnosc.model.robot: the description read from MuJoCo's compiled model, checked against MuJoCo's
own functions, the Robotics Toolbox values, and the typed errors for models it must refuse."""

import math
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from conftest import DATA, REPO, ROBOTS, uniform_poses

from torch_nnosc.errors import ModelFileError
from torch_nnosc.model.dynamics import RigidBodyDynamics
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.robot import (
    DEFAULT_ENCODER_RESOLUTION,
    EMBEDDED_ROBOTS,
    FACT_NAMES,
    load_robot,
    model_spec,
    robot_path,
)

SHARED = REPO.parent / "shared" / "reference" / "puma560_reference.json"  # beside the checkout
N_DOF = {"puma560": 6, "ur5e": 6, "panda": 7, "fr3": 7}


# --- the embedded robots against MuJoCo ------------------------------------------------------------
def test_embedded_robots_are_package_data():
    assert EMBEDDED_ROBOTS == ROBOTS
    for name in EMBEDDED_ROBOTS:
        path = robot_path(name)
        assert path.is_file() and path.name == f"{name}.xml"
        robot = load_robot(name)
        assert robot.n_dof == N_DOF[name] and robot.path == path
        assert robot.is_redundant == (N_DOF[name] > 6)


@pytest.fixture(scope="module", params=ROBOTS)
def arm(request, mujoco_reference):
    """(robot, RigidBodyDynamics, Kinematics, MuJoCo reference, 20 poses inside the limits)."""
    robot = load_robot(request.param)
    q = uniform_poses(20, seed=1, robot=request.param)
    return robot, RigidBodyDynamics(robot), Kinematics(robot), mujoco_reference(request.param), q


def test_mass_matrix_equals_mujoco_full_m(arm):
    """M(q) from the RNEA vs mj_fullM (both with the rotor inertia) at 20 poses, to 1e-9."""
    robot, dyn, _, ref, q = arm
    M = dyn.mass_matrix(q).numpy()
    for k in range(len(q)):
        np.testing.assert_allclose(M[k], ref.terms(q[k]).M, rtol=0, atol=1e-9)


def test_mujoco_mass_matrix_includes_the_armature_as_the_description_does(arm):
    """MuJoCo's M with the armature zeroed differs by exactly diag(armature): both sides count it."""
    robot, dyn, _, ref, q = arm
    model = mujoco.MjModel.from_xml_path(str(robot.path))
    np.testing.assert_allclose(model.dof_armature, robot.armature, rtol=0, atol=0)
    model.dof_armature[:] = 0.0
    data = mujoco.MjData(model)
    data.qpos[:] = q[0]
    mujoco.mj_forward(model, data)
    M0 = np.zeros((robot.n_dof, robot.n_dof))
    mujoco.mj_fullM(model, data, M0)
    assert robot.armature.min() > 0
    np.testing.assert_allclose(dyn.mass_matrix(q[0])[0].numpy() - M0, np.diag(robot.armature), rtol=0, atol=1e-9)


def test_gravity_equals_mujoco_bias_at_rest(arm):
    """g(q) vs MuJoCo's qfrc_bias at zero velocity, 20 poses, to 1e-9 N m."""
    robot, dyn, _, ref, q = arm
    g = dyn.gravity(q).numpy()
    assert np.abs(g).max() > 1.0  # the poses do load the joints
    for k in range(len(q)):
        np.testing.assert_allclose(g[k], ref.terms(q[k]).bias, rtol=0, atol=1e-9)


def test_coriolis_and_centrifugal_equal_mujoco_bias_in_motion(arm):
    """inverse_dynamics(q, q̇, 0) = B q̇ + g vs qfrc_bias at non-zero q̇, and B q̇ alone vs the
    difference of qfrc_bias at q̇ and at rest."""
    robot, dyn, _, ref, q = arm
    qd = np.random.default_rng(2).normal(0.0, 1.5, size=q.shape)
    bias = dyn.inverse_dynamics(q, qd, np.zeros_like(q)).numpy()
    cor = dyn.coriolis_force(q, qd).numpy()
    assert np.abs(cor).max() > 0.1
    for k in range(len(q)):
        moving, rest = ref.terms(q[k], qd[k]).bias, ref.terms(q[k]).bias
        np.testing.assert_allclose(bias[k], moving, rtol=0, atol=1e-9)
        np.testing.assert_allclose(cor[k], moving - rest, rtol=0, atol=1e-9)


def test_jacobian_equals_mujoco_jac_site(arm):
    """Geometric J (rows [linear; angular], base frame) vs mj_jacSite at the ee site, to 1e-9."""
    robot, _, kin, ref, q = arm
    J = kin.jacobian(q).numpy()
    assert J.shape == (len(q), 6, robot.n_dof)
    for k in range(len(q)):
        np.testing.assert_allclose(J[k], ref.terms(q[k]).J, rtol=0, atol=1e-9)


def test_moving_mass_equals_mujoco_subtree_mass(arm):
    """Fixed bodies are folded into links: the links' masses add up to MuJoCo's subtree mass of the
    first moving body (the fixed base is not part of any link)."""
    robot, _, _, ref, _ = arm
    m = ref.model
    first = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.links[0].name)
    assert sum(lk.mass for lk in robot.links) == pytest.approx(float(m.body_subtreemass[first]), rel=1e-12)
    assert robot.joint_names == tuple(m.joint(i).name for i in range(m.njnt))


def test_torque_limits_and_home_keyframe_come_from_the_model(arm):
    robot, _, _, ref, _ = arm
    m = ref.model
    expected = [float(np.abs(m.actuator_ctrlrange[a]).min() * abs(m.actuator_gear[a, 0])) for a in range(m.nu)]
    np.testing.assert_allclose(robot.torque_limit, expected, rtol=0, atol=0)
    home = robot.keyframe("home")
    np.testing.assert_array_equal(home, m.key("home").qpos)
    lo, hi = robot.joint_limits.T
    assert np.all(home >= lo) and np.all(home <= hi)
    # franky-sim's FR3 steps 1 ms with implicitfast, and so does its model here; the others 0.5 ms
    assert robot.timestep == m.opt.timestep == (0.001 if robot.name == "fr3" else 0.0005)


def test_description_arrays_are_read_only():
    robot = load_robot("puma560")
    for name in ("gear_ratio", "coulomb_pos", "torque_limit", "ee_pos"):
        with pytest.raises(ValueError):
            getattr(robot, name)[0] = 1.0
    with pytest.raises(ValueError):
        robot.links[0].pos[0] = 1.0
    home = robot.keyframe("home")
    home[0] = 5.0  # keyframe() returns a copy
    assert robot.keyframe("home")[0] == 0.0


# --- the PUMA 560 against the Robotics Toolbox ------------------------------------------------------
def test_reference_copy_matches_shared_original():
    if not SHARED.is_file():
        pytest.skip("shared/reference is not beside this checkout")
    assert (DATA / "puma560_reference.json").read_bytes() == SHARED.read_bytes()


def test_puma_description_matches_toolbox_parameters(toolbox):
    robot = load_robot("puma560")
    links = toolbox["links"]
    assert robot.n_dof == 6 and robot.joint_names == tuple(f"joint{i}" for i in range(1, 7))
    np.testing.assert_allclose(robot.joint_limits, [lk["qlim"] for lk in links], rtol=0, atol=1e-12)
    np.testing.assert_allclose(robot.gear_ratio, [lk["G"] for lk in links], rtol=1e-12)
    np.testing.assert_allclose(robot.viscous, [lk["B"] * lk["G"] ** 2 for lk in links], rtol=1e-9)
    np.testing.assert_allclose(robot.coulomb_pos, [lk["Tc"][0] * abs(lk["G"]) for lk in links], rtol=1e-9)
    np.testing.assert_allclose(robot.coulomb_neg, [-lk["Tc"][1] * abs(lk["G"]) for lk in links], rtol=1e-9)
    # joints 2..6 carry exactly the toolbox masses; link 1 is the documented 1e-6 kg stand-in
    np.testing.assert_allclose([lk.mass for lk in robot.links[1:]], [lk["m"] for lk in links[1:]], rtol=1e-12)
    assert robot.links[0].mass == pytest.approx(1e-6)
    # armature: toolbox G^2 Jm, joint 1 less the 0.005 moved into link 3's inertia
    expected = np.array(toolbox["armature_G2Jm"]) - np.array([0.005, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(robot.armature, expected, rtol=1e-12)


@pytest.mark.parametrize("pose", ["qz", "qr", "qs", "qn"])
def test_puma_mass_matrix_gravity_and_jacobian_match_the_toolbox(toolbox, pose):
    """The description's dynamics and kinematics reproduce the toolbox's M, g, jacob0 and fkine."""
    robot = load_robot("puma560")
    ref = toolbox["poses"][pose]
    np.testing.assert_allclose(robot.keyframe(pose), ref["q"], rtol=0, atol=1e-12)
    dyn, kin = RigidBodyDynamics(robot), Kinematics(robot)
    M_ref, g_ref = np.array(ref["M"]), np.array(ref["g"])
    assert np.abs(dyn.mass_matrix(ref["q"])[0].numpy() - M_ref).max() <= 1e-6 * np.abs(M_ref).max()
    assert np.abs(dyn.gravity(ref["q"])[0].numpy() - g_ref).max() <= 1e-6 * np.abs(g_ref).max()
    p, R, J = kin.fk_jacobian(ref["q"])
    T = np.array(ref["fkine"])
    np.testing.assert_allclose(p[0].numpy(), T[:3, 3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(R[0].numpy(), T[:3, :3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(J[0].numpy(), np.array(ref["jacob0"]), rtol=0, atol=1e-6)


def test_puma_encoder_resolution_is_one_count_at_the_joint(toolbox):
    robot = load_robot("puma560")
    expected = [2 * math.pi / (1000 * abs(lk["G"])) for lk in toolbox["links"]]
    np.testing.assert_allclose(robot.encoder_resolution, expected, rtol=1e-12)
    assert robot.fact_sources["encoder_resolution"] == "model"


def test_puma_home_keyframe_and_unknown_keyframe():
    robot = load_robot("puma560")
    np.testing.assert_allclose(robot.keyframe("home"), [0, math.pi / 4, -math.pi, 0, -math.pi / 4, 0])
    assert np.all(robot.torque_limit > 0) and np.all(np.isfinite(robot.torque_limit))
    with pytest.raises(ModelFileError, match="no keyframe named 'nope'.*known: home, qn, qr, qs, qz"):
        robot.keyframe("nope")


# --- user models: small files written into tmp_path ---------------------------------------------------
def _arm_xml(
    joint2: str = 'axis="0 1 0"',
    body2: str = 'pos="0 0 0.2"',
    extra_body: str = "",
    actuators: int = 2,
    site: str = "ee",
    custom: str = "",
    keyframe: str = "",
) -> str:
    """A two-link hinge arm: joint j1 about z, joint j2 as given, site at the tip of link l2."""
    acts = "".join(f'<motor joint="j{i + 1}" ctrlrange="-10 10"/>' for i in range(actuators))
    return f"""<mujoco model="tiny">
  <compiler angle="radian"/>
  {custom}
  <worldbody>
    <body name="l1">
      <joint name="j1" axis="0 0 1" range="-2 2" damping="0.3" armature="0.01"/>
      <inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.01"/>
      <body name="l2" {body2}>
        <joint name="j2" {joint2}/>
        <inertial pos="0.1 0.02 0" quat="0.9 0.1 0.3 0" mass="0.5" diaginertia="0.01 0.02 0.015"/>
        <site name="{site}" pos="0.2 0 0.05" euler="0.3 0 0.2"/>
      </body>
      {extra_body}
    </body>
  </worldbody>
  <actuator>{acts}</actuator>
  {keyframe}
</mujoco>"""


def _write(tmp_path, text: str, name: str = "model.xml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _variant(tmp_path, old: str, new: str) -> Path:
    text = robot_path("puma560").read_text()
    assert old in text
    return _write(tmp_path, text.replace(old, new, 1))


def _check_against_mujoco(robot, n_poses: int = 5):
    """J, FK, M and g of a description vs MuJoCo on the same file."""
    model = mujoco.MjModel.from_xml_path(str(robot.path))
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, robot.ee_site)
    kin, dyn = Kinematics(robot), RigidBodyDynamics(robot)
    lo, hi = np.clip(robot.joint_limits.T, -3.0, 3.0)
    for q in np.random.default_rng(5).uniform(lo, hi, size=(n_poses, robot.n_dof)):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jp, jr, site)
        M = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, M)
        p, R, J = kin.fk_jacobian(q)
        np.testing.assert_allclose(p[0].numpy(), data.site_xpos[site], rtol=0, atol=1e-9)
        np.testing.assert_allclose(R[0].numpy(), data.site_xmat[site].reshape(3, 3), rtol=0, atol=1e-9)
        np.testing.assert_allclose(J[0].numpy(), np.vstack([jp, jr]), rtol=0, atol=1e-9)
        np.testing.assert_allclose(dyn.mass_matrix(q)[0].numpy(), M, rtol=0, atol=1e-9)
        np.testing.assert_allclose(dyn.gravity(q)[0].numpy(), data.qfrc_bias, rtol=0, atol=1e-9)


def test_a_small_user_arm_with_defaults(tmp_path):
    """Facts absent from the model take their documented defaults; the description matches MuJoCo."""
    robot = load_robot(_write(tmp_path, _arm_xml()))
    assert robot.n_dof == 2 and robot.ee_site == "ee" and robot.name == "tiny"
    np.testing.assert_array_equal(robot.coulomb_pos, [0, 0])
    np.testing.assert_array_equal(robot.gear_ratio, [1, 1])
    np.testing.assert_allclose(robot.encoder_resolution, [DEFAULT_ENCODER_RESOLUTION] * 2, rtol=1e-15)
    assert pytest.approx(2 * math.pi / 2**20, rel=1e-15) == DEFAULT_ENCODER_RESOLUTION
    assert set(robot.fact_sources.values()) == {"default"}
    np.testing.assert_allclose(robot.viscous, [0.3, 0.0])
    np.testing.assert_allclose(robot.armature, [0.01, 0.0])
    np.testing.assert_allclose(robot.torque_limit, [10.0, 10.0])
    assert robot.joint_limits[1].tolist() == [-math.inf, math.inf]  # an unlimited joint
    assert robot.keyframes == {}
    with pytest.raises(ModelFileError, match="no keyframe named 'home'.*known: none"):
        robot.keyframe("home")
    _check_against_mujoco(robot)


def test_joint_offsets_and_euler_orientations_are_placed_exactly(tmp_path):
    """A joint with pos (off its body origin) and bodies turned by euler: J, FK, M, g vs MuJoCo."""
    text = _arm_xml(joint2='axis="0.3 1 0.2" pos="0.05 -0.03 0.02"', body2='pos="0.01 0.02 0.2" euler="0.4 -0.2 1.0"')
    _check_against_mujoco(load_robot(_write(tmp_path, text)))


def test_puma_variants_with_joint_offset_and_euler_are_accepted(tmp_path):
    """The old parser refused these; MuJoCo's compiler handles them and the description follows."""
    path = _variant(tmp_path, '<joint name="joint3"', '<joint name="joint3" pos="0 0.03 0.1"')
    _check_against_mujoco(load_robot(path), n_poses=3)
    path = _variant(
        tmp_path, '<body name="link3" pos="0.4318 0 0">', '<body name="link3" pos="0.4318 0 0" euler="0 0 1">'
    )
    _check_against_mujoco(load_robot(path), n_poses=3)


def test_facts_from_custom_numerics(tmp_path):
    custom = """<custom><numeric name="coulomb_pos" data="1 2"/><numeric name="coulomb_neg" data="3 4"/>
      <numeric name="gear_ratio" data="-10 20"/>
      <numeric name="encoder_counts_per_motor_rev" data="500 1000"/></custom>"""
    robot = load_robot(_write(tmp_path, _arm_xml(custom=custom)))
    np.testing.assert_array_equal(robot.coulomb_pos, [1, 2])
    np.testing.assert_array_equal(robot.coulomb_neg, [3, 4])
    np.testing.assert_allclose(robot.encoder_resolution, [2 * math.pi / 5000, 2 * math.pi / 20000], rtol=1e-15)
    assert robot.fact_sources["coulomb_pos"] == "model" and robot.fact_sources["stiction"] == "default"
    assert robot.fact_sources["encoder_resolution"] == "model"


def test_facts_from_a_sidecar_file(tmp_path):
    """``<stem>.nnosc.yaml`` beside the model supplies facts MJCF/URDF has no field for."""
    path = _write(tmp_path, _arm_xml())
    (tmp_path / "model.nnosc.yaml").write_text("stiction: [0.5, 0.25]\nencoder_resolution: [1.0e-4, 2.0e-4]\n")
    robot = load_robot(path)
    np.testing.assert_array_equal(robot.stiction, [0.5, 0.25])
    np.testing.assert_array_equal(robot.encoder_resolution, [1e-4, 2e-4])
    assert robot.fact_sources["stiction"] == "sidecar" and robot.fact_sources["coulomb_pos"] == "default"


@pytest.mark.parametrize(
    "sidecar,match",
    [
        ("friction: [1, 2]\n", "unknown robot fact 'friction'"),
        ("coulomb_pos: [1, 2]\n", "'coulomb_pos' is given in the model too"),
        ("stiction: [1, 2, 3]\n", "'stiction' \\(sidecar\\) needs 2 finite numbers"),
        ("stiction: [1, -2]\n", "'stiction' \\(sidecar\\) must be non-negative"),
        ("gear_ratio: [0, 2]\n", "'gear_ratio' \\(sidecar\\) must be non-zero"),
        ("encoder_resolution: [1.0e-4, 1.0e-4]\nencoder_counts_per_motor_rev: [10, 10]\n", "not both"),
        ("- 1\n- 2\n", "expected a mapping"),
    ],
)
def test_bad_facts_are_refused_with_the_fact_named(tmp_path, sidecar, match):
    custom = '<custom><numeric name="coulomb_pos" data="1 2"/></custom>'
    path = _write(tmp_path, _arm_xml(custom=custom))
    (tmp_path / "model.nnosc.yaml").write_text(sidecar)
    with pytest.raises(ModelFileError, match=match):
        load_robot(path)


def test_fact_names_are_the_documented_ones():
    assert set(FACT_NAMES) == {
        "coulomb_pos",
        "coulomb_neg",
        "stiction",
        "stribeck_decay",
        "gear_ratio",
        "encoder_counts_per_motor_rev",
        "encoder_resolution",
        "gravity_compensated",
    }


def test_a_changed_file_is_read_again(tmp_path):
    path = _write(tmp_path, _arm_xml())
    assert load_robot(path).viscous[0] == pytest.approx(0.3)
    path.write_text(_arm_xml().replace('damping="0.3"', 'damping="0.7"'))
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a distinct mtime even on coarse clocks
    assert load_robot(path).viscous[0] == pytest.approx(0.7)


def test_ee_site_selects_the_site_and_attachment_site_is_the_fallback(tmp_path):
    robot = load_robot(_write(tmp_path, _arm_xml(site="attachment_site")))
    assert robot.ee_site == "attachment_site"
    robot = load_robot(_write(tmp_path, _arm_xml(site="tool"), name="tool.xml"), ee_site="tool")
    assert robot.ee_site == "tool"
    _check_against_mujoco(robot, n_poses=2)


# --- refused models: typed errors naming the problem ----------------------------------------------
def test_missing_file_is_a_model_file_error(tmp_path):
    with pytest.raises(ModelFileError, match="robot model not found: .*absent.xml.*embedded robots: puma560"):
        load_robot(tmp_path / "absent.xml")
    with pytest.raises(ModelFileError, match="expected an MJCF"):
        load_robot(_write(tmp_path, "x", name="model.txt"))


def test_model_file_error_is_a_value_error():
    assert issubclass(ModelFileError, ValueError)


def test_invalid_xml_passes_mujocos_message_on(tmp_path):
    with pytest.raises(ModelFileError, match="MuJoCo could not read .*model.xml: XML parse error"):
        load_robot(_write(tmp_path, "<mujoco><worldbody>"))
    bad = _arm_xml().replace('mass="1"', 'mass="heavy"')
    with pytest.raises(ModelFileError, match="bad format in attribute 'mass'"):
        load_robot(_write(tmp_path, bad))


def test_a_model_that_does_not_compile_passes_mujocos_message_on(tmp_path):
    bad = _arm_xml().replace('<motor joint="j2"', '<motor joint="j9"')
    with pytest.raises(ModelFileError, match="MuJoCo could not compile .*unknown transmission target 'j9'"):
        load_robot(_write(tmp_path, bad))


def test_compile_errors_keep_the_element_mujoco_names(tmp_path):
    """MuJoCo says which body has no mass ("Element name 'link2', id 2, line ..."): keep that part."""
    text = robot_path("puma560").read_text()
    start = text.index('<inertial pos="0.068')
    end = text.index("/>", start) + 2
    with pytest.raises(ModelFileError, match="mjMINVAL") as info:
        load_robot(_write(tmp_path, text[:start] + text[end:]))
    assert "link2" in str(info.value)


def test_an_ee_site_naming_no_site_is_refused(tmp_path):
    path = _write(tmp_path, _arm_xml())
    with pytest.raises(ModelFileError, match="no site named 'tool'; sites in the model: ee"):
        load_robot(path, ee_site="tool")
    # no site of the usual names: the one site deepest on the chain is the tool
    assert load_robot(_write(tmp_path, _arm_xml(site="tip"), name="tip.xml")).ee_site == "tip"
    with pytest.raises(ModelFileError, match="no site named 'nope'"):
        load_robot("puma560", ee_site="nope")


@pytest.mark.parametrize("joint2,kind", [('type="slide" axis="1 0 0"', "slide"), ('type="ball"', "ball")])
def test_slide_and_ball_joints_are_refused(tmp_path, joint2, kind):
    with pytest.raises(ModelFileError, match=f"joint 'j2' is a {kind} joint; torch_nnosc needs a serial arm of hinges"):
        load_robot(_write(tmp_path, _arm_xml(joint2=joint2)))


def test_a_free_joint_is_refused(tmp_path):
    text = _arm_xml().replace(
        '<body name="l1">',
        '<body name="base"><freejoint name="float"/>'
        '<inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/><body name="l1">',
    )
    text = text.replace("</worldbody>", "</body></worldbody>")
    with pytest.raises(ModelFileError, match="joint 'float' is a free joint"):
        load_robot(_write(tmp_path, text))


def test_a_branching_tree_is_refused(tmp_path):
    side = (
        '<body name="side" pos="0 0.1 0"><joint name="j3" axis="1 0 0"/>'
        '<inertial pos="0 0 0" mass="0.1" diaginertia="0.001 0.001 0.001"/></body>'
    )
    with pytest.raises(
        ModelFileError, match="the kinematic tree branches: joint 'j3' of body 'side' is not on the chain to site 'ee'"
    ):
        load_robot(_write(tmp_path, _arm_xml(extra_body=side)))


def test_two_hinges_in_one_body_are_refused(tmp_path):
    text = _arm_xml(joint2='axis="0 1 0"/><joint name="j2b" axis="1 0 0"')
    text = text.replace("</actuator>", '<motor joint="j2b" ctrlrange="-1 1"/></actuator>')
    with pytest.raises(ModelFileError, match="body 'l2' has 2 joints"):
        load_robot(_write(tmp_path, text))


def test_fewer_actuators_than_joints_is_refused(tmp_path):
    with pytest.raises(ModelFileError, match="1 actuators for 2 joints: no joint actuator drives j2"):
        load_robot(_write(tmp_path, _arm_xml(actuators=1)))


def test_an_actuator_without_a_force_range_is_refused(tmp_path):
    text = _arm_xml().replace('<motor joint="j2" ctrlrange="-10 10"/>', '<motor name="m2" joint="j2"/>')
    with pytest.raises(ModelFileError, match="actuator 'm2' has no force range"):
        load_robot(_write(tmp_path, text))


def _urdf(l2_inertial: bool = True, tool: bool = False) -> str:
    inertia = '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/>'
    l2 = f'<inertial><origin xyz="0.1 0 0"/><mass value="0.5"/>{inertia}</inertial>' if l2_inertial else ""
    ee = (
        (
            '<link name="ee"/><joint name="tool" type="fixed"><parent link="l2"/><child link="ee"/>'
            '<origin xyz="0.2 0 0"/></joint>'
        )
        if tool
        else ""
    )
    return f"""<robot name="tiny">
  <link name="base"><inertial><mass value="1"/>{inertia}</inertial></link>
  <link name="l1">
    <inertial><origin xyz="0 0 0.1"/><mass value="1"/>{inertia}</inertial>
    <visual><geometry><mesh filename="meshes/l1.stl"/></geometry></visual>
  </link>
  <link name="l2">{l2}<collision><geometry><mesh filename="meshes/l2.stl"/></geometry></collision></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="10" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.2"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="5" velocity="1"/></joint>
  {ee}
</robot>"""


def test_a_urdf_with_a_missing_mesh_it_needs_is_refused(tmp_path):
    """A link with no <inertial> takes its mass from its (missing) mesh: refused, naming both."""
    with pytest.raises(ModelFileError, match="mesh file 'meshes/l2.stl' is missing and cannot be skipped: body 'l2'"):
        load_robot(_write(tmp_path, _urdf(l2_inertial=False), name="arm.urdf"))


def test_missing_meshes_without_physics_are_skipped(tmp_path):
    """With explicit inertials the missing meshes carry no physics: the spec drops them and compiles."""
    path = _write(tmp_path, _urdf(), name="arm.urdf")
    spec = model_spec(path)
    assert len(spec.meshes) == 0
    model = spec.compile()
    assert model.njnt == 2 and model.ngeom == 0


def test_a_urdf_arm_loads_with_its_effort_limits(tmp_path):
    """A URDF with a fixed tool link 'ee' and effort limits: the documented MJCF-or-URDF input."""
    path = _write(tmp_path, _urdf(tool=True), name="arm.urdf")
    robot = load_robot(path)
    assert robot.n_dof == 2
    np.testing.assert_allclose(robot.torque_limit, [10.0, 5.0])
    p = Kinematics(robot).forward_kinematics(torch.zeros(2, dtype=torch.float64)).p
    np.testing.assert_allclose(p[0].numpy(), [0.2, 0.0, 0.3], atol=1e-12)
