"""Fixtures of the hardware tests: ``franky_sim``, a simulated Franka Research 3 that speaks libfranka's
protocol (franky-sim's MuJoCo server, 7 joints, 1 ms steps), run as a subprocess.

The server runs in its own process: pylibfranka deadlocks when the server runs in the client's
process. It dies with the test process even when pytest is killed with SIGKILL (Linux
``prctl(PR_SET_PDEATHSIG, SIGKILL)``), and it is stopped with SIGINT (then SIGKILL) after each test.
Tests that use it skip, saying why, where franky-sim or pylibfranka is not installed.

This folder is a package (``__init__.py``), so this file is imported as ``hardware.conftest`` and
``from conftest import ...`` in the other test folders still finds ``tests/conftest.py``.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from pathlib import Path

import pytest

from torch_nnosc.errors import RobotError
from torch_nnosc.hardware.franky_sim import FrankySim, available


def start_server(log: Path, host: str | None = None) -> FrankySim:
    """A running franky-sim (:class:`FrankySim`); skips where franky-sim or pylibfranka is missing
    or the platform is not Linux, fails with the server's output where it does not start."""
    ok, why = available()
    if not ok:
        pytest.skip(why)
    if importlib.util.find_spec("pylibfranka") is None:
        pytest.skip("pylibfranka is not installed (pip install torch-nnosc[franka])")
    try:
        return FrankySim.start(host, log)
    except RobotError as exc:
        pytest.fail(str(exc))


@pytest.fixture
def franky_server(tmp_path: Path) -> Iterator[FrankySim]:
    """A fresh franky-sim FR3 for one test (it starts at q = [0, 0, 0, -1.57, 0, 1.57, 0.785], at
    rest), as a :class:`FrankySim` (``.host``, ``.kill()``); its output is in ``tmp_path / "franky-sim.log"``."""
    server = start_server(tmp_path / "franky-sim.log")
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def franky_sim(franky_server: FrankySim) -> str:
    """The host address of a fresh franky-sim FR3 (connect with ``FrankaRobot(host)``)."""
    return franky_server.host
