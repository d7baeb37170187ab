"""The simulated plant: B independent arms in MuJoCo. The only module that steps MuJoCo.

What a controller sees is what an encoder-only robot gives: **joint positions only**, quantised
to the encoder resolution of the robot description (about 1e-4 rad on the PUMA's joint 1), with
optional Gaussian noise added before quantisation. True joint velocities, accelerations and the
true end-effector pose are available through :meth:`Plant.ground_truth` and
:meth:`Plant.ee_pose_ground_truth`, for logging and tests; controllers never receive them.

One :meth:`Plant.step` holds the commanded joint torques for one control period (default 1 ms),
split into physics substeps (the model's timestep, 0.5 ms for the embedded robots). Commands
beyond the torque limits are clamped and reported (:attr:`Plant.saturated`). Friction follows
eq. (6): the viscous part is the joint damping (integrated implicitly by MuJoCo); the asymmetric
Coulomb, stiction and Stribeck terms are computed from the velocity at the start of each substep
and applied as joint forces. Because an explicit step cannot integrate the jump of ``sgn(q̇)``,
the plant uses ``clip(q̇ / v_s, −1, 1)`` in place of ``sgn(q̇)`` with ``v_s = friction_smoothing``
(default 0.01 rad/s): exactly eq. (6) for ``|q̇| ≥ v_s``, a ramp through zero below it. Those
forces are computed inside ``mj_step`` by a small C passive-force callback
(``csrc/plant.c``, compiled once and cached); where no C compiler is available the plant
computes the same formula in numpy between substeps (``friction_backend``).

The MuJoCo model is the robot's own file recompiled with ``mujoco.MjSpec``: its actuators are
replaced by one torque motor per joint (the description's torque limits), contacts are disabled
(free motion), and an optional payload — a solid sphere at the tool, unknown to the controllers —
can be picked up mid-run (``payload_at``).
"""

from __future__ import annotations

import ctypes
import functools
import logging
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, NamedTuple

import mujoco
import numpy as np
import torch
from mujoco.batch import Batch
from numpy.typing import ArrayLike

from torch_nnosc._checks import (
    TensorLike,
    as_batch,
    check_bool,
    check_device,
    check_dtype,
    check_memory,
    finite_number,
    positive_int,
)
from torch_nnosc.errors import ConfigError, NativeLibraryError, NonFiniteError
from torch_nnosc.model.friction import friction_torque
from torch_nnosc.model.mujoco_log import route_mujoco_warnings
from torch_nnosc.model.robot import RobotDescription, compile_model, load_robot, model_spec
from torch_nnosc.sim import _native as _native_helpers

__all__ = ["Plant", "GroundTruth", "friction_callback_available", "friction_helper_status"]

log = logging.getLogger(__name__)
_STAGE_VEL = int(mujoco.mjtStage.mjSTAGE_VEL)
_PAYLOAD_RADIUS = 0.03  # [m] the payload is a solid sphere: inertia 2/5 m r²
_MAX_BATCH = 1 << 20
_BYTES_PER_SIMULATION = 256 << 10  # resident memory of one MjData (~180 KiB on the PUMA 560), rounded up
_MAX_SUBSTEPS = 10_000  # physics steps per control period


class GroundTruth(NamedTuple):
    """The simulator's true joint state, ``(B, n)`` each. For logging and tests only."""

    q: torch.Tensor  # [rad]
    qd: torch.Tensor  # [rad/s]
    qdd: torch.Tensor  # [rad/s²], acceleration of the last physics substep


# --- the C helpers (csrc/plant.c) ----------------------------------------------------------------
_NATIVE: ctypes.CDLL | None | Literal[False] = None  # None: not tried yet; False: unavailable
_PREVIOUS_CALLBACK: object = None  # a C callback that ours calls after its own work
# MuJoCo's shared library inside the mujoco package, as its wheels ship it (Linux, macOS, Windows)
_LIBMUJOCO_PATTERNS = ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll")


def _native() -> ctypes.CDLL | None:
    """The compiled helpers, built on first use (``TORCH_NNOSC_FRICTION=numpy`` turns them off)."""
    global _NATIVE
    if _NATIVE is None:
        lib = None
        if os.environ.get("TORCH_NNOSC_FRICTION", "") != "numpy":
            lib = _native_helpers.load("plant", [Path(mujoco.__file__).parent / "include"], mujoco.__version__)
        _NATIVE = lib or False
        if _NATIVE:
            _NATIVE.nnosc_plant_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
            _NATIVE.nnosc_plant_step.restype = ctypes.c_int
    return _NATIVE or None


@functools.lru_cache(maxsize=1)
def _libmujoco() -> ctypes.CDLL:
    """MuJoCo's C library, the one the ``mujoco`` package loaded (for ``mjcb_passive``, ``mj_step1/2``)."""
    root = Path(mujoco.__file__).parent
    for pattern in _LIBMUJOCO_PATTERNS:
        for path in sorted(root.glob(pattern)):
            try:
                return ctypes.CDLL(str(path))
            except OSError as exc:
                raise NativeLibraryError(f"MuJoCo's library {path} does not load: {exc}") from None
    raise NativeLibraryError(f"MuJoCo's shared library is not in {root} (looked for {', '.join(_LIBMUJOCO_PATTERNS)})")


def friction_callback_available() -> bool:
    """Install the compiled eq. (6) passive-force callback (``mujoco.set_mjcb_passive``); ``False`` if it
    cannot be built, or if a Python function is installed as MuJoCo's callback (the bindings keep one
    callback object: ours would replace it, and a chained call to it would fail). A C callback
    installed before it (a ctypes function pointer) is chained, not replaced."""
    lib = _native()
    if lib is None:
        return False
    current = mujoco.get_mjcb_passive()
    if current is lib.nnosc_friction_passive:
        return True
    if current is not None and not (hasattr(current, "argtypes") and hasattr(current, "restype")):  # not ctypes
        log.warning("MuJoCo's passive-force callback is a Python function: the plant computes friction in numpy")
        return False
    try:
        previous = ctypes.c_void_p.in_dll(_libmujoco(), "mjcb_passive").value
    except NativeLibraryError as exc:
        log.warning("%s: the plant computes friction in numpy", exc)
        return False
    global _PREVIOUS_CALLBACK
    _PREVIOUS_CALLBACK = current  # the bindings drop it once ours is set: kept alive for the chained call
    lib.nnosc_set_previous(ctypes.c_void_p(previous))
    mujoco.set_mjcb_passive(lib.nnosc_friction_passive)
    return True


def _keep_friction_callback() -> None:
    """Before a C-friction step: our callback still installed, chained again behind a C callback that
    replaced it; a Python one that replaced it is refused (the arm would have no friction)."""
    lib = _native()
    if lib is None or mujoco.get_mjcb_passive() is lib.nnosc_friction_passive:
        return
    log.warning("MuJoCo's passive-force callback was replaced; the plant's friction callback is chained again")
    if not friction_callback_available():
        raise NativeLibraryError(
            "MuJoCo's passive-force callback was replaced by a Python function: this plant's friction "
            "callback cannot run beside it (build the plant with friction_backend='numpy')"
        )


def friction_helper_status() -> tuple[bool, str]:
    """``(available, why not)`` of the C friction helper in this process (builds it on first use)."""
    if os.environ.get("TORCH_NNOSC_FRICTION", "") == "numpy":
        return False, "off (TORCH_NNOSC_FRICTION=numpy): friction in numpy"
    if _native() is None:
        why = _native_helpers.why_unavailable("plant") or "it did not build"
        return False, f"{why}; friction in numpy (slower)"
    try:
        _libmujoco()
    except NativeLibraryError as exc:
        return False, f"{exc}; friction in numpy (slower)"
    return True, ""


class _CPlantStruct(ctypes.Structure):
    _fields_ = [
        ("m", ctypes.c_void_p),
        ("d", ctypes.c_void_p),
        ("step1", ctypes.c_void_p),
        ("step2", ctypes.c_void_p),
        ("nsub", ctypes.c_int),
        ("quantize", ctypes.c_int),
        ("limit", ctypes.c_void_p),
        ("resolution", ctypes.c_void_p),
        ("tau_copy", ctypes.c_void_p),
        ("q_out", ctypes.c_void_p),
    ]


# --- the MuJoCo engines: one MjData for B = 1 (cheapest from Python), mujoco.batch for B > 1 ------
class _Single:
    """One simulation on one ``MjData``, stepped with ``mj_step2`` + ``mj_step1`` per substep so that
    position- and velocity-dependent fields are current after a step (as ``Batch`` with mjSTAGE_VEL)."""

    def __init__(self, model: mujoco.MjModel):
        self.model, self.data = model, mujoco.MjData(model)
        d = self.data
        self.qpos, self.qvel, self.ctrl = d.qpos[None], d.qvel[None], d.ctrl[None]
        self.qfrc_applied, self.qacc, self.qfrc_damper = d.qfrc_applied[None], d.qacc[None], d.qfrc_damper[None]
        self.site_xpos, self.site_xmat = d.site_xpos[None], d.site_xmat[None]
        w = mujoco.mjtWarning
        self.bad = d.warning.number[int(w.mjWARN_BADQPOS) : int(w.mjWARN_BADQACC) + 1][None]

    def reset(self) -> None:
        mujoco.mj_resetData(self.model, self.data)

    def forward(self) -> None:
        mujoco.mj_step1(self.model, self.data)

    def step(self, nstep: int) -> None:
        m, d = self.model, self.data
        for _ in range(nstep):
            mujoco.mj_step2(m, d)
            mujoco.mj_step1(m, d)

    def set_body_inertia(self, body: int, mass: float, inertia: float) -> None:
        self.model.body_mass[body] = mass
        self.model.body_inertia[body] = inertia
        saved = self.qpos.copy(), self.qvel.copy(), self.data.time
        mujoco.mj_setConst(self.model, self.data)  # it evaluates the model at qpos0 in this data: restore
        self.qpos[:], self.qvel[:], self.data.time = saved
        mujoco.mj_step1(self.model, self.data)


class _Batched:
    """B simulations with ``mujoco.batch`` (persistent MjData, ``nthread`` threads)."""

    def __init__(self, model: mujoco.MjModel, nsim: int, nthread: int):
        self.batch = Batch(model, nsim=nsim, nthread=nthread, persistent=True)
        b = self.batch
        self.qpos, self.qvel, self.ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self.qfrc_applied, self.qacc, self.qfrc_damper = b.bind("qfrc_applied"), b.bind("qacc"), b.bind("qfrc_damper")
        self.site_xpos, self.site_xmat = b.bind("site_xpos"), b.bind("site_xmat")
        w = mujoco.mjtWarning
        self.bad = b.warning[:, int(w.mjWARN_BADQPOS) : int(w.mjWARN_BADQACC) + 1, 1]

    def reset(self) -> None:
        self.batch.reset(stage=int(mujoco.mjtStage.mjSTAGE_NONE))

    def forward(self) -> None:
        self.batch.forward(stage=_STAGE_VEL)

    def step(self, nstep: int) -> None:
        self.batch.step(nstep=nstep, stage=_STAGE_VEL)

    def set_body_inertia(self, body: int, mass: float, inertia: float) -> None:
        self.batch.expand("body_mass")[:, body] = mass
        self.batch.expand("body_inertia")[:, body] = inertia
        saved = self.qpos.copy(), self.qvel.copy()
        self.batch.set_const()  # as mj_setConst, it may evaluate the model at qpos0: restore the state
        self.qpos[:], self.qvel[:] = saved
        self.forward()


_SAID_TIMESTEP: set[tuple[str, float, float]] = set()


def _dividing_timestep(model_step: float, control_period: float, path: os.PathLike) -> float | None:
    """``None`` when the model's physics step divides the control period; else the largest step below
    it that does (``control_period / k``), said in one log line: a Menagerie file's 2 ms step and a
    1 kHz loop would otherwise be refused."""
    n_sub = control_period / model_step
    if abs(n_sub - round(n_sub)) <= 1e-9 and round(n_sub) >= 1:
        return None
    k = max(1, math.ceil(n_sub - 1e-9))
    step = control_period / k
    said = (str(path), model_step, control_period)
    if said in _SAID_TIMESTEP:  # once per process: a tuner builds a plant per batch
        return step
    _SAID_TIMESTEP.add(said)
    log.info(
        "%s: its physics timestep %g s does not divide the control period %g s; the plant steps at %g s "
        "(%d per period; set plant.timestep to choose)",
        Path(path).name,
        model_step,
        control_period,
        step,
        k,
    )
    return step


# --- the plant -------------------------------------------------------------------------------------
class Plant:
    """B simulated arms stepped together.

    Args:
        batch_size: number of independent robots ``B``.
        robot: a :class:`~torch_nnosc.model.robot.RobotDescription`, an embedded robot's name or a model
            path; default the PUMA 560.
        control_period: seconds per :meth:`step` (an integer multiple of the physics step).
        timestep: physics step [s]; default the model's, or, where that does not divide
            ``control_period``, the largest ``control_period / k`` below it (said in one log line).
        friction: apply the friction of eq. (6): viscous (the joint damping) and the
            Coulomb/stiction/Stribeck joint forces. ``False`` gives a frictionless arm.
        friction_smoothing: ``v_s [rad/s]`` of the ``sgn`` ramp (0 for an exact ``sgn``, which
            chatters around zero velocity).
        quantize: quantise the measured joint positions to the encoder resolution.
        noise_std: standard deviation ``[rad]`` of Gaussian measurement noise (per joint or scalar).
        payload_mass: ``[kg]`` point-like mass at the tool, unknown to the controllers.
        payload_at: ``[s]`` time of each run at which the payload is picked up (0: from the start).
        payload_offset: ``(3,) [m]`` its position in the tool frame.
        gravity_compensated: the arm adds its own gravity torque ``g(q)`` to every command, as a
            Franka does (MuJoCo's body ``gravcomp``; not for the payload, which a robot does not
            know of); default the robot's ``gravity_compensated`` fact.
        seed: seed of the measurement-noise generator.
        nthread: MuJoCo batch threads (0: all CPUs; default: 1 for B < 64, else all).
        friction_backend: ``"auto"`` (the C callback where it builds), ``"c"`` or ``"numpy"``.
        dtype, device: of the tensors returned.
    """

    def __init__(
        self,
        batch_size: int = 1,
        robot: RobotDescription | str | os.PathLike | None = None,
        *,
        control_period: float = 1e-3,
        timestep: float | None = None,
        friction: bool = True,
        friction_smoothing: float = 0.01,
        quantize: bool = True,
        noise_std: float | np.ndarray = 0.0,
        payload_mass: float = 0.0,
        payload_at: float = 0.0,
        payload_offset: ArrayLike = (0.0, 0.0, 0.05),
        gravity_compensated: bool | None = None,
        seed: int | None = 0,
        nthread: int | None = None,
        friction_backend: str = "auto",
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
    ):
        route_mujoco_warnings()  # MuJoCo's warnings to logging, not MUJOCO_LOG.TXT in the current folder
        self.batch_size = positive_int(batch_size, "batch_size", maximum=_MAX_BATCH)
        check_memory(self.batch_size * _BYTES_PER_SIMULATION, f"a plant of {self.batch_size} simulations")
        self.robot: RobotDescription = (
            robot if isinstance(robot, RobotDescription) else load_robot("puma560" if robot is None else robot)
        )
        self.payload_mass = finite_number(payload_mass, "payload_mass", allow_zero=True)
        self.payload_at = finite_number(payload_at, "payload_at", allow_zero=True)
        self.friction_smoothing = finite_number(friction_smoothing, "friction_smoothing", allow_zero=True)
        control_period = finite_number(control_period, "control_period")
        if timestep is not None:
            timestep = finite_number(timestep, "timestep")
        offset = np.asarray(payload_offset, dtype=np.float64)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ConfigError(f"payload_offset must be three finite numbers [m], got {payload_offset!r}")
        noise = np.asarray(noise_std, dtype=np.float64)
        if noise.ndim > 1 or (noise.ndim == 1 and noise.shape != (self.robot.n_dof,)):
            raise ConfigError(f"noise_std must be one value or {self.robot.n_dof}, got {noise_std!r}")
        if not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ConfigError(f"noise_std must be finite and >= 0 rad, got {noise_std!r}")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
            raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
        if friction_backend not in ("auto", "c", "numpy"):
            raise ConfigError(f"friction_backend must be 'auto', 'c' or 'numpy', got {friction_backend!r}")

        self.friction = check_bool(friction, "friction")
        self.gravity_compensated = (
            self.robot.gravity_compensated
            if gravity_compensated is None
            else check_bool(gravity_compensated, "gravity_compensated")
        )
        use_c = friction_backend != "numpy" and self.friction and friction_callback_available()
        if friction_backend == "c" and self.friction and not use_c:
            raise ConfigError("friction_backend 'c': the C friction callback could not be built here")
        self.friction_backend = "c" if use_c else "numpy"
        if timestep is None:
            timestep = _dividing_timestep(self.robot.timestep, control_period, self.robot.path)
        self.model = self._compile(timestep, offset, use_c)
        n_sub = control_period / self.model.opt.timestep
        if abs(n_sub - round(n_sub)) > 1e-9 or round(n_sub) < 1:
            raise ConfigError(
                f"control_period {control_period!r} s must be a positive multiple of the "
                f"physics timestep {self.model.opt.timestep} s (set plant.timestep)"
            )
        if round(n_sub) > _MAX_SUBSTEPS:
            raise ConfigError(
                f"control_period {control_period!r} s is {n_sub:.3g} physics steps of {self.model.opt.timestep} s, "
                f"at most {_MAX_SUBSTEPS} (set plant.timestep)"
            )
        self.substeps = int(round(n_sub))
        self.control_period = float(control_period)
        self.quantize = check_bool(quantize, "quantize")
        self.noise_std = np.broadcast_to(noise, (self.robot.n_dof,)).copy()
        self._noisy = bool(np.any(self.noise_std > 0))
        self.dtype, self.device = check_dtype(dtype), check_device(device)
        self.resolution = self.robot.encoder_resolution.copy()
        self.torque_limit = self.robot.torque_limit.copy()
        self._rng = np.random.default_rng(seed)
        if nthread is None:
            nthread = 1 if self.batch_size < 64 else 0
        nthread = positive_int(nthread, "nthread", minimum=0, maximum=4096)
        self._sim = _Single(self.model) if self.batch_size == 1 else _Batched(self.model, self.batch_size, nthread)
        sim = self._sim
        self._qpos, self._qvel, self._ctrl, self._qfrc = sim.qpos, sim.qvel, sim.ctrl, sim.qfrc_applied
        self._qacc, self._site_xpos, self._site_xmat = sim.qacc, sim.site_xpos, sim.site_xmat
        self._bad_state = sim.bad  # MuJoCo's counters of bad qpos / qvel / qacc (it resets such a simulation)
        self._ee_site = self.model.site(self.robot.ee_site).id
        r = self.robot
        self._friction_params = (np.zeros(r.n_dof), r.coulomb_pos, r.coulomb_neg, r.stiction, r.stribeck_decay)
        self._payload_body = self.model.body("nnosc_payload").id if self.payload_mass > 0 else None
        self._payload_on = self.payload_mass > 0  # compiled with the mass: reset() takes it off until payload_at
        self._tau = np.zeros((self.batch_size, r.n_dof))
        self._shape = torch.Size((self.batch_size, r.n_dof))
        self._lower = -self.torque_limit
        self._cstep = self._native_step() if (self.friction_backend == "c" or not self.friction) else None
        self.steps = 0
        self.reset()

    # --- model -----------------------------------------------------------------------------
    def _compile(self, timestep: float | None, payload_offset: np.ndarray, c_friction: bool) -> mujoco.MjModel:
        r = self.robot
        spec = model_spec(r.path, r.ee_site if r.path.suffix.lower() == ".urdf" else None)
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        if timestep is not None:
            spec.option.timestep = timestep
        for actuator in list(spec.actuators):
            spec.delete(actuator)
        for joint, limit in zip(r.joint_names, r.torque_limit, strict=False):
            spec.add_actuator(
                name=f"nnosc_motor_{joint}",
                target=joint,
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
                gear=[1, 0, 0, 0, 0, 0],
                ctrllimited=True,
                ctrlrange=[-float(limit), float(limit)],
            )
        if self.gravity_compensated:  # before the payload is added: the robot does not know of it
            for body in spec.bodies:
                body.gravcomp = 1.0
        if not self.friction:  # also MuJoCo's own dry friction (frictionloss), which a model may carry
            for joint in spec.joints:
                joint.damping = np.zeros_like(np.asarray(joint.damping, dtype=np.float64))
                joint.frictionloss = 0.0
        if c_friction:
            data = np.concatenate(
                [[self.friction_smoothing], r.coulomb_pos, r.coulomb_neg, r.stiction, r.stribeck_decay]
            )
            spec.add_numeric(name="nnosc_friction", data=data.tolist())
        if self.payload_mass > 0:
            # the payload sits at payload_offset in the tool (site) frame; the site's frame in its
            # body comes from the compiled model (the spec may give euler/axisangle or an
            # unnormalised quat, resolved only by the compiler)
            plain = compile_model(spec, r.path)
            sid = plain.site(r.ee_site).id
            R = np.zeros(9)
            mujoco.mju_quat2Mat(R, plain.site_quat[sid])
            pos = plain.site_pos[sid] + R.reshape(3, 3) @ payload_offset
            tool = spec.body(plain.body(int(plain.site_bodyid[sid])).name)
            body = tool.add_body(name="nnosc_payload", pos=pos.tolist())
            body.ipos = [0.0, 0.0, 0.0]  # the mass at the body's origin (unset, MuJoCo would offset it again)
            body.mass = self.payload_mass
            body.inertia = [0.4 * self.payload_mass * _PAYLOAD_RADIUS**2] * 3
            body.explicitinertial = True
        return compile_model(spec, r.path)

    def _native_step(self):
        """The C control-period step for a single simulation of float64 readings on the CPU, or None."""
        lib = _native()
        if (
            lib is None
            or not isinstance(self._sim, _Single)
            or self.dtype != torch.float64
            or self.device.type != "cpu"
        ):
            return None
        try:
            mj = _libmujoco()
        except NativeLibraryError as exc:
            log.warning("%s: the plant steps through the mujoco package (slower)", exc)
            return None
        self._q_out = np.zeros((1, self.robot.n_dof))
        self._keep = (self.torque_limit, self.resolution)  # the struct points into these arrays
        self._cstruct = _CPlantStruct(
            m=self.model._address,
            d=self._sim.data._address,
            step1=ctypes.cast(mj.mj_step1, ctypes.c_void_p).value,
            step2=ctypes.cast(mj.mj_step2, ctypes.c_void_p).value,
            nsub=self.substeps,
            quantize=int(self.quantize),
            limit=self.torque_limit.ctypes.data,
            resolution=self.resolution.ctypes.data,
            tau_copy=self._tau.ctypes.data,
            q_out=self._q_out.ctypes.data,
        )
        self._cstruct_ptr = ctypes.addressof(self._cstruct)
        return lib.nnosc_plant_step

    def _set_payload(self, on: bool) -> None:
        if self._payload_body is None or on == self._payload_on:
            return
        m = self.payload_mass if on else 0.0
        self._sim.set_body_inertia(self._payload_body, m, 0.4 * m * _PAYLOAD_RADIUS**2)
        self._payload_on = on

    # --- state -----------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Seconds since the last :meth:`reset` [s]."""
        return self.steps * self.control_period

    def reset(self, q0: TensorLike | None = None) -> torch.Tensor:
        """Put every robot at rest at ``q0 (B, n) or (n,) [rad]`` (default: the ``home`` keyframe).

        Returns the first measurement ``(B, n)``.
        """
        if q0 is None:
            q0 = self.robot.keyframe("home")
        q0 = as_batch(q0, "q0", self.robot.n_dof, dtype=torch.float64, device=torch.device("cpu")).numpy()
        if q0.shape[0] == 1:
            q0 = np.repeat(q0, self.batch_size, axis=0)
        if q0.shape[0] != self.batch_size:
            raise ConfigError(f"q0 has batch {q0.shape[0]}, the plant holds {self.batch_size} robots")
        lo, hi = self.robot.joint_limits.T
        if np.any(q0 < lo) or np.any(q0 > hi):
            raise ConfigError("q0 is outside the joint limits")
        self._sim.reset()
        self._set_payload(self.payload_at <= 0.0)
        self._qpos[:] = q0
        self._qvel[:] = 0.0
        self._ctrl[:] = 0.0
        self._qfrc[:] = 0.0
        self._sim.forward()
        self.steps = 0
        self._tau[:] = 0.0
        self._bad_state[...] = 0
        return self.measure()

    def measure(self) -> torch.Tensor:
        """Encoder reading ``(B, n) [rad]``: true angle plus noise, quantised to the resolution."""
        q = self._qpos.copy()
        if self._noisy:
            q += self._rng.standard_normal(q.shape) * self.noise_std
        if self.quantize:
            np.divide(q, self.resolution, out=q)
            np.rint(q, out=q)  # = np.round: half to even
            np.multiply(q, self.resolution, out=q)
        out = torch.from_numpy(q)
        return (
            out
            if (self.dtype == torch.float64 and self.device.type == "cpu")
            else out.to(device=self.device, dtype=self.dtype)
        )

    def step(self, tau: TensorLike) -> torch.Tensor:
        """Apply joint torques ``tau (B, n) [N m]`` for one control period; return the new reading.

        Raises :class:`NonFiniteError` (without stepping) if ``tau`` holds NaN/Inf, and after a
        step in which MuJoCo found a diverged state (it resets such a simulation and warns).
        """
        if (
            type(tau) is torch.Tensor
            and tau.dtype is torch.float64
            and tau.is_cpu
            and tau.is_contiguous()
            and tau.shape == self._shape
        ):
            ptr = tau.data_ptr()  # the fast path of a control loop: no conversion, no copy
        else:
            if not (
                isinstance(tau, np.ndarray)
                and tau.dtype == np.float64
                and tau.shape == self._ctrl.shape
                and tau.flags.c_contiguous
            ):
                tau = np.ascontiguousarray(
                    as_batch(
                        tau,
                        "tau",
                        self.robot.n_dof,
                        dtype=torch.float64,
                        device=torch.device("cpu"),
                        batch=self.batch_size,
                        finite=False,
                    ).numpy()
                )
            tau = torch.from_numpy(tau)
            ptr = tau.data_ptr()
        if self._payload_body is not None and not self._payload_on and self.time + 1e-12 >= self.payload_at:
            self._set_payload(True)
        if self.friction_backend == "c" and self.friction:
            _keep_friction_callback()  # someone may have set another mjcb_passive since
        if self._cstep is not None:
            rc = self._cstep(self._cstruct_ptr, ptr)
            if rc == 1:
                self._raise_non_finite(tau.numpy())
        else:
            tau = tau.numpy()
            if not math.isfinite(tau.sum()):
                self._raise_non_finite(tau)
            ctrl = self._ctrl
            np.copyto(self._tau, tau)
            np.minimum(np.maximum(tau, self._lower, out=ctrl), self.torque_limit, out=ctrl)
            if self.friction_backend == "c" or not self.friction:
                self._sim.step(self.substeps)
            else:
                for _ in range(self.substeps):
                    self._qfrc[:] = -friction_torque(
                        self._qvel, *self._friction_params, smoothing_velocity=self.friction_smoothing
                    )
                    self._sim.step(1)
            rc = 2 if np.count_nonzero(self._bad_state) else 0
        self.steps += 1
        if rc == 2:
            rows = np.flatnonzero(self._bad_state.any(axis=1)).tolist()
            self._bad_state[...] = 0
            exc = NonFiniteError(f"the simulation diverged (MuJoCo found NaN, Inf or huge values) in batch rows {rows}")
            exc.rows = rows
            raise exc
        if self._cstep is not None and not self._noisy:
            return torch.from_numpy(self._q_out.copy())
        return self.measure()

    @staticmethod
    def _raise_non_finite(tau: np.ndarray) -> None:
        rows = np.flatnonzero(~np.isfinite(tau).all(axis=1)).tolist()
        exc = NonFiniteError(f"tau: non-finite torques in batch rows {rows[:8]}")
        exc.rows = rows
        raise exc

    @property
    def saturated(self) -> np.ndarray:
        """``(B, n)`` bool: the joints whose command of the last step exceeded the torque limit."""
        return np.abs(self._tau) > self.torque_limit

    @property
    def commanded_torque(self) -> np.ndarray:
        """``(B, n) [N m]`` the torques of the last step before saturation (a copy)."""
        return self._tau.copy()

    @property
    def applied_torque(self) -> np.ndarray:
        """``(B, n) [N m]`` the torques of the last step after saturation (a copy)."""
        return self._ctrl.copy()

    # --- ground truth (never for controllers) -----------------------------------------------
    @property
    def joint_positions(self) -> np.ndarray:
        """True joint angles ``(B, n) [rad]`` (a copy; for recording, never for control)."""
        return self._qpos.copy()

    def joint_positions_into(self, out: np.ndarray) -> None:
        """Copy the true joint angles into a preallocated ``(B, n)`` array (recording)."""
        out[...] = self._qpos

    def commanded_torque_into(self, out: np.ndarray) -> None:
        """Copy the last step's commanded torques (before saturation) into a ``(B, n)`` array."""
        out[...] = self._tau

    def applied_torque_into(self, out: np.ndarray) -> None:
        """Copy the last step's applied torques (after saturation) into a ``(B, n)`` array."""
        out[...] = self._ctrl

    def _tensor(self, a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.array(a)).to(dtype=self.dtype, device=self.device)

    def ground_truth(self) -> GroundTruth:
        """True ``q``, ``q̇`` and last-substep ``q̈`` ``(B, n)``. For logging and tests only."""
        return GroundTruth(self._tensor(self._qpos), self._tensor(self._qvel), self._tensor(self._qacc))

    def ee_pose_ground_truth(self, as_numpy: bool = False):
        """True tool position ``(B, 3) [m]`` and rotation ``(B, 3, 3)`` from MuJoCo's site
        (numpy copies with ``as_numpy=True``)."""
        p = self._site_xpos[:, self._ee_site].copy()
        R = self._site_xmat[:, self._ee_site].reshape(-1, 3, 3).copy()
        if as_numpy:
            return p, R
        return self._tensor(p), self._tensor(R)

    def ee_pose_into(self, p_out: np.ndarray, R_out: np.ndarray) -> None:
        """Copy the true tool pose into preallocated ``(B, 3)`` and ``(B, 3, 3)`` arrays (recording)."""
        p_out[...] = self._site_xpos[:, self._ee_site]
        R_out[...] = self._site_xmat[:, self._ee_site].reshape(-1, 3, 3)

    def applied_friction(self) -> torch.Tensor:
        """Friction torque ``τ_fric (B, n) [N m]`` at the current velocity, as eq. (6) gives it:
        the joint damping plus the Coulomb/stiction/Stribeck terms (what the plant applies)."""
        out = self.robot.viscous * self._qvel if self.friction else np.zeros_like(self._qvel)
        if self.friction:
            out = out + friction_torque(self._qvel, *self._friction_params, smoothing_velocity=self.friction_smoothing)
        return self._tensor(out)

    def set_state(self, q: TensorLike | None = None, qd: TensorLike | None = None) -> None:
        """Overwrite the true joint state ``(B, n)`` (scenario set-up and tests, not control)."""
        n, cpu = self.robot.n_dof, torch.device("cpu")
        if q is not None:
            self._qpos[:] = as_batch(q, "q", n, dtype=torch.float64, device=cpu).numpy()
        if qd is not None:
            self._qvel[:] = as_batch(qd, "qd", n, dtype=torch.float64, device=cpu).numpy()
        self._sim.forward()

    # --- run state (exact resume) --------------------------------------------------------------
    def rng_state(self) -> dict:
        """The measurement-noise generator's state, as plain data (for checkpoints)."""
        return _plain_state(self._rng.bit_generator.state)

    def set_rng_state(self, state: dict) -> None:
        try:
            self._rng.bit_generator.state = _restore_state(state)
        except (TypeError, ValueError, KeyError) as exc:
            raise ConfigError(f"invalid noise generator state ({exc})") from None


def _plain_state(state: Mapping[str, Any]) -> dict[str, Any]:
    # 128-bit PCG64 integers are stored as strings: checkpoints hold plain, portable data
    return {
        k: (_plain_state(v) if isinstance(v, dict) else (str(v) if isinstance(v, int) else v)) for k, v in state.items()
    }


def _restore_state(state: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in state.items():
        if isinstance(v, dict):
            out[k] = _restore_state(v)
        elif isinstance(v, str) and v.lstrip("-").isdigit():
            out[k] = int(v)
        else:
            out[k] = v
    return out
