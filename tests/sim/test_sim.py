"""torch_nnosc.sim.plant: the plant's friction, payload, batching, encoders and noise, checked against
MuJoCo's own functions on the robot's file, the Robotics Toolbox friction parameters and analytic
formulas."""

import json
import math

import mujoco
import numpy as np
import pytest
import torch

from torch_nnosc.errors import ConfigError, NonFiniteError, ShapeError
from torch_nnosc.model.dynamics import RigidBodyDynamics
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.robot import load_robot
from torch_nnosc.sim.plant import Plant, friction_callback_available

BACKENDS = [
    "numpy",
    pytest.param(
        "c",
        marks=pytest.mark.skipif(not friction_callback_available(), reason="no C compiler for the friction callback"),
    ),
]


@pytest.fixture(scope="module")
def dyn():
    return RigidBodyDynamics()


def _eq6(toolbox, robot, qd, smoothing=0.0):
    """Eq. (6) from the toolbox's B, G, Tc (independent of the MJCF numbers) and the model's stiction."""
    out = []
    for j, (lk, v) in enumerate(zip(toolbox["links"], qd, strict=True)):
        G = abs(lk["G"])
        coulomb = lk["Tc"][0] * G if v > 0 else -lk["Tc"][1] * G
        sgn = float(np.sign(v)) if smoothing == 0 else float(np.clip(v / smoothing, -1, 1))
        level = coulomb + robot.stiction[j] * math.exp(-robot.stribeck_decay[j] * v * v)
        out.append(lk["B"] * G * G * v + level * sgn)
    return np.array(out)


# --- friction (eq. 6) as the step applies it ---------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_step_applies_eq6_friction_with_its_sign_and_asymmetry(toolbox, mujoco_reference, backend, sign):
    """One physics step from a spinning state with zero torque: q̇ changes by exactly MuJoCo's
    semi-implicit Euler step (M + h D) Δq̇ = h (−qfrc_bias − τ_fric) with τ_fric of eq. (6) from the
    toolbox's B, G, Tc± — and not by the same step with the Coulomb levels swapped."""
    robot = load_robot("puma560")
    h = robot.timestep
    plant = Plant(1, friction_backend=backend, control_period=h, quantize=False)
    assert plant.friction_backend == backend and plant.substeps == 1
    q0 = robot.keyframe("home")
    qd = sign * np.array([0.5, 0.06, -0.03, -1.0, 0.2, 0.005])  # 0.06 rad/s: stiction matters; 0.005: the ramp
    plant.set_state(q=q0, qd=qd)
    plant.step(np.zeros((1, 6)))
    dv = plant.ground_truth().qd[0].numpy() - qd

    ref = mujoco_reference("puma560").terms(q0, qd)
    D = np.diag([lk["B"] * lk["G"] ** 2 for lk in toolbox["links"]])
    tau_fric = _eq6(toolbox, robot, qd, smoothing=plant.friction_smoothing)
    expected = h * np.linalg.solve(ref.M + h * D, -ref.bias - tau_fric)
    np.testing.assert_allclose(dv, expected, rtol=0, atol=1e-12)
    # the Coulomb levels swapped (coulomb_neg for q̇ > 0) would give a measurably different step
    level = np.where(qd > 0, robot.coulomb_neg, robot.coulomb_pos) + robot.stiction * np.exp(
        -robot.stribeck_decay * qd**2
    )
    wrong = h * np.linalg.solve(ref.M + h * D, -ref.bias - D @ qd - level * np.clip(qd / 0.01, -1, 1))
    assert np.abs(dv - wrong).max() > 1e-5
    np.testing.assert_allclose(plant.ground_truth().q[0].numpy(), q0 + h * (qd + dv), rtol=0, atol=1e-14)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_spinning_joint_without_gravity_decelerates_by_coulomb_plus_viscous(tmp_path, backend):
    """A single hinge about the vertical: q̇ drops by h (τ_c + b q̇) / (I + h b) per step, with the
    Coulomb level of the sign of q̇ (coulomb_pos = 2, coulomb_neg = 3 N m)."""
    xml = """<mujoco><option timestep="0.001" gravity="0 0 -9.81"/>
      <custom><numeric name="coulomb_pos" data="2"/><numeric name="coulomb_neg" data="3"/></custom>
      <worldbody><body name="l1"><joint name="j1" axis="0 0 1" damping="0.5" armature="0.1"/>
        <inertial pos="0 0 0" mass="1" diaginertia="0.2 0.2 0.4"/><site name="ee" pos="0.1 0 0"/></body></worldbody>
      <actuator><motor joint="j1" ctrlrange="-10 10"/></actuator><keyframe><key name="home" qpos="0"/></keyframe>
    </mujoco>"""
    path = tmp_path / "spinner.xml"
    path.write_text(xml)
    robot = load_robot(path)
    inertia, b, h = 0.4 + 0.1, 0.5, 1e-3
    for v0, coulomb in ((2.0, 2.0), (-2.0, 3.0)):
        plant = Plant(1, robot, friction_backend=backend, quantize=False)
        plant.set_state(q=[0.0], qd=[v0])
        v = v0
        for _ in range(plant.substeps):
            v = v - h * (math.copysign(coulomb, v) + b * v) / (inertia + h * b)
        plant.step(np.zeros((1, 1)))
        assert float(plant.ground_truth().qd[0, 0]) == pytest.approx(v, rel=0, abs=1e-13)
        assert abs(v) < abs(v0)


def test_c_and_numpy_friction_backends_agree(dyn):
    if not friction_callback_available():
        pytest.skip("no C compiler for the friction callback")
    rng = np.random.default_rng(4)
    tau = dyn.gravity(load_robot("puma560").keyframe("home")).numpy() + rng.normal(0, 10.0, size=(300, 2, 6))
    plants = {b: Plant(2, friction_backend=b) for b in ("numpy", "c")}
    singles = {b: Plant(1, friction_backend=b) for b in ("numpy", "c")}  # B = 1 takes the C step path for "c"
    for k in range(300):
        for b in plants:
            plants[b].step(tau[k])
            singles[b].step(tau[k, :1])
    for group in (plants, singles):
        a, c = group["numpy"].ground_truth(), group["c"].ground_truth()
        assert float((a.q - c.q).abs().max()) < 1e-12 and float((a.qd - c.qd).abs().max()) < 1e-10
    assert float(plants["c"].ground_truth().qd.abs().max()) > 0.1  # the arms did move


def test_applied_friction_equals_eq6_outside_the_smoothing_band(toolbox):
    plant = Plant(2)
    qd = np.array([[0.5, -0.3, 0.2, -1.0, 0.05, -0.02], [-0.011, 0.7, -0.4, 0.3, -2.0, 1.5]])
    plant.set_state(qd=qd)
    applied = plant.applied_friction().numpy()
    for b in range(2):
        np.testing.assert_allclose(applied[b], _eq6(toolbox, plant.robot, qd[b]), rtol=1e-9)


def test_friction_is_a_linear_ramp_inside_the_smoothing_band(toolbox):
    plant = Plant(1, friction_smoothing=0.01)
    qd = np.array([0.005, -0.0025, 0.0, 0.001, -0.009, 0.0099])
    plant.set_state(qd=qd[None])
    np.testing.assert_allclose(plant.applied_friction()[0].numpy(), _eq6(toolbox, plant.robot, qd, 0.01), rtol=1e-9)


def test_a_frictionless_plant_has_no_damping(mujoco_reference):
    robot = load_robot("puma560")
    h = robot.timestep
    plant = Plant(1, friction=False, control_period=h, quantize=False)
    q0, qd = robot.keyframe("home"), np.array([0.5, -0.3, 0.2, -1.0, 0.05, -0.02])
    plant.set_state(q=q0, qd=qd)
    plant.step(np.zeros((1, 6)))
    ref = mujoco_reference("puma560").terms(q0, qd)
    np.testing.assert_allclose(
        plant.ground_truth().qd[0].numpy() - qd, h * np.linalg.solve(ref.M, -ref.bias), rtol=0, atol=1e-12
    )
    assert float(plant.applied_friction().abs().max()) == 0.0


# --- the plant's MuJoCo model -------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["puma560", "ur5e", "panda"])
def test_plant_model_has_one_torque_motor_per_joint_and_the_descriptions_dynamics(name, mujoco_reference):
    """The recompiled model: motors with gear 1 and ctrlrange ±torque_limit, no contacts, and the same M and
    qfrc_bias as the robot's own file (and so as the description)."""
    robot = load_robot(name)
    plant = Plant(1, robot)
    m = plant.model
    assert m.nu == robot.n_dof
    assert [m.actuator(a).name for a in range(m.nu)] == [f"nnosc_motor_{j}" for j in robot.joint_names]
    np.testing.assert_array_equal(m.actuator_gear[:, 0], np.ones(robot.n_dof))
    np.testing.assert_array_equal(m.actuator_ctrlrange, np.stack([-robot.torque_limit, robot.torque_limit], 1))
    assert m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    data = mujoco.MjData(m)
    q = robot.keyframe("home") + 0.1
    data.qpos[:], data.qvel[:] = q, 0.3
    mujoco.mj_forward(m, data)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, data, M)
    ref = mujoco_reference(name).terms(q, np.full(robot.n_dof, 0.3))
    np.testing.assert_allclose(M, ref.M, rtol=0, atol=1e-12)
    np.testing.assert_allclose(data.qfrc_bias, ref.bias, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.dof_damping, robot.viscous, rtol=0, atol=0)


# --- holding and falling --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "friction",
    [
        True,
        False,
    ],
)
def test_holding_the_gravity_torque_keeps_the_arm_at_rest(dyn, home_q, friction):
    plant = Plant(1, friction=friction)
    g = dyn.gravity(home_q)
    for _ in range(500):
        plant.step(g)
    truth = plant.ground_truth()
    assert float((truth.q[0] - home_q).abs().max()) < 1e-9
    assert float(truth.qd.abs().max()) < 1e-9


@pytest.mark.parametrize("name", ["ur5e", "panda"])
def test_holding_the_gravity_torque_keeps_the_other_arms_at_rest(name):
    robot = load_robot(name)
    plant = Plant(1, robot)
    q0 = torch.tensor(robot.keyframe("home"))
    g = RigidBodyDynamics(robot).gravity(q0)
    for _ in range(300):
        plant.step(g)
    assert float((plant.ground_truth().q[0] - q0).abs().max()) < 1e-9


def test_without_the_gravity_torque_the_arm_falls(home_q):
    plant = Plant(1)
    for _ in range(100):
        plant.step(np.zeros((1, 6)))
    assert float((plant.ground_truth().q[0] - home_q).abs().max()) > 1e-3


# --- payload --------------------------------------------------------------------------------------
def _payload_torque(robot, q, mass, offset):
    """Holding torque of a point mass at ``offset`` in the tool frame: −J_pᵀ m g, with J_p the point's
    Jacobian from MuJoCo's mj_jacSite at the tool site (v_p = v + ω × R offset)."""
    model = mujoco.MjModel.from_xml_path(str(robot.path))
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    site = model.site(robot.ee_site).id
    jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jp, jr, site)
    r = data.site_xmat[site].reshape(3, 3) @ np.asarray(offset)
    J_point = jp - np.cross(r, jr.T).T  # ω × r = −r × ω
    return -J_point.T @ (mass * model.opt.gravity)


@pytest.mark.parametrize("batch", [1, 2])
def test_after_pickup_mujoco_gravity_grows_by_the_payloads_weight(dyn, home_q, batch):
    """After payload_at, holding g(q) + (−J_pᵀ m g) keeps the arm still to 1e-9 rad; g(q) alone does not.
    (Default offset, 5 cm along the tool axis, which points straight down at home: only the payload's
    weight and its horizontal lever arm matter here.)"""
    offset = (0.0, 0.0, 0.05)
    robot = load_robot("puma560")
    extra = _payload_torque(robot, home_q.numpy(), 2.0, offset)
    assert np.abs(extra).max() > 1.0
    g = dyn.gravity(home_q).expand(batch, 6).numpy()
    held = Plant(batch, payload_mass=2.0, payload_at=0.5)
    sag = Plant(batch, payload_mass=2.0, payload_at=0.5)
    for plant in (held, sag):
        for _ in range(500):
            plant.step(g)
        plant.set_state(q=home_q.expand(batch, 6), qd=torch.zeros(batch, 6))
    for _ in range(300):
        held.step(g + extra)
        sag.step(g)
    assert held.time > 0.5
    assert float((held.ground_truth().q - home_q).abs().max()) < 1e-9
    assert float((sag.ground_truth().q - home_q).abs().max()) > 1e-4


def test_a_payload_from_the_start_is_held_by_its_weight(dyn, home_q):
    offset = (0.0, 0.0, 0.05)
    plant = Plant(1, payload_mass=1.5, payload_at=0.0, payload_offset=offset)
    tau = dyn.gravity(home_q).numpy() + _payload_torque(plant.robot, home_q.numpy(), 1.5, offset)
    for _ in range(300):
        plant.step(tau)
    assert float((plant.ground_truth().q[0] - home_q).abs().max()) < 1e-9


@pytest.mark.parametrize("name", ["puma560", "panda"])
def test_the_payload_sits_at_payload_offset_in_the_tool_frame(name):
    """A sideways offset (and, for the Panda, a site in a fixed child body): the hold torque from the
    analytic lever arm at payload_offset keeps the arm still."""
    robot = load_robot(name)
    q0 = robot.keyframe("home")
    offset = (0.04, -0.03, 0.05)
    plant = Plant(1, robot, payload_mass=2.0, payload_at=0.0, payload_offset=offset)
    tau = RigidBodyDynamics(robot).gravity(q0).numpy() + _payload_torque(robot, q0, 2.0, offset)
    for _ in range(300):
        plant.step(tau)
    assert float(np.abs(plant.joint_positions[0] - q0).max()) < 1e-9


@pytest.mark.parametrize("batch", [1, 3])
def test_a_payload_changes_nothing_before_pickup(dyn, home_q, batch):
    """Identical trajectories to a plant without payload for t < payload_at, under random torques."""
    rng = np.random.default_rng(0)
    tau = dyn.gravity(home_q).numpy() + rng.normal(0, 1.0, size=(500, batch, 6))
    a = Plant(batch, payload_mass=2.0, payload_at=0.5, quantize=False)
    b = Plant(batch, quantize=False)
    for k in range(500):
        torch.testing.assert_close(a.step(tau[k]), b.step(tau[k]), rtol=0, atol=0)
    assert a.time == pytest.approx(0.5)
    torch.testing.assert_close(a.ground_truth().qd, b.ground_truth().qd, rtol=0, atol=0)


def test_pickup_is_felt_at_payload_at_and_the_state_is_continuous(dyn, home_q):
    """Holding g(q): at rest until 0.5 s; the pickup step then equals the first step of a plant that
    carries the payload from t = 0 (a model compiled with the mass), and q does not jump."""
    a = Plant(1, payload_mass=2.0, payload_at=0.5, quantize=False)
    b = Plant(1, payload_mass=2.0, payload_at=0.0, quantize=False)
    g = dyn.gravity(home_q).numpy()
    for _ in range(500):
        a.step(g)
    assert a.time == pytest.approx(0.5)
    assert float((a.ground_truth().q[0] - home_q).abs().max()) < 1e-9  # no payload yet: held still
    a.step(g)
    b.step(g)
    ta, tb = a.ground_truth(), b.ground_truth()
    for x, y in zip(ta, tb, strict=True):
        torch.testing.assert_close(x, y, rtol=0, atol=1e-12)
    assert float(tb.qdd.abs().max()) > 0.5  # the payload pulls the arm down from the pickup on
    assert float((ta.q[0] - home_q).abs().max()) < 1e-5  # continuous: one step of that acceleration


# --- batching: one MjData for B = 1, mujoco.batch for B > 1 ------------------------------------------
@pytest.mark.parametrize("name", ["puma560", "panda"])
def test_batched_plant_equals_separate_plants(name):
    robot = load_robot(name)
    gen = np.random.default_rng(3)
    tau = RigidBodyDynamics(robot).gravity(robot.keyframe("home")).numpy() + gen.normal(0, 3.0, size=(3, robot.n_dof))
    batch = Plant(3, robot)
    singles = [Plant(1, robot) for _ in range(3)]
    for _ in range(50):
        meas = batch.step(tau)
        single_meas = [s.step(tau[b : b + 1]) for b, s in enumerate(singles)]
    torch.testing.assert_close(meas, torch.cat(single_meas), rtol=0, atol=0)
    for b, single in enumerate(singles):
        torch.testing.assert_close(single.ground_truth().q, batch.ground_truth().q[b : b + 1], rtol=0, atol=0)
        torch.testing.assert_close(single.ground_truth().qd, batch.ground_truth().qd[b : b + 1], rtol=0, atol=0)
    assert float((batch.ground_truth().q[0] - torch.tensor(robot.keyframe("home"))).abs().max()) > 1e-3


def test_step_returns_the_measurement(home_q):
    for batch in (1, 2):
        plant = Plant(batch)
        out = plant.step(np.zeros((batch, 6)))
        torch.testing.assert_close(out, plant.measure(), rtol=0, atol=0)
        assert plant.steps == 1 and plant.time == pytest.approx(1e-3)


# --- encoders and noise ---------------------------------------------------------------------------
def test_measurement_is_quantised_to_the_documented_resolution(toolbox, home_q):
    plant = Plant(1)
    res = np.array([2 * math.pi / (1000 * abs(lk["G"])) for lk in toolbox["links"]])
    np.testing.assert_allclose(plant.resolution, res, rtol=1e-12)
    q_true = home_q.numpy() + np.array([1.234e-4, -3.3e-5, 7.77e-5, 2.5e-4, -1e-5, 4.4e-4])
    plant.set_state(q=q_true[None])
    q_meas = plant.measure()[0].numpy()
    counts = q_meas / res
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)  # whole counts
    assert np.all(np.abs(q_meas - q_true) <= res / 2 + 1e-15)
    assert np.any(q_meas != q_true)
    np.testing.assert_array_equal(plant.joint_positions[0], q_true)  # the truth is not quantised


def test_step_reading_is_quantised_too(home_q):
    plant = Plant(1)
    q = plant.step(np.full((1, 6), 5.0))[0].numpy()
    counts = q / plant.resolution
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
    assert np.all(np.abs(q - plant.joint_positions[0]) <= plant.resolution / 2 + 1e-15)


def test_unquantised_measurement_is_exact_and_noise_is_seeded(home_q):
    exact = Plant(1, quantize=False).measure()
    torch.testing.assert_close(exact[0], home_q, rtol=0, atol=0)
    a = Plant(1, quantize=False, noise_std=1e-3, seed=5).measure()
    b = Plant(1, quantize=False, noise_std=1e-3, seed=5).measure()
    c = Plant(1, quantize=False, noise_std=1e-3, seed=6).measure()
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.equal(a, c)
    assert 1e-5 < float((a - exact).abs().max()) < 1e-2


def test_noise_statistics_match_noise_std(home_q):
    std = np.array([1e-3, 2e-3, 0.0, 1e-3, 5e-4, 1e-3])
    plant = Plant(1, quantize=False, noise_std=std, seed=1)
    samples = torch.cat([plant.measure() for _ in range(2000)]).numpy() - home_q.numpy()
    np.testing.assert_allclose(samples.std(axis=0), std, rtol=0.1, atol=1e-12)
    assert np.abs(samples.mean(axis=0)).max() < 4 * std.max() / math.sqrt(2000)


def test_rng_state_round_trips(home_q):
    """Restoring the noise generator's state replays the same noise, in this plant or another one."""
    plant = Plant(2, noise_std=1e-3, seed=3)
    plant.step(np.zeros((2, 6)))
    state = plant.rng_state()
    assert json.loads(json.dumps(state)) == state  # plain data, for checkpoints
    first = torch.stack([plant.measure() for _ in range(3)])
    plant.set_rng_state(state)
    torch.testing.assert_close(torch.stack([plant.measure() for _ in range(3)]), first, rtol=0, atol=0)
    other = Plant(2, noise_std=1e-3, seed=99)
    other.set_state(q=plant.joint_positions)
    assert not torch.equal(other.measure(), first[0])
    other.set_rng_state(state)
    torch.testing.assert_close(torch.stack([other.measure() for _ in range(3)]), first, rtol=0, atol=0)
    with pytest.raises(ConfigError, match="invalid noise generator state"):
        plant.set_rng_state({"bit_generator": "PCG64", "state": {"state": "x"}})


# --- torques ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("batch", [1, 2])
def test_saturation_clamps_and_is_reported(batch):
    plant = Plant(batch)
    tau = np.zeros((batch, 6))
    tau[0, 1] = 1000.0
    tau[-1, 3] = -50.0
    tau[0, 0] = 10.0
    plant.step(tau)
    limit = plant.robot.torque_limit
    expected = np.abs(tau) > limit
    assert plant.saturated.tolist() == expected.tolist()
    np.testing.assert_array_equal(plant.commanded_torque, tau)
    np.testing.assert_array_equal(plant.applied_torque, np.clip(tau, -limit, limit))
    assert plant.applied_torque[0, 1] == limit[1] and plant.applied_torque[-1, 3] == -limit[3]
    plant.commanded_torque[0, 0] = 99.0  # copies
    assert plant.commanded_torque[0, 0] == 10.0


def test_saturation_is_a_torque_limit_the_arm_feels(home_q, dyn):
    """A command of 10× the limit on joint 2 moves the arm exactly as the limit itself does."""
    a, b = Plant(1, quantize=False), Plant(1, quantize=False)
    tau = dyn.gravity(home_q).numpy().copy()
    tau_limit = tau.copy()
    tau[0, 1] = 10 * a.torque_limit[1]
    tau_limit[0, 1] = a.torque_limit[1]
    for _ in range(20):
        a.step(tau)
        b.step(tau_limit)
    torch.testing.assert_close(a.ground_truth().q, b.ground_truth().q, rtol=0, atol=0)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("batch", [1, 2])
def test_nan_torque_raises_without_stepping(home_q, backend, batch):
    plant = Plant(batch, friction_backend=backend)
    plant.step(np.full((batch, 6), 1.0))
    before = plant.ground_truth()
    steps = plant.steps
    tau = np.zeros((batch, 6))
    tau[-1, 2] = np.nan
    with pytest.raises(NonFiniteError, match=rf"tau: non-finite torques in batch rows \[{batch - 1}\]"):
        plant.step(tau)
    after = plant.ground_truth()
    assert plant.steps == steps
    torch.testing.assert_close(after.q, before.q, rtol=0, atol=0)
    torch.testing.assert_close(after.qd, before.qd, rtol=0, atol=0)
    with pytest.raises(NonFiniteError):
        plant.step(torch.full((batch, 6), math.inf, dtype=torch.float64))
    plant.step(np.zeros((batch, 6)))  # still usable
    assert plant.steps == steps + 1


# --- state, ground truth and input checks --------------------------------------------------------------
def test_ground_truth_and_pose_are_separate_from_the_measurement(home_q):
    plant = Plant(1, dtype=torch.float32)
    q = plant.measure()
    assert q.shape == (1, 6) and q.dtype == torch.float32
    truth = plant.ground_truth()
    assert set(truth._fields) == {"q", "qd", "qdd"} and truth.q.dtype == torch.float32
    p, R = plant.ee_pose_ground_truth()
    np.testing.assert_allclose(p[0].numpy(), [0.5963, -0.15005, 0.6575], atol=1e-3)
    np.testing.assert_allclose(R[0, :, 2].numpy(), [0, 0, -1], atol=1e-6)


@pytest.mark.parametrize("name", ["puma560", "panda"])
def test_true_tool_pose_equals_forward_kinematics(name):
    robot = load_robot(name)
    plant = Plant(2, robot)
    q = np.stack([robot.keyframe("home"), robot.keyframe("home") + 0.1])
    plant.set_state(q=q)
    p, R = plant.ee_pose_ground_truth(as_numpy=True)
    pk, Rk = Kinematics(robot).forward_kinematics(q)
    np.testing.assert_allclose(p, pk.numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(R, Rk.numpy(), rtol=0, atol=1e-12)
    p_out, R_out = np.zeros((2, 3)), np.zeros((2, 3, 3))
    plant.ee_pose_into(p_out, R_out)
    np.testing.assert_array_equal(p_out, p)
    np.testing.assert_array_equal(R_out, R)


def test_reset_puts_every_robot_at_rest(home_q):
    plant = Plant(2)
    for _ in range(20):
        plant.step(np.full((2, 6), 3.0))
    q0 = home_q + 0.05
    meas = plant.reset(q0)
    assert plant.steps == 0 and plant.time == 0.0 and meas.shape == (2, 6)
    truth = plant.ground_truth()
    torch.testing.assert_close(truth.q, q0.expand(2, 6), rtol=0, atol=0)
    assert float(truth.qd.abs().max()) == 0.0
    plant.reset()
    torch.testing.assert_close(plant.ground_truth().q, home_q.expand(2, 6), rtol=0, atol=0)


def test_panda_plant_shapes():
    plant = Plant(2, "panda")
    assert plant.measure().shape == (2, 7) and plant.torque_limit.shape == (7,)
    q = plant.step(np.zeros((2, 7)))
    assert q.shape == (2, 7) and plant.ground_truth().qdd.shape == (2, 7)
    with pytest.raises(ShapeError, match=r"\(2, 7\)"):
        plant.step(np.zeros((2, 6)))


def test_bad_inputs_raise_typed_errors():
    plant = Plant(2)
    with pytest.raises(NonFiniteError, match="tau"):
        plant.step(np.full((2, 6), np.nan))
    with pytest.raises(ShapeError, match=r"\(2, 6\)"):
        plant.step(np.zeros((3, 6)))
    with pytest.raises(ConfigError, match="control_period"):
        Plant(1, control_period=0.0007, timestep=0.0005)  # a step the user chose must divide the period
    with pytest.raises(ConfigError, match="payload_mass"):
        Plant(1, payload_mass=-1.0)
    with pytest.raises(ConfigError, match="payload_offset"):
        Plant(1, payload_offset=(0.0, 0.1))
    with pytest.raises(ConfigError, match="noise_std"):
        Plant(1, noise_std=[1e-3, 1e-3])
    with pytest.raises(ConfigError, match="seed"):
        Plant(1, seed=-1)
    with pytest.raises(ConfigError, match="friction_backend"):
        Plant(1, friction_backend="fortran")
    with pytest.raises(ConfigError, match="joint limits"):
        plant.reset(np.full(6, 10.0))
    with pytest.raises(ConfigError, match="batch 3"):
        plant.reset(np.zeros((3, 6)))
