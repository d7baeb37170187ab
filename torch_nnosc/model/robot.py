"""The robot description: any serial arm, read through MuJoCo's own compiler.

A model file (MJCF or URDF, embedded or the user's) is parsed and compiled by ``mujoco.MjSpec``,
so every MJCF feature MuJoCo supports — default classes, ``euler``/``axisangle``/``quat``,
``fullinertia``, ``<frame>``, includes — and URDF work without parsing code here. From the
compiled ``MjModel`` (at q = 0, with ``mj_kinematics``) this module extracts a
:class:`RobotDescription`: one :class:`Link` per hinge with the joint frame, axis, range,
armature, damping and the composite inertia of the moving body and every body rigidly fixed to
it. The pytorch-kinematics chain (:mod:`torch_nnosc.model.kinematics`), the batched RNEA
(:mod:`torch_nnosc.model.dynamics`) and the plant (:mod:`torch_nnosc.sim.plant`) are all built from it, so
simulation and control read the same numbers. This module compiles models; only
:mod:`torch_nnosc.sim.plant` steps them.

Frames. Link i's frame sits on joint i's axis (MuJoCo's ``jnt_pos`` in the body, so a joint
with an offset is placed exactly) with the body's orientation; the joint rotates that frame
about ``axis`` through its origin. ``pos``/``quat`` place it in link i−1's frame (the world for
i = 0, which folds in any fixed base bodies).

Robot facts MJCF has no field for come from ``<custom><numeric>`` elements of the model, or from
a sidecar ``<model stem>.nnosc.yaml`` beside it (for URDF), each with one value per joint:

=============================  ============================================  ===================
name                           meaning                                       default
=============================  ============================================  ===================
``coulomb_pos``                Coulomb level for q̇ > 0 [N m] (eq. 6)         0
``coulomb_neg``                Coulomb level for q̇ < 0 [N m], magnitude      0
``stiction``                   extra breakaway torque τ_sti [N m]            0
``stribeck_decay``             τ_dec [s²/rad²]                               0
``gear_ratio``                 G (informational; sets the encoder below)     1
``encoder_counts_per_motor_rev`` counts per motor revolution                 —
``encoder_resolution``         one encoder count at the joint [rad]          2π / 2²⁰
``gravity_compensated``        one value: 1 where the robot adds gravity     0
                               itself (a Franka), so a controller must not
=============================  ============================================  ===================

Viscous friction is the joint ``damping``; the rotor inertia is the joint ``armature``.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from torch_nnosc.choices import EmbeddedRobot, options
from torch_nnosc.errors import ModelFileError
from torch_nnosc.model.mujoco_log import route_mujoco_warnings
from torch_nnosc.model.sidecar import Sidecar, lock_joints, read_sidecar, set_joint_numbers, sidecar_path

__all__ = [
    "Link",
    "RobotDescription",
    "load_robot",
    "model_spec",
    "robot_path",
    "EMBEDDED_ROBOTS",
    "DEFAULT_ENCODER_RESOLUTION",
    "FACT_NAMES",
]

log = logging.getLogger(__name__)
EMBEDDED_ROBOTS: tuple[str, ...] = options(EmbeddedRobot)
DEFAULT_ENCODER_RESOLUTION = 2.0 * math.pi / 2**20  # [rad] a 20-bit absolute encoder at the joint
FACT_NAMES = (
    "coulomb_pos",
    "coulomb_neg",
    "stiction",
    "stribeck_decay",
    "gear_ratio",
    "encoder_counts_per_motor_rev",
    "encoder_resolution",
    "gravity_compensated",
)
_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_JOINT_TYPES = {
    int(mujoco.mjtJoint.mjJNT_FREE): "free",
    int(mujoco.mjtJoint.mjJNT_BALL): "ball",
    int(mujoco.mjtJoint.mjJNT_SLIDE): "slide",
    _HINGE: "hinge",
}
_EE_SITE_DEFAULTS = ("ee", "attachment_site")


@dataclass(frozen=True)
class Link:
    """One moving link of the serial chain, with the hinge that moves it (frames: module docstring)."""

    name: str  # the MuJoCo body driven by the joint
    joint: str
    pos: np.ndarray  # (3,) [m], joint frame origin in the previous link's frame (world for link 0)
    quat: np.ndarray  # (4,) unit quaternion (w, x, y, z), joint frame axes in the previous frame
    axis: np.ndarray  # (3,) unit hinge axis in the joint frame
    range: tuple[float, float]  # joint limits [rad] (±inf when the joint is not limited)
    armature: float  # rotor inertia reflected to the joint [kg m²]
    damping: float  # viscous friction [N m s/rad]
    mass: float  # [kg], the body and every body rigidly attached to it
    com: np.ndarray  # (3,) [m], centre of mass in the joint frame
    inertia: np.ndarray  # (3, 3) [kg m²], about the centre of mass, joint-frame axes
    frictionloss: float = 0.0  # MuJoCo's dry friction, solved as a constraint [N m] (0: none)


@dataclass(frozen=True)
class RobotDescription:
    """Everything torch_nnosc knows about a serial arm, read from its compiled model.

    Friction follows eq. (6) of the paper (joint side):
    ``τ_fric(q̇) = damping q̇ + [coulomb + stiction exp(−stribeck_decay q̇²)] sgn(q̇)`` with
    ``coulomb = coulomb_pos`` for ``q̇ > 0`` and ``coulomb_neg`` for ``q̇ < 0``.
    """

    name: str
    path: Path
    links: tuple[Link, ...]
    ee_site: str
    ee_pos: np.ndarray  # (3,) [m], end-effector site in the last link's frame
    ee_quat: np.ndarray  # (4,) site orientation (w, x, y, z) in the last link's frame
    gravity: np.ndarray  # (3,) [m/s²]
    timestep: float  # physics step [s]
    torque_limit: np.ndarray  # (n,) [N m]
    coulomb_pos: np.ndarray  # (n,) [N m]
    coulomb_neg: np.ndarray  # (n,) [N m], magnitude
    stiction: np.ndarray  # (n,) [N m]
    stribeck_decay: np.ndarray  # (n,) [s²/rad²]
    gear_ratio: np.ndarray  # (n,)
    encoder_resolution: np.ndarray  # (n,) [rad], one encoder count at the joint
    keyframes: dict[str, np.ndarray] = field(default_factory=dict)
    gravity_compensated: bool = False  # the robot adds g(q) to every command itself (a Franka does)
    fact_sources: dict[str, str] = field(default_factory=dict)  # fact -> "model", "sidecar" or "default"

    @property
    def n_dof(self) -> int:
        return len(self.links)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(link.joint for link in self.links)

    @property
    def joint_limits(self) -> np.ndarray:
        """(n, 2) [rad] lower and upper joint limits."""
        return np.array([link.range for link in self.links], dtype=np.float64)

    @property
    def armature(self) -> np.ndarray:
        return np.array([link.armature for link in self.links])

    @property
    def viscous(self) -> np.ndarray:
        """(n,) [N m s/rad] joint viscous friction (the joint damping)."""
        return np.array([link.damping for link in self.links])

    @property
    def frictionloss(self) -> np.ndarray:
        """(n,) [N m] MuJoCo's dry joint friction (``frictionloss``), which the plant simulates too."""
        return np.array([link.frictionloss for link in self.links])

    def friction_summary(self) -> str:
        """One line: the joint friction the plant applies from this description (``plant.friction``
        on): viscous damping, MuJoCo's frictionloss and the Coulomb/stiction levels of eq. (6)."""

        def values(a: np.ndarray) -> str:
            return f"{a[0]:.3g}" if np.all(a == a[0]) else "[" + ", ".join(f"{v:.3g}" for v in a) + "]"

        parts = [f"damping {values(self.viscous)} N m s/rad", f"frictionloss {values(self.frictionloss)} N m"]
        if np.any(self.coulomb_pos) or np.any(self.coulomb_neg) or np.any(self.stiction):
            parts.append(f"Coulomb {values(self.coulomb_pos)}/{values(self.coulomb_neg)} N m")
            parts.append(f"stiction {values(self.stiction)} N m")
        return ", ".join(parts)

    @property
    def is_redundant(self) -> bool:
        """More joints than the six task-space coordinates."""
        return self.n_dof > 6

    def keyframe(self, name: str) -> np.ndarray:
        """(n,) [rad] the joint angles of a named pose (``home``; the PUMA also has ``qz``, ``qr``, ...)."""
        try:
            return self.keyframes[name].copy()
        except KeyError:
            known = ", ".join(sorted(self.keyframes)) or "none"
            hint = (
                f"; give home: [...] (rad, one per joint) in {sidecar_path(self.path).name}" if name == "home" else ""
            )
            raise ModelFileError(f"{self.path}: no keyframe named {name!r} (known: {known}){hint}") from None


def _readonly(a: ArrayLike) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


def robot_path(model: str | os.PathLike) -> Path:
    """The file of an embedded robot (``puma560``, ``ur5e``, ``panda``) or a user's model path."""
    if not isinstance(model, (str, os.PathLike)):
        raise ModelFileError(
            f"model must be an embedded robot's name ({', '.join(EMBEDDED_ROBOTS)}) or a file path, "
            f"got {type(model).__name__}"
        )
    if str(model) in EMBEDDED_ROBOTS:
        return Path(str(resources.files("torch_nnosc.model") / "assets" / f"{model}.xml"))
    path = Path(model)
    if not path.is_file():
        raise ModelFileError(
            f"robot model not found: {model} (embedded robots: {', '.join(EMBEDDED_ROBOTS)}, "
            "or a path to an .xml (MJCF) or .urdf file)"
        )
    if path.suffix.lower() not in (".xml", ".mjcf", ".urdf"):
        raise ModelFileError(f"{path}: expected an MJCF (.xml) or URDF (.urdf) file")
    return path


def model_spec(model: str | os.PathLike, ee_site: str | None = None) -> mujoco.MjSpec:
    """A fresh ``MjSpec`` of the model, visual-only geometry discarded and missing meshes skipped
    where they carry no physics. Raises :class:`ModelFileError` with MuJoCo's own message.

    URDF has no sites: for a ``.urdf`` file a site is added at the origin of the link named
    ``ee_site`` (default: the last link of the tree), named like that link (default ``"ee"``).
    """
    path = robot_path(model)
    route_mujoco_warnings()  # MuJoCo's parser warns too (a NaN in the XML): to logging, not MUJOCO_LOG.TXT
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except (ValueError, mujoco.FatalError) as exc:
        raise ModelFileError(f"MuJoCo could not read {path}: {_message(exc)}") from None
    spec.compiler.discardvisual = True
    _drop_missing_meshes(spec, path)
    side = read_sidecar(path, FACT_NAMES)
    lock_joints(spec, side.lock, path)
    set_joint_numbers(spec, side, path)
    if path.suffix.lower() == ".urdf":
        _add_urdf_site(spec, path, ee_site or side.ee)
    return spec


def _message(exc: BaseException) -> str:
    """MuJoCo's whole message on one line (it names the element and the line after the first)."""
    text = " ".join(str(exc).split())
    return (text or type(exc).__name__)[:500]


def urdf_site_name(ee_site: str | None) -> str:
    """The end-effector site name of a URDF robot (see :func:`model_spec`)."""
    return ee_site or "ee"


def _add_urdf_site(spec: mujoco.MjSpec, path: Path, ee_site: str | None) -> None:
    bodies = [b for b in spec.bodies if b.name != "world"]
    if not bodies:
        raise ModelFileError(f"{path}: the URDF has no links")
    if ee_site == urdf_site_name(None) and spec.body(ee_site) is None:
        ee_site = None  # the site's default name, as a description loaded without one passes it back
    if ee_site is not None:
        body = spec.body(ee_site)
        if body is None:
            raise ModelFileError(
                f"{path}: no link named {ee_site!r} for the end-effector site; links: "
                f"{', '.join(b.name for b in bodies)} (set robot.ee_site)"
            )
    else:
        body = _deepest_link(bodies, path)
    body.add_site(name=urdf_site_name(ee_site), pos=[0.0, 0.0, 0.0])


def _depth(body) -> int:
    """Joints between the world and ``body`` (its own included)."""
    depth = 0
    while body is not None and body.name != "world":
        depth += len(body.joints)
        body = body.parent
    return depth


def _moving_ancestor(body):
    """The nearest body at or above ``body`` that a joint moves (its frame moves with it)."""
    while body is not None and body.name != "world" and not len(body.joints):
        body = body.parent
    return body


def _deepest_link(bodies: list, path: Path):
    """The URDF's default tool link: the leaf with the most joints below the world (the end of the
    longest chain). Leaves fixed to the same moving link move together: the last in the file's order
    (a flange after its ``ee_link``); leaves on different links are refused, listing them."""
    parents = {b.parent.name for b in bodies if b.parent is not None}
    leaves = [b for b in bodies if b.name not in parents]
    depth = {b.name: _depth(b) for b in leaves}
    deepest = max(depth.values())
    ends = [b for b in leaves if depth[b.name] == deepest]
    if len({_moving_ancestor(b).name for b in ends}) > 1:
        names = ", ".join(b.name for b in ends)
        slides = [j.name for b in bodies for j in b.joints if j.type != mujoco.mjtJoint.mjJNT_HINGE]
        hint = f"; lock a hand's finger joints with lock: [{', '.join(slides)}]" if slides else ""
        raise ModelFileError(
            f"{path}: {len(ends)} links end chains of {deepest} joints ({names}): name the end-effector "
            f"with robot.ee_site or `ee:` in {sidecar_path(path).name}{hint}"
        )
    return ends[-1]


def _drop_missing_meshes(spec: mujoco.MjSpec, path: Path) -> None:
    """Delete geoms whose mesh file is absent when nothing physical depends on them; refuse otherwise."""
    base = Path(spec.modelfiledir or path.parent)
    meshdir = Path(spec.meshdir) if spec.meshdir else Path()
    for mesh in list(spec.meshes):
        if not mesh.file:
            continue
        file = Path(mesh.file)
        candidates = [file] if file.is_absolute() else [base / meshdir / file, base / file]
        if any(c.is_file() for c in candidates):
            continue
        name = mesh.name or file.stem
        users = [g for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH and g.meshname == name]
        for geom in users:
            body = geom.parent
            if body.name != "world" and not body.explicitinertial:
                raise ModelFileError(
                    f"{path}: mesh file {mesh.file!r} is missing and cannot be skipped: body "
                    f"{body.name!r} takes its mass and inertia from it (give the body an "
                    "explicit <inertial>, or provide the mesh)"
                )
        for geom in users:
            spec.delete(geom)
        spec.delete(mesh)


def compile_model(spec: mujoco.MjSpec, path: Path) -> mujoco.MjModel:
    """``spec`` compiled; MuJoCo's message as a :class:`ModelFileError`. The compiler's warnings (a
    Python ``UserWarning`` each) go to the ``torch_nnosc.mujoco`` logger at DEBUG, as MuJoCo's others:
    what matters of them is refused here by name (the numbers checked in :func:`load_robot`)."""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            model = spec.compile()
    except (ValueError, mujoco.FatalError) as exc:
        raise ModelFileError(f"MuJoCo could not compile {path}: {_message(exc)}") from None
    for w in caught:
        logging.getLogger("torch_nnosc.mujoco").debug("MuJoCo compiling %s: %s", path.name, w.message)
    return model


def load_robot(model: str | os.PathLike = "puma560", ee_site: str | None = None) -> RobotDescription:
    """Describe a serial arm from its model file.

    Args:
        model: an embedded robot (``"puma560"``, ``"ur5e"``, ``"panda"``) or a path to an MJCF or
            URDF file.
        ee_site: the end-effector site; default ``"ee"``, else ``"attachment_site"`` (Menagerie).

    Raises:
        ModelFileError: the file is missing or does not compile (MuJoCo's message is passed on),
            the site does not exist, the arm has a free/slide/ball joint or branches, some joint
            has no torque actuator, or a number the model needs is not finite or is negative
            (body frames, masses and inertias; joint damping, armature and frictionloss).
    """
    path = robot_path(model)
    key = str(model) if str(model) in EMBEDDED_ROBOTS else str(path.resolve())
    side = sidecar_path(path)
    side_mtime = side.stat().st_mtime_ns if side.is_file() else None
    return _load_cached(key, path, ee_site, (path.stat().st_mtime_ns, side_mtime))


@functools.lru_cache(maxsize=32)
def _load_cached(key: str, path: Path, ee_site: str | None, mtime: tuple) -> RobotDescription:
    del key, mtime  # cache keys: a changed file (or sidecar) is read again
    side = read_sidecar(path, FACT_NAMES)
    ee_site = ee_site or side.ee
    spec = model_spec(path, ee_site)
    _check_inertials(spec, path)
    mjm = compile_model(spec, path)
    if path.suffix.lower() == ".urdf":
        ee_site = urdf_site_name(ee_site)
    return _describe(mjm, path, ee_site, spec.modelname or path.stem, side)


def _name(mjm: mujoco.MjModel, obj: mujoco.mjtObj, i: int) -> str:
    return mujoco.mj_id2name(mjm, obj, i) or f"#{i}"


def _describe(mjm: mujoco.MjModel, path: Path, ee_site: str | None, name: str, side: Sidecar) -> RobotDescription:
    site = _find_site(mjm, path, ee_site)
    chain = _chain_bodies(mjm, path, int(mjm.site_bodyid[site]), _name(mjm, mujoco.mjtObj.mjOBJ_SITE, site))
    _check_numbers(mjm, path, chain, site)
    n = len(chain)
    data = mujoco.MjData(mjm)
    mujoco.mj_kinematics(mjm, data)

    # each body belongs to its nearest moving ancestor (or to the fixed base: index -1)
    moving = {int(mjm.jnt_bodyid[j]): i for i, j in enumerate(chain)}
    owner = np.full(mjm.nbody, -1)
    for b in range(1, mjm.nbody):
        parent = int(mjm.body_parentid[b])
        owner[b] = moving.get(b, owner[parent] if parent else -1)

    frames = []  # (R, p) of each joint frame in the world at q = 0
    for j in chain:
        b = int(mjm.jnt_bodyid[j])
        frames.append((data.xmat[b].reshape(3, 3).copy(), data.xanchor[j].copy()))

    links = []
    prev_R, prev_p = np.eye(3), np.zeros(3)
    for i, j in enumerate(chain):
        R, p = frames[i]
        mass, com, inertia = _composite_inertia(mjm, data, np.flatnonzero(owner == i), R, p)
        rel_R = prev_R.T @ R
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rel_R.flatten())
        dof = int(mjm.jnt_dofadr[j])
        limited = bool(mjm.jnt_limited[j])
        lo, hi = (float(v) for v in mjm.jnt_range[j]) if limited else (-math.inf, math.inf)
        axis = np.array(mjm.jnt_axis[j], dtype=np.float64)
        links.append(
            Link(
                name=_name(mjm, mujoco.mjtObj.mjOBJ_BODY, int(mjm.jnt_bodyid[j])),
                joint=_name(mjm, mujoco.mjtObj.mjOBJ_JOINT, j),
                pos=_readonly(prev_R.T @ (p - prev_p)),
                quat=_readonly(quat / np.linalg.norm(quat)),
                axis=_readonly(axis / np.linalg.norm(axis)),
                range=(lo, hi),
                armature=float(mjm.dof_armature[dof]),
                damping=float(mjm.dof_damping[dof]),
                frictionloss=float(mjm.dof_frictionloss[dof]),
                mass=mass,
                com=_readonly(com),
                inertia=_readonly(inertia),
            )
        )
        prev_R, prev_p = R, p

    ee_R = prev_R.T @ data.site_xmat[site].reshape(3, 3)
    ee_quat = np.zeros(4)
    mujoco.mju_mat2Quat(ee_quat, ee_R.flatten())
    facts, sources = _facts(mjm, path, n, side)
    gravity_compensated = bool(facts.pop("gravity_compensated")[0])
    keyframes = {_name(mjm, mujoco.mjtObj.mjOBJ_KEY, k): _readonly(mjm.key_qpos[k]) for k in range(mjm.nkey)}
    if side.home is not None:
        if side.home.shape != (n,):
            raise ModelFileError(f"{side.path}: home needs {n} values (one per arm joint), got {side.home.size}")
        keyframes["home"] = _readonly(side.home)
    if "home" in keyframes:
        _check_home(mjm, path, chain, site, keyframes["home"], side.path if side.home is not None else None)
    return RobotDescription(
        name=name,
        path=path,
        links=tuple(links),
        ee_site=_name(mjm, mujoco.mjtObj.mjOBJ_SITE, site),
        ee_pos=_readonly(prev_R.T @ (data.site_xpos[site] - prev_p)),
        ee_quat=_readonly(ee_quat),
        gravity=_readonly(mjm.opt.gravity),
        timestep=float(mjm.opt.timestep),
        torque_limit=_readonly(_torque_limits(mjm, path, chain, side)),
        keyframes=keyframes,
        fact_sources=sources,
        gravity_compensated=gravity_compensated,
        **facts,
    )


_HOME_MIN_SINGULAR_VALUE = 0.02  # as the trajectory check's floor: a path starts at home


def _check_home(mjm: mujoco.MjModel, path: Path, chain: list[int], site: int, home: np.ndarray, given: Path | None):
    """A ``home`` pose inside the joint limits and away from a singularity (σmin of the tool Jacobian)."""
    where = f"{given}: home" if given is not None else f"{path}: keyframe 'home'"
    if home.shape != (len(chain),):
        raise ModelFileError(f"{where} has {home.size} values for {len(chain)} joints")
    for i, j in enumerate(chain):
        lo, hi = mjm.jnt_range[j]
        if mjm.jnt_limited[j] and not lo <= home[i] <= hi:
            joint = _name(mjm, mujoco.mjtObj.mjOBJ_JOINT, j)
            raise ModelFileError(
                f"{where}: joint {joint!r} at {home[i]:.4g} rad is outside its range [{lo:.4g}, {hi:.4g}]"
            )
    data = mujoco.MjData(mjm)
    data.qpos[[int(mjm.jnt_qposadr[j]) for j in chain]] = home
    mujoco.mj_kinematics(mjm, data)
    mujoco.mj_comPos(mjm, data)
    jac = np.zeros((6, mjm.nv))
    mujoco.mj_jacSite(mjm, data, jac[:3], jac[3:], site)
    sigma = float(np.linalg.svd(jac[:, [int(mjm.jnt_dofadr[j]) for j in chain]], compute_uv=False)[-1])
    if sigma < _HOME_MIN_SINGULAR_VALUE:
        raise ModelFileError(
            f"{where} is at a singularity: the smallest singular value of the tool Jacobian is {sigma:.3g} "
            f"(at least {_HOME_MIN_SINGULAR_VALUE:g}); choose a bent pose"
        )


def _check_inertials(spec: mujoco.MjSpec, path: Path) -> None:
    """An explicit ``<inertial>`` with NaN/Inf in its pos or quat is refused: the compiler takes a NaN
    there for "not given" and puts the centre of mass somewhere else without a word."""
    for body in spec.bodies:
        if body.name == "world" or not body.explicitinertial:
            continue
        for attr in ("ipos", "iquat"):
            value = np.asarray(getattr(body, attr), dtype=np.float64)
            if not np.all(np.isfinite(value)):
                what = "position" if attr == "ipos" else "orientation"
                raise ModelFileError(
                    f"{path}: body {body.name!r}: the <inertial> {what} must be finite, got {value.tolist()}"
                )


# per joint (dof), what the friction and rotor models need: finite and >= 0 (the plant and the
# model-based controller would otherwise run an arm that gains energy from its own friction)
_JOINT_NUMBERS = (
    ("dof_damping", "damping", "N m s/rad"),
    ("dof_armature", "armature", "kg m²"),
    ("dof_frictionloss", "frictionloss", "N m"),
)


def _check_numbers(mjm: mujoco.MjModel, path: Path, chain: list[int], site: int) -> None:
    """Refuse a model whose frames, masses, inertias or joint friction are not finite, or negative
    where they must not be, naming the body or joint and the value (MuJoCo compiles many of them)."""
    for b in range(1, mjm.nbody):
        body = _name(mjm, mujoco.mjtObj.mjOBJ_BODY, b)
        for field_name, what in (
            ("body_pos", "position"),
            ("body_quat", "orientation (quat)"),
            ("body_ipos", "centre of mass"),
            ("body_iquat", "inertia frame (quat)"),
        ):
            value = np.asarray(getattr(mjm, field_name)[b], dtype=np.float64)
            if not np.all(np.isfinite(value)):
                raise ModelFileError(f"{path}: body {body!r}: {what} must be finite, got {value.tolist()}")
        mass, inertia = float(mjm.body_mass[b]), np.asarray(mjm.body_inertia[b], dtype=np.float64)
        if not (math.isfinite(mass) and mass >= 0.0):
            raise ModelFileError(f"{path}: body {body!r}: mass must be finite and non-negative [kg], got {mass!r}")
        if not (np.all(np.isfinite(inertia)) and np.all(inertia >= 0.0)):
            raise ModelFileError(
                f"{path}: body {body!r}: inertia must be finite and non-negative [kg m²], got {inertia.tolist()}"
            )
    for j in chain:
        joint = _name(mjm, mujoco.mjtObj.mjOBJ_JOINT, j)
        for field_name, what in (("jnt_pos", "position"), ("jnt_axis", "axis")):
            value = np.asarray(getattr(mjm, field_name)[j], dtype=np.float64)
            if not np.all(np.isfinite(value)):
                raise ModelFileError(f"{path}: joint {joint!r}: {what} must be finite, got {value.tolist()}")
        dof = int(mjm.jnt_dofadr[j])
        for field_name, what, unit in _JOINT_NUMBERS:
            number = float(getattr(mjm, field_name)[dof])
            if not (math.isfinite(number) and number >= 0.0):
                raise ModelFileError(
                    f"{path}: joint {joint!r}: {what} must be finite and non-negative [{unit}], got {number!r}"
                )
    for field_name in ("site_pos", "site_quat"):
        value = np.asarray(getattr(mjm, field_name)[site], dtype=np.float64)
        if not np.all(np.isfinite(value)):
            name = _name(mjm, mujoco.mjtObj.mjOBJ_SITE, site)
            raise ModelFileError(f"{path}: site {name!r}: {field_name[5:]} must be finite, got {value.tolist()}")


def _find_site(mjm: mujoco.MjModel, path: Path, ee_site: str | None) -> int:
    names = [_name(mjm, mujoco.mjtObj.mjOBJ_SITE, i) for i in range(mjm.nsite)]
    wanted = [ee_site] if ee_site else [s for s in _EE_SITE_DEFAULTS if s in names][:1]
    if not wanted and names:  # no site of the usual names: the one deepest on the longest chain, if unique
        depth = [_body_depth(mjm, int(mjm.site_bodyid[i])) for i in range(mjm.nsite)]
        deepest = [names[i] for i in range(mjm.nsite) if depth[i] == max(depth)]
        if len(deepest) == 1:
            log.info(
                "%s: end-effector site %r (no site named %s: the deepest on the chain; robot.ee_site chooses another)",
                path.name,
                deepest[0],
                " or ".join(_EE_SITE_DEFAULTS),
            )
            return names.index(deepest[0])
    if not wanted or wanted[0] not in names:
        asked = f"no site named {ee_site!r}" if ee_site else f"no end-effector site ({' or '.join(_EE_SITE_DEFAULTS)})"
        raise ModelFileError(f"{path}: {asked}; sites in the model: {', '.join(names) or 'none'} (set robot.ee_site)")
    return names.index(wanted[0])


def _body_depth(mjm: mujoco.MjModel, b: int) -> int:
    depth = 0
    while b != 0:
        depth += int(mjm.body_jntnum[b])
        b = int(mjm.body_parentid[b])
    return depth


def _chain_ends(mjm: mujoco.MjModel) -> list[str]:
    """The bodies (and their sites) that end the chains with the most joints."""
    depth = [_body_depth(mjm, b) for b in range(mjm.nbody)]
    deepest = max(depth)
    leaves = [b for b in range(1, mjm.nbody) if depth[b] == deepest and b not in set(mjm.body_parentid[1:])]
    out = []
    for b in leaves:
        sites = [_name(mjm, mujoco.mjtObj.mjOBJ_SITE, s) for s in range(mjm.nsite) if mjm.site_bodyid[s] == b]
        out.append(_name(mjm, mujoco.mjtObj.mjOBJ_BODY, b) + (f" (sites {', '.join(sites)})" if sites else ""))
    return out[:8]


def _chain_bodies(mjm: mujoco.MjModel, path: Path, site_body: int, site_name: str) -> list[int]:
    """Joint ids from the base to the site's body; refuse non-hinges, extra joints and branches."""
    for j in range(mjm.njnt):
        kind = int(mjm.jnt_type[j])
        if kind != _HINGE:
            joint = _name(mjm, mujoco.mjtObj.mjOBJ_JOINT, j)
            raise ModelFileError(
                f"{path}: joint {joint!r} is a {_JOINT_TYPES.get(kind, kind)} joint; torch_nnosc needs a serial "
                f"arm of hinges (a hand's finger joints: lock: {{{joint}: 0.0}} in {sidecar_path(path).name})"
            )
    path_bodies = []
    b = site_body
    while b != 0:
        path_bodies.append(b)
        b = int(mjm.body_parentid[b])
    path_bodies.reverse()
    on_path = set(path_bodies)
    for j in range(mjm.njnt):
        body = int(mjm.jnt_bodyid[j])
        if body not in on_path:
            raise ModelFileError(
                f"{path}: the kinematic tree branches: joint "
                f"{_name(mjm, mujoco.mjtObj.mjOBJ_JOINT, j)!r} of body "
                f"{_name(mjm, mujoco.mjtObj.mjOBJ_BODY, body)!r} is not on the chain to site "
                f"{site_name!r} (end-effector candidates, the ends of the longest chains: "
                f"{', '.join(_chain_ends(mjm))}; set robot.ee_site, or lock the extra joint in "
                f"{sidecar_path(path).name})"
            )
    chain = []
    for b in path_bodies:
        num = int(mjm.body_jntnum[b])
        if num > 1:
            raise ModelFileError(
                f"{path}: body {_name(mjm, mujoco.mjtObj.mjOBJ_BODY, b)!r} has {num} joints; "
                "each link needs exactly one hinge"
            )
        if num == 1:
            chain.append(int(mjm.body_jntadr[b]))
    if not chain:
        raise ModelFileError(f"{path}: no hinge joints between the base and site {site_name!r}")
    return chain


def _composite_inertia(
    mjm: mujoco.MjModel, data: mujoco.MjData, bodies: np.ndarray, R: np.ndarray, p: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre of mass and inertia (about the COM) of rigidly joined bodies, in frame (R, p)."""
    mass = float(sum(mjm.body_mass[b] for b in bodies))
    if mass <= 0.0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    com = sum(mjm.body_mass[b] * data.xipos[b] for b in bodies) / mass
    inertia = np.zeros((3, 3))
    for b in bodies:
        Ri = data.ximat[b].reshape(3, 3)
        d = data.xipos[b] - com
        inertia += Ri @ np.diag(mjm.body_inertia[b]) @ Ri.T + mjm.body_mass[b] * (d @ d * np.eye(3) - np.outer(d, d))
    return mass, R.T @ (com - p), R.T @ inertia @ R


def _torque_limits(mjm: mujoco.MjModel, path: Path, chain: list[int], side: Sidecar) -> np.ndarray:
    """Per chain joint, the torque its actuator can exert: the sidecar's ``torque_limit``, else the
    actuator's forcerange, a motor's gear × ctrlrange, or the joint's actuatorfrcrange."""
    if side.torque_limit is not None:
        if side.torque_limit.shape != (len(chain),):
            raise ModelFileError(
                f"{side.path}: torque_limit needs {len(chain)} values (one per arm joint), got {side.torque_limit.size}"
            )
        return side.torque_limit
    limits = np.full(len(chain), np.nan)
    for a in range(mjm.nu):
        if int(mjm.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT):
            continue
        joint = int(mjm.actuator_trnid[a, 0])
        if joint not in chain:
            continue
        i = chain.index(joint)
        gear = abs(float(mjm.actuator_gear[a, 0]))
        name = _name(mjm, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
        if mjm.actuator_forcelimited[a]:
            limit = float(np.min(np.abs(mjm.actuator_forcerange[a])))
        elif (
            mjm.actuator_ctrllimited[a]
            and int(mjm.actuator_gaintype[a]) == int(mujoco.mjtGain.mjGAIN_FIXED)
            and int(mjm.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_NONE)
        ):
            limit = gear * abs(float(mjm.actuator_gainprm[a, 0])) * float(np.min(np.abs(mjm.actuator_ctrlrange[a])))
        elif mjm.jnt_actfrclimited[joint]:
            limit = float(np.min(np.abs(mjm.jnt_actfrcrange[joint])))
        else:
            raise ModelFileError(
                f"{path}: actuator {name!r} has no force range (forcerange, a motor's ctrlrange, "
                f"or the joint's actuatorfrcrange): its torque limit is unknown; give torque_limit: [...] "
                f"(N m, one per arm joint) in {sidecar_path(path).name}"
            )
        if not math.isfinite(limit):
            raise ModelFileError(f"{path}: actuator {name!r}: its force or control range is not finite (NaN or Inf)")
        if not limit > 0:
            raise ModelFileError(f"{path}: actuator {name!r} has a zero torque limit")
        limits[i] = limit if np.isnan(limits[i]) else min(limits[i], limit)
    for k in np.flatnonzero(np.isnan(limits)):  # no actuator: a URDF's effort limit (actuatorfrcrange)
        if mjm.jnt_actfrclimited[chain[k]] and np.min(np.abs(mjm.jnt_actfrcrange[chain[k]])) > 0:
            limits[k] = float(np.min(np.abs(mjm.jnt_actfrcrange[chain[k]])))
    missing = [_name(mjm, mujoco.mjtObj.mjOBJ_JOINT, chain[i]) for i in np.flatnonzero(np.isnan(limits))]
    if missing:
        raise ModelFileError(
            f"{path}: {mjm.nu} actuators for {len(chain)} joints: no joint actuator drives {', '.join(missing)}; "
            f"give torque_limit: [...] (N m, one per arm joint) in {sidecar_path(path).name}"
        )
    return limits


def _facts(mjm: mujoco.MjModel, path: Path, n: int, side: Sidecar) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    found: dict[str, tuple[np.ndarray, str]] = {}
    for k in range(mjm.nnumeric):
        name = _name(mjm, mujoco.mjtObj.mjOBJ_NUMERIC, k)
        if name in FACT_NAMES:
            adr, size = int(mjm.numeric_adr[k]), int(mjm.numeric_size[k])
            found[name] = (np.array(mjm.numeric_data[adr : adr + size], dtype=np.float64), "model")
    for name, values in side.facts.items():
        if name in found:
            raise ModelFileError(f"{side.path}: {name!r} is given in the model too")
        try:
            found[name] = (np.array(values, dtype=np.float64).reshape(-1), "sidecar")
        except (TypeError, ValueError):
            raise ModelFileError(f"{side.path}: {name} must be a list of numbers") from None
    for name, (values, source) in found.items():
        if name == "gravity_compensated":
            if values.shape != (1,) or values[0] not in (0.0, 1.0):
                raise ModelFileError(
                    f"{path}: robot fact 'gravity_compensated' ({source}) must be one value, 0 or 1, "
                    f"got {values.tolist()}"
                )
            continue
        if values.shape != (n,) or not np.all(np.isfinite(values)):
            raise ModelFileError(
                f"{path}: robot fact {name!r} ({source}) needs {n} finite numbers, got {values.tolist()}"
            )
        if name == "gear_ratio":
            bad, need = np.any(values == 0), "non-zero"
        elif name in ("encoder_counts_per_motor_rev", "encoder_resolution"):
            bad, need = np.any(values <= 0), "positive"
        else:
            bad, need = np.any(values < 0), "non-negative"
        if bad:
            raise ModelFileError(f"{path}: robot fact {name!r} ({source}) must be {need}, got {values.tolist()}")

    def fact(name: str, default: float) -> tuple[np.ndarray, str]:
        return found.get(name, (np.full(n, default), "default"))

    out: dict[str, np.ndarray] = {}
    sources: dict[str, str] = {}
    for name in ("coulomb_pos", "coulomb_neg", "stiction", "stribeck_decay"):
        out[name], sources[name] = fact(name, 0.0)
    out["gear_ratio"], sources["gear_ratio"] = fact("gear_ratio", 1.0)
    if "encoder_resolution" in found and "encoder_counts_per_motor_rev" in found:
        raise ModelFileError(f"{path}: give encoder_resolution or encoder_counts_per_motor_rev, not both")
    if "encoder_counts_per_motor_rev" in found:
        counts, src = found["encoder_counts_per_motor_rev"]
        out["encoder_resolution"] = 2.0 * math.pi / (counts * np.abs(out["gear_ratio"]))
        sources["encoder_resolution"] = src
    else:
        out["encoder_resolution"], sources["encoder_resolution"] = fact(
            "encoder_resolution", DEFAULT_ENCODER_RESOLUTION
        )
    out["gravity_compensated"], sources["gravity_compensated"] = found.get(
        "gravity_compensated", (np.zeros(1), "default")
    )
    return {k: _readonly(v) for k, v in out.items()}, sources
