"""Shared fixtures and reference helpers.

The MuJoCo helpers below compile the robot's own file with MuJoCo (actuators and all, as a user
would) and read MuJoCo's own functions (``mj_fullM``, ``qfrc_bias``, ``mj_jacSite``, the site
pose): an oracle that shares no code with torch_nnosc's RNEA or pytorch-kinematics chain.
"""

import io
import json
import logging
import os
import tempfile
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parent.parent  # the checkout: pyproject.toml, configs/, torch_nnosc/
DATA = REPO / "tests" / "data"
ROBOTS = ("puma560", "ur5e", "panda", "fr3")  # the embedded robots: 6, 6, 7 and 7 joints

_CACHE_ENV = "TORCH_NNOSC_CACHE"
_saved_cache: list[str | None] = []


def kernel_cache_dir() -> Path:
    """Where the tests keep compiled kernels and C helpers: ``$TORCH_NNOSC_TEST_CACHE``, else
    ``<temp>/torch_nnosc-test-cache-<uid>`` (one per user, so two users of a machine never share it)."""
    chosen = os.environ.get("TORCH_NNOSC_TEST_CACHE")
    if chosen:
        return Path(chosen)
    user = os.getuid() if hasattr(os, "getuid") else os.environ.get("USERNAME", "user")
    return Path(tempfile.gettempdir()) / f"torch_nnosc-test-cache-{user}"


def pytest_configure(config):
    """The whole session writes compiled kernels (AOTInductor packages) and the plant's C helper into
    :func:`kernel_cache_dir`, never the user's ``~/.cache/torch_nnosc``: ``$TORCH_NNOSC_CACHE`` (read by
    ``torch_nnosc._io.cache_dir``) is set in ``os.environ``, so CLI subprocesses inherit it. The folder
    persists across runs on purpose: a second run loads the kernels instead of compiling them again
    (delete it, or point ``TORCH_NNOSC_TEST_CACHE`` at an empty folder, for a cold run). Tests that
    need an empty cache of their own still ``monkeypatch.setenv("TORCH_NNOSC_CACHE", tmp_path)``."""
    _saved_cache.append(os.environ.get(_CACHE_ENV))
    os.environ[_CACHE_ENV] = str(kernel_cache_dir())


def pytest_unconfigure(config):
    saved = _saved_cache.pop() if _saved_cache else None
    if saved is None:
        os.environ.pop(_CACHE_ENV, None)
    else:
        os.environ[_CACHE_ENV] = saved


@pytest.fixture(autouse=True)
def _single_thread():
    # small tensors: threads only add overhead, and keep CI timings stable
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def toolbox():
    """Robotics Toolbox reference values (see tests/data/README.md)."""
    return json.loads((DATA / "puma560_reference.json").read_text())


@pytest.fixture(scope="session")
def home_q():
    """(6,) [rad] the PUMA 560's ``home`` keyframe."""
    from torch_nnosc.model.robot import load_robot

    return torch.tensor(load_robot("puma560").keyframe("home"), dtype=torch.float64)


def random_poses(n: int, seed: int = 0, spread: float = 0.6, robot: str = "puma560") -> torch.Tensor:
    """(n, dof) [rad] joint angles uniformly within ``±spread`` of the robot's home pose, kept inside
    the joint limits. For the PUMA (default) they stay away from the wrist singularity."""
    from torch_nnosc.model.robot import load_robot

    desc = load_robot(robot)
    gen = torch.Generator().manual_seed(seed)
    home = torch.tensor(desc.keyframe("home"), dtype=torch.float64)
    q = home + spread * (2 * torch.rand(n, desc.n_dof, generator=gen, dtype=torch.float64) - 1)
    lo, hi = (torch.tensor(x, dtype=torch.float64) for x in desc.joint_limits.T)
    return torch.minimum(torch.maximum(q, lo + 1e-3), hi - 1e-3)


def uniform_poses(n: int, seed: int = 0, robot: str = "puma560") -> np.ndarray:
    """(n, dof) [rad] joint angles drawn uniformly over the whole joint range."""
    from torch_nnosc.model.robot import load_robot

    lo, hi = load_robot(robot).joint_limits.T
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, len(lo)))


class MujocoTerms(NamedTuple):
    """MuJoCo's own values at one state (independent reference)."""

    M: np.ndarray  # (n, n) mj_fullM (includes the joint armature)
    bias: np.ndarray  # (n,) qfrc_bias = C(q, q̇) q̇ + g(q)
    J: np.ndarray  # (6, n) mj_jacSite, rows [linear; angular], world frame
    p: np.ndarray  # (3,) site position
    R: np.ndarray  # (3, 3) site orientation


class MujocoReference:
    """A robot's model file compiled by MuJoCo directly (no torch_nnosc code in between)."""

    def __init__(self, robot):
        self.model = mujoco.MjModel.from_xml_path(str(robot.path))
        self.data = mujoco.MjData(self.model)
        self.site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, robot.ee_site)
        assert self.site >= 0

    def terms(self, q, qd=None) -> MujocoTerms:
        m, d = self.model, self.data
        d.qpos[:] = np.asarray(q, dtype=np.float64)
        d.qvel[:] = 0.0 if qd is None else np.asarray(qd, dtype=np.float64)
        d.ctrl[:] = 0.0
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, self.site)
        return MujocoTerms(
            M,
            d.qfrc_bias.copy(),
            np.vstack([jp, jr]),
            d.site_xpos[self.site].copy(),
            d.site_xmat[self.site].reshape(3, 3).copy(),
        )

    def task_inertia(self, q) -> np.ndarray:
        """(6, 6) ``Mx = (J M⁻¹ Jᵀ)⁻¹`` from MuJoCo's M and J."""
        t = self.terms(q)
        return np.linalg.inv(t.J @ np.linalg.solve(t.M, t.J.T))


@pytest.fixture(scope="session")
def mujoco_reference():
    """``mujoco_reference(name)``: a cached :class:`MujocoReference` of an embedded robot."""
    from torch_nnosc.model.robot import load_robot

    cache = {}

    def get(name: str = "puma560") -> MujocoReference:
        if name not in cache:
            cache[name] = MujocoReference(load_robot(name))
        return cache[name]

    return get


def rotation(axis, angle: float) -> torch.Tensor:
    """(3, 3) Rodrigues rotation about ``axis`` by ``angle`` [rad] (float64), for tests."""
    axis = torch.as_tensor(axis, dtype=torch.float64)
    axis = axis / axis.norm()
    K = torch.tensor([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]], dtype=torch.float64)
    return torch.eye(3, dtype=torch.float64) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


class CliResult(NamedTuple):
    returncode: int
    stdout: str
    stderr: str


def run_nnosc(*args) -> CliResult:
    """``nnosc ARGS`` in this process, its output captured; the package logger (which main()
    configures) is restored after."""
    from torch_nnosc.cli import main

    logger = logging.getLogger("torch_nnosc")
    saved = logger.handlers[:], logger.level, logger.propagate
    out, err = io.StringIO(), io.StringIO()
    try:
        with redirect_stdout(out), redirect_stderr(err):
            try:
                code = main([str(a) for a in args])
            except SystemExit as exc:  # argparse: --help, usage errors
                code = exc.code
    finally:
        logger.handlers[:], logger.level, logger.propagate = saved
    return CliResult(code, out.getvalue(), err.getvalue())


# a run command's tiny run: no kernel compilation, one 0.05 s pass, no TensorBoard (a row accepted by
# mistake fails fast instead of training)
FAST_CLI = [
    "--quiet",
    "--set",
    "controller.compile=false",
    "--set",
    "warmup.seconds=0.05",
    "--set",
    "warmup.passes=1",
    "--set",
    "logging.tensorboard=false",
]
