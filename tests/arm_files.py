"""Small model files of the kinds a user brings (written by the tests, not published arms): a six-joint
URDF without keyframes, optionally with a hand's two finger slides or without effort limits."""

from __future__ import annotations

from pathlib import Path

# (axis, offset of the next joint [m]) of a UR-like arm: base yaw, three pitches, wrist yaw, pitch
_JOINTS = (
    ("0 0 1", "0 0 0.15"),
    ("0 1 0", "0 0.12 0.40"),
    ("0 1 0", "0 -0.10 0.38"),
    ("0 1 0", "0 0.10 0.02"),
    ("0 0 1", "0 0 0.10"),
    ("0 1 0", "0 0.08 0"),
)
BENT_HOME = [0.3, -0.5, 1.5, -1.0, 1.5, 0.5]  # rad: elbow and wrist bent, away from every singularity
STRAIGHT_HOME = [0.0] * 6  # the arm stretched straight up: the elbow singularity


def _link(name: str, mass: float) -> str:
    i = max(mass * 0.004, 1e-4)
    return (
        f'<link name="{name}"><inertial><origin xyz="0 0 0.05"/><mass value="{mass}"/>'
        f'<inertia ixx="{i}" iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial></link>'
    )


def six_joint_urdf(path: Path, *, fingers: bool = False, effort: bool = True) -> Path:
    """Write the arm to ``path`` and return it; ``effort=False`` leaves the joints without effort limits."""
    masses = (4.0, 6.0, 3.0, 1.5, 1.0, 0.5)
    parts = ['<robot name="user_arm">', _link("base_link", 2.0)]
    parent = "base_link"
    for k, ((axis, _offset), mass) in enumerate(zip(_JOINTS, masses, strict=True)):
        child = f"link{k + 1}"
        limit = f'<limit lower="-3" upper="3" effort="{80 if k < 3 else 20}" velocity="3"/>' if effort else ""
        previous = _JOINTS[k - 1][1] if k else "0 0 0.05"
        parts += [
            _link(child, mass),
            f'<joint name="j{k + 1}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{previous}"/><axis xyz="{axis}"/>{limit}<dynamics damping="0.5"/></joint>',
        ]
        parent = child
    parts += [
        _link("tool", 0.3),
        f'<joint name="tool_fixed" type="fixed"><parent link="{parent}"/><child link="tool"/>'
        f'<origin xyz="{_JOINTS[-1][1]}"/></joint>',
    ]
    if fingers:
        for side, sign in (("left", 1), ("right", -1)):
            parts += [
                _link(f"finger_{side}", 0.05),
                f'<joint name="finger_{side}_joint" type="prismatic"><parent link="tool"/>'
                f'<child link="finger_{side}"/><origin xyz="0 0 0.05"/><axis xyz="0 {sign} 0"/>'
                '<limit lower="0" upper="0.04" effort="20" velocity="0.2"/></joint>',
            ]
    parts.append("</robot>")
    path.write_text("\n".join(parts) + "\n")
    return path


def write_sidecar(model: Path, text: str) -> Path:
    side = model.with_name(model.stem + ".nnosc.yaml")
    side.write_text(text)
    return side
