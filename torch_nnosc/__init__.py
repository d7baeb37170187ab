"""torch_nnosc: neural-network adaptive operational-space motion control with a velocity observer.

A PyTorch implementation of Soewandito, Oetomo & Ang (2010), "Neuro-Adaptive Motion Control with
Velocity Observer in Operational Space Formulation", for any serial arm MuJoCo can compile (the
PUMA 560, UR5e and Franka Panda are embedded)::

    import torch_nnosc as tn
    controller = tn.load_controller("runs/nn_observer/last.pt").controller   # a new run starts from q
    tau = controller(q_measured, target)          # (B, n) rad, TaskTarget -> (B, n) N m

The top level holds what a user of the controllers calls: the controllers and their specs, robot
loading, kinematics and dynamics, the simulated plant, trajectories, checkpoints and the errors.
The layers, each a subpackage imported only on first use (``nnosc --help`` loads none of them),
import one way, from the robot up: ``model`` (the arm: description, kinematics, dynamics, eqs. 1-5),
``compiled`` (the AOTInductor step), ``control`` (networks eqs. 37-40, laws eqs. 61, 71-78,
124-131, observer eqs. 31-32, 112-117, controllers eqs. 17-22, 118-123, trajectories), ``sim``
(the only plant this package steps), ``workflow`` (configs, the runner, Table 1, the tuner,
identify, logging) and ``cli``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

# public name -> the module that defines it (imported on first access)
_LAZY = {
    # errors
    **dict.fromkeys(
        [
            "NNOSCError",
            "ShapeError",
            "NonFiniteError",
            "ModelFileError",
            "SingularityError",
            "ConfigError",
            "StabilityError",
            "TrajectoryError",
            "CheckpointError",
            "DivergenceError",
            "OutputError",
            "TuneError",
            "NativeLibraryError",
            "DeviceError",
        ],
        "errors",
    ),
    # the arm
    "Pose": "model.targets",
    "TaskTarget": "model.targets",
    "RobotDescription": "model.robot",
    "load_robot": "model.robot",
    "Kinematics": "model.kinematics",
    "orientation_error": "model.kinematics",
    "pose_error": "model.kinematics",
    "rotation_angle": "model.kinematics",
    "RigidBodyDynamics": "model.dynamics",
    "TaskSpaceDynamics": "model.dynamics",
    # controllers and their blocks
    "TaskSpaceController": "control.controllers",
    "NNObserverController": "control.controllers",
    "NNFilteredController": "control.controllers",
    "LagrangianController": "control.controllers",
    "TermNetworks": "control.networks",
    "ThreeLayerNetwork": "control.networks",
    "VelocityObserver": "control.observer",
    **dict.fromkeys(
        [
            "NetworkGains",
            "NetworkSpec",
            "ObserverGains",
            "FilterSpec",
            "NullSpaceGains",
            "FilteredGains",
            "LagrangianGains",
        ],
        "control.specs",
    ),
    "proposition_4_1": "control.stability",
    "Circle": "control.trajectory",
    "FigureEight": "control.trajectory",
    "PointToPoint": "control.trajectory",
    "Sweep": "control.trajectory",
    # the simulated arm
    "Plant": "sim.plant",
    # weights on disk
    "load_controller": "workflow.checkpoint",
    "LoadedController": "workflow.checkpoint",
    "save_checkpoint": "workflow.checkpoint",
    "load_checkpoint": "workflow.checkpoint",
}

__all__ = ["__version__", *sorted(_LAZY)]


def _version() -> str:
    # read on first use: importlib.metadata costs ~30 ms, a third of `nnosc --help`
    from importlib import metadata

    try:
        return metadata.version("torch-nnosc")
    except metadata.PackageNotFoundError:  # a source tree that was never installed
        return "0+unknown"


def __getattr__(name: str):
    if name == "__version__":
        globals()["__version__"] = value = _version()
        return value
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'torch_nnosc' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | {"__version__"})


if TYPE_CHECKING:  # for type checkers and IDEs only; nothing is imported at run time
    from torch_nnosc.control.controllers import (
        LagrangianController,
        NNFilteredController,
        NNObserverController,
        TaskSpaceController,
    )
    from torch_nnosc.control.networks import TermNetworks, ThreeLayerNetwork
    from torch_nnosc.control.observer import VelocityObserver
    from torch_nnosc.control.specs import (
        FilteredGains,
        FilterSpec,
        LagrangianGains,
        NetworkGains,
        NetworkSpec,
        NullSpaceGains,
        ObserverGains,
    )
    from torch_nnosc.control.stability import proposition_4_1
    from torch_nnosc.control.trajectory import Circle, FigureEight, PointToPoint, Sweep
    from torch_nnosc.errors import (
        CheckpointError,
        ConfigError,
        DeviceError,
        DivergenceError,
        ModelFileError,
        NativeLibraryError,
        NNOSCError,
        NonFiniteError,
        OutputError,
        ShapeError,
        SingularityError,
        StabilityError,
        TrajectoryError,
        TuneError,
    )
    from torch_nnosc.model.dynamics import RigidBodyDynamics, TaskSpaceDynamics
    from torch_nnosc.model.kinematics import Kinematics, orientation_error, pose_error, rotation_angle
    from torch_nnosc.model.robot import RobotDescription, load_robot
    from torch_nnosc.model.targets import Pose, TaskTarget
    from torch_nnosc.sim.plant import Plant
    from torch_nnosc.workflow.checkpoint import LoadedController, load_checkpoint, load_controller, save_checkpoint
