"""load_robot refuses a model file whose physics numbers cannot be right (negative joint damping,
armature or frictionloss, non-finite masses or inertias, NaN/Inf frames), naming the joint or body
and the value, where MuJoCo's compiler would accept them (or quietly replace them)."""

import warnings

import pytest

from torch_nnosc.errors import ModelFileError
from torch_nnosc.model.robot import load_robot, robot_path

# (what the PUMA 560's file says, what the broken copy says, the message's needle)
EDITS = {
    "negative-damping": (
        'damping="9.496868641825"',
        'damping="-9.5"',
        "joint 'joint2': damping must be finite and non-negative",
    ),
    "nan-damping": (
        'damping="9.496868641825"',
        'damping="nan"',
        "joint 'joint2': damping must be finite and non-negative",
    ),
    "negative-armature": (
        'armature="2.324814845"',
        'armature="-2.3"',
        "joint 'joint2': armature must be finite and non-negative",
    ),
    "inf-armature": (
        'armature="2.324814845"',
        'armature="inf"',
        "joint 'joint2': armature must be finite and non-negative [kg m²], got inf",
    ),
    "negative-frictionloss": (
        'armature="2.324814845"',
        'armature="2.324814845" frictionloss="-1"',
        "joint 'joint2': frictionloss must be finite and non-negative [N m], got -1.0",
    ),
    "inf-mass": ('mass="17.4"', 'mass="inf"', "body 'link2': mass must be finite and non-negative [kg], got inf"),
    "nan-inertial-position": (
        'pos="0.068 0.006 0.2275"',
        'pos="nan 0.006 0.2275"',
        "body 'link2': the <inertial> position must be finite",
    ),
    "nan-body-position": (
        '<body name="link3" pos="0.4318 0 0">',
        '<body name="link3" pos="nan 0 0">',
        "body 'link3': position must be finite, got [nan",
    ),
    "inf-body-position": (
        '<body name="link3" pos="0.4318 0 0">',
        '<body name="link3" pos="inf 0 0">',
        "body 'link3': position must be finite",
    ),
    "nan-body-orientation": (
        '<body name="link2" pos="0 0 0.67183" quat="0.7071067811865476',
        '<body name="link2" pos="0 0 0.67183" quat="nan',
        "body 'link2': orientation (quat) must be finite",
    ),
    # MuJoCo's compiler refuses these itself (typed all the same)
    "negative-mass": ('mass="17.4"', 'mass="-17.4"', "mass and inertia of moving bodies"),
    "negative-inertia": ('diaginertia="0.13 0.524 0.539"', 'diaginertia="-0.13 0.524 0.539"', "inertia must satisfy"),
}


@pytest.mark.parametrize("name", list(EDITS))
def test_a_model_with_a_bad_physics_number_is_refused_naming_it(name, tmp_path):
    old, new, needle = EDITS[name]
    text = robot_path("puma560").read_text()
    assert text.count(old) >= 1, f"the PUMA file changed: {old!r} not found"
    path = tmp_path / f"{name}.xml"
    path.write_text(text.replace(old, new, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # MuJoCo's own about a singular inertia
        with pytest.raises(ModelFileError) as info:
            load_robot(path)
    assert needle in str(info.value) and str(path) in str(info.value), str(info.value)


def test_the_embedded_robots_pass_the_checks():
    for robot in ("puma560", "ur5e", "panda", "fr3"):
        assert load_robot(robot).n_dof in (6, 7)
