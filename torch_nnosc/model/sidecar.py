"""What a model file lacks, given beside it: the sidecar ``<model stem>.nnosc.yaml``.

A published MJCF or URDF often lacks what a torque-controlled run needs, and a user should not have
to edit it. The sidecar gives, without touching the file:

=================  ===============================================================  ==============
key                meaning                                                          unit
=================  ===============================================================  ==============
``torque_limit``   one value per arm joint: the motors' limits (replaces the file's)  N m
``home``           the ``home`` pose, one value per arm joint (replaces a keyframe)    rad
``ee``             the end-effector: a site (MJCF) or a link (URDF)                  —
``lock``           joints to fix, ``{name: value}`` (a hand's finger slides), removed  rad or m
                   from the model before it compiles; the rest of the arm is kept
``damping``        viscous friction per arm joint, or one value for all (replaces)     N m s/rad
``frictionloss``   MuJoCo's dry friction per arm joint, or one value (replaces)        N m
the robot facts    ``coulomb_pos``, ``stiction``, ... (:mod:`torch_nnosc.model.robot`)  —
=================  ===============================================================  ==============

"Arm joint" means the hinges that remain after ``lock``, base to tool. Every value is checked here
(types, finiteness, signs); lengths are checked where the arm's joint count is known.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from torch_nnosc.errors import ModelFileError

__all__ = ["Sidecar", "read_sidecar", "sidecar_path", "lock_joints", "set_joint_numbers", "SIDECAR_KEYS"]

SIDECAR_KEYS = ("torque_limit", "home", "ee", "lock", "damping", "frictionloss")


@dataclass(frozen=True)
class Sidecar:
    """The sidecar's contents: ``None`` where a key is not given; ``facts`` the robot facts."""

    path: Path | None = None
    torque_limit: np.ndarray | None = None  # (n,) [N m]
    home: np.ndarray | None = None  # (n,) [rad]
    ee: str | None = None
    lock: dict[str, float] = field(default_factory=dict)  # joint -> value [rad or m]
    damping: np.ndarray | None = None  # (n,) or (1,) [N m s/rad]
    frictionloss: np.ndarray | None = None  # (n,) or (1,) [N m]
    facts: dict[str, Any] = field(default_factory=dict)  # the robot facts, as written


def sidecar_path(model: Path) -> Path:
    return model.with_name(model.stem + ".nnosc.yaml")


def read_sidecar(model: Path, fact_names: tuple[str, ...]) -> Sidecar:
    """The sidecar beside ``model``, checked key by key (an empty :class:`Sidecar` when there is none)."""
    path = sidecar_path(model)
    if not path.is_file():
        return Sidecar()
    import yaml

    try:
        data = yaml.load(path.read_text(), Loader=_strict_loader()) or {}  # noqa: S506 - a SafeLoader subclass
    except (OSError, yaml.YAMLError) as exc:
        raise ModelFileError(f"{path}: cannot read the robot facts ({' '.join(str(exc).split())[:300]})") from None
    if not isinstance(data, dict):
        raise ModelFileError(f"{path}: expected a mapping of keys (torque_limit, home, ee, lock, ...) to values")
    unknown = [k for k in data if k not in SIDECAR_KEYS and k not in fact_names]
    if unknown:
        raise ModelFileError(
            f"{path}: unknown robot fact {unknown[0]!r} (known: {', '.join(SIDECAR_KEYS)}, and the robot facts "
            f"{', '.join(fact_names)})"
        )
    ee = data.get("ee")
    if ee is not None and not (isinstance(ee, str) and ee):
        raise ModelFileError(f"{path}: ee must be the name of a site (MJCF) or link (URDF), got {ee!r}")
    return Sidecar(
        path=path,
        torque_limit=_numbers(path, data, "torque_limit", positive=True),
        home=_numbers(path, data, "home"),
        ee=ee,
        lock=_lock(path, data.get("lock")),
        damping=_numbers(path, data, "damping", scalar=True, non_negative=True),
        frictionloss=_numbers(path, data, "frictionloss", scalar=True, non_negative=True),
        facts={k: v for k, v in data.items() if k in fact_names},
    )


def _strict_loader():
    """PyYAML's safe loader refusing a key given twice (as the configs' reader does): the second
    would silently win."""
    import yaml

    class Loader(yaml.SafeLoader):
        def construct_mapping(self, node, deep=False):
            keys = [self.construct_object(k, deep=deep) for k, _ in node.value]
            twice = sorted({str(k) for k in keys if keys.count(k) > 1})
            if twice:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {twice[0]!r}", node.start_mark)
            return super().construct_mapping(node, deep=deep)

    return Loader


def _numbers(
    path: Path, data: dict, key: str, *, positive: bool = False, non_negative: bool = False, scalar: bool = False
) -> np.ndarray | None:
    value = _yaml12_numbers(data.get(key))
    if value is None:
        return None
    if scalar and isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]
    if (
        not isinstance(value, list)
        or not value
        or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)
    ):
        form = "a number or a list of numbers" if scalar else "a list of numbers, one per arm joint"
        raise ModelFileError(f"{path}: {key} must be {form}, got {value!r}"[:400])
    out = np.array(value, dtype=np.float64)
    if not np.all(np.isfinite(out)):
        raise ModelFileError(f"{path}: {key} must be finite, got {value!r}"[:400])
    if positive and np.any(out <= 0):
        raise ModelFileError(f"{path}: {key} must be positive, got {value!r}"[:400])
    if non_negative and np.any(out < 0):
        raise ModelFileError(f"{path}: {key} must be non-negative, got {value!r}"[:400])
    return out


_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


def _yaml12_numbers(value: Any) -> Any:
    """Numbers as YAML 1.2 reads them (PyYAML's 1.1 takes ``1e-3`` for text), as the configs are read."""
    if isinstance(value, str) and _NUMBER.match(value):
        return float(value)
    if isinstance(value, list):
        return [_yaml12_numbers(v) for v in value]
    return value


def _lock(path: Path, value: object) -> dict[str, float]:
    if value is None:
        return {}
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        value = dict.fromkeys(value, 0.0)
    if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
        raise ModelFileError(f"{path}: lock must map joint names to values ({{finger_joint1: 0.04}}), got {value!r}")
    out = {}
    for name, v in value.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ModelFileError(f"{path}: lock.{name} must be a finite number [rad or m], got {v!r}")
        out[name] = float(v)
    return out


# --- edits of the model, before it compiles --------------------------------------------------------------
_QPOS_SIZE = {
    mujoco.mjtJoint.mjJNT_FREE: 7,
    mujoco.mjtJoint.mjJNT_BALL: 4,
    mujoco.mjtJoint.mjJNT_SLIDE: 1,
    mujoco.mjtJoint.mjJNT_HINGE: 1,
}


def lock_joints(spec: mujoco.MjSpec, lock: dict[str, float], path: Path) -> None:
    """Remove each joint of ``lock`` from ``spec``, its body fixed to its parent at the given value
    (a slide moves the body along its axis, a hinge turns it about its axis through the anchor), and
    drop what names it: its keyframe entries, a mimic coupling, its actuators and joint sensors (a
    fixed tendon through it is not handled: MuJoCo's compiler then names the tendon)."""
    if not lock:
        return
    joints = list(spec.joints)
    names = [j.name for j in joints]
    missing = [name for name in lock if name not in names]
    if missing:
        raise ModelFileError(f"{path}: lock: no joint named {missing[0]!r} (joints: {', '.join(names)})"[:500])
    keep = []  # per qpos entry: kept or not (keyframes hold the full qpos)
    for joint in joints:
        keep += [joint.name not in lock] * _QPOS_SIZE[joint.type]
    for key in spec.keys:
        qpos = np.asarray(key.qpos, dtype=np.float64)
        if qpos.size == len(keep):
            key.qpos = qpos[np.array(keep, dtype=bool)].tolist()
    for eq in list(spec.equalities):  # a mimic joint's coupling names the joints it couples
        if eq.type == mujoco.mjtEq.mjEQ_JOINT and (eq.name1 in lock or eq.name2 in lock):
            spec.delete(eq)
    for actuator in list(spec.actuators):  # a hand's servo of a finger that no longer moves
        if actuator.trntype == mujoco.mjtTrn.mjTRN_JOINT and actuator.target in lock:
            spec.delete(actuator)
    for sensor in list(spec.sensors):  # a joint's position or velocity sensor
        if sensor.objtype == mujoco.mjtObj.mjOBJ_JOINT and sensor.objname in lock:
            spec.delete(sensor)
    for joint in joints:
        if joint.name in lock:
            _fix_body(joint, lock[joint.name], path)
            spec.delete(joint)


def _fix_body(joint: Any, value: float, path: Path) -> None:
    body = joint.parent
    axis = np.asarray(joint.axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    if value == 0.0:
        return  # the body sits where the file puts it
    if body.alt.type != mujoco.mjtOrientation.mjORIENTATION_QUAT:
        raise ModelFileError(
            f"{path}: lock.{joint.name}: the body {body.name!r} is oriented with {body.alt.type.name}; "
            "lock it at 0, or give the body a quat"
        )
    quat = np.asarray(body.quat, dtype=np.float64)
    quat = quat / np.linalg.norm(quat)
    flat = np.zeros(9)
    mujoco.mju_quat2Mat(flat, quat)
    R = flat.reshape(3, 3)
    if joint.type == mujoco.mjtJoint.mjJNT_SLIDE:
        body.pos = (np.asarray(body.pos) + R @ (axis * value)).tolist()
    elif joint.type == mujoco.mjtJoint.mjJNT_HINGE:
        turn = np.zeros(4)
        mujoco.mju_axisAngle2Quat(turn, axis, value)
        anchor = np.asarray(joint.pos, dtype=np.float64)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, turn)
        body.pos = (np.asarray(body.pos) + R @ (anchor - rot.reshape(3, 3) @ anchor)).tolist()
        out = np.zeros(4)
        mujoco.mju_mulQuat(out, quat, turn)
        body.quat = out.tolist()
    else:
        raise ModelFileError(f"{path}: lock.{joint.name}: only hinge and slide joints can be locked")


def set_joint_numbers(spec: mujoco.MjSpec, side: Sidecar, path: Path) -> None:
    """The sidecar's ``damping`` and ``frictionloss`` on the hinges of ``spec`` (after :func:`lock_joints`)."""
    hinges = [j for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_HINGE]
    for key in ("damping", "frictionloss"):
        values = getattr(side, key)
        if values is None:
            continue
        if values.size not in (1, len(hinges)):
            raise ModelFileError(
                f"{side.path}: {key} needs one value or {len(hinges)} (one per arm joint), got {values.size}"
            )
        for joint, v in zip(hinges, np.broadcast_to(values, (len(hinges),)), strict=True):
            if key == "damping":
                joint.damping = np.full_like(np.asarray(joint.damping, dtype=np.float64), float(v))
            else:
                joint.frictionloss = float(v)
