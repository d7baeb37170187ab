"""MuJoCo's library found through the mujoco package (typed error otherwise) and the friction
callback kept in place when someone replaces MuJoCo's passive-force callback."""

import ctypes
import logging

import mujoco
import numpy as np
import pytest

from torch_nnosc.errors import NativeLibraryError
from torch_nnosc.model.dynamics import RigidBodyDynamics
from torch_nnosc.model.robot import load_robot
from torch_nnosc.sim import plant as plant_module
from torch_nnosc.sim.plant import Plant, friction_callback_available, friction_helper_status


def test_mujocos_library_is_found_in_the_mujoco_package():
    lib = plant_module._libmujoco()
    assert hasattr(lib, "mj_step1") and hasattr(lib, "mjcb_passive")


def test_a_missing_mujoco_library_is_a_typed_error_and_leaves_numpy_friction(monkeypatch):
    monkeypatch.setattr(plant_module, "_LIBMUJOCO_PATTERNS", ("no-such-libmujoco*",))
    plant_module._libmujoco.cache_clear()
    try:
        with pytest.raises(NativeLibraryError, match="MuJoCo's shared library is not in .*no-such-libmujoco"):
            plant_module._libmujoco()
        available, why = friction_helper_status()
        assert not available and "no-such-libmujoco" in why
        plant = Plant(1, friction=False)  # the C step needs MuJoCo's library: the Python step instead
        q = plant.step(np.zeros((1, 6)))
        assert plant._cstep is None and q.shape == (1, 6) and bool(np.isfinite(q.numpy()).all())
    finally:
        plant_module._libmujoco.cache_clear()


_PASSIVE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)


def test_a_c_callback_that_replaced_ours_is_chained_and_friction_stays(caplog):
    """Someone sets a C mjcb_passive after the plant was built: the next step chains the friction
    callback again (with a warning), so the C plant keeps matching the numpy friction plant and
    the other callback still runs."""
    if not friction_callback_available():
        pytest.skip("no C compiler for the friction callback")
    dyn = RigidBodyDynamics()
    rng = np.random.default_rng(5)
    tau = dyn.gravity(load_robot("puma560").keyframe("home")).numpy() + rng.normal(0, 10.0, size=(100, 1, 6))
    plants = {b: Plant(1, friction_backend=b) for b in ("numpy", "c")}
    calls = []
    theirs = _PASSIVE(lambda m, d: calls.append(1))
    mujoco.set_mjcb_passive(theirs)
    try:
        with caplog.at_level(logging.WARNING, logger="torch_nnosc"):
            for k in range(100):
                for p in plants.values():
                    p.step(tau[k])
        assert "passive-force callback was replaced" in caplog.text
        assert len(calls) >= 100  # chained behind ours: called at every substep of the C plant
        a, c = plants["numpy"].ground_truth(), plants["c"].ground_truth()
        assert float((a.q - c.q).abs().max()) < 1e-12 and float((a.qd - c.qd).abs().max()) < 1e-10
    finally:
        mujoco.set_mjcb_passive(None)
        friction_callback_available()  # ours again, for the tests after this one


def test_a_python_callback_that_replaced_ours_is_refused_at_the_next_step():
    if not friction_callback_available():
        pytest.skip("no C compiler for the friction callback")
    plant = Plant(1, friction_backend="c")
    mujoco.set_mjcb_passive(lambda m, d: None)
    try:
        with pytest.raises(NativeLibraryError, match="replaced by a Python function"):
            plant.step(np.zeros((1, 6)))
    finally:
        mujoco.set_mjcb_passive(None)
        friction_callback_available()
