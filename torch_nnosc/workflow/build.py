"""Build the robot, the plant, the controller and the trajectory of an
:class:`~torch_nnosc.workflow.config.ExperimentConfig`."""

from __future__ import annotations

import torch

from torch_nnosc.control.controllers import (
    LagrangianController,
    NNFilteredController,
    NNObserverController,
    TaskSpaceController,
)
from torch_nnosc.control.trajectory import Trajectory, ValidatedPath, make_trajectory, validate_trajectory
from torch_nnosc.errors import TrajectoryError
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.robot import RobotDescription, load_robot
from torch_nnosc.workflow.config import ExperimentConfig

__all__ = ["torch_dtype", "build_robot", "build_controller", "build_plant", "build_trajectory"]

_DTYPES = {"float32": torch.float32, "float64": torch.float64}
_CONTROLLERS: dict[str, type[TaskSpaceController]] = {
    "nn_observer": NNObserverController,
    "nn_filtered": NNFilteredController,
    "lagrangian": LagrangianController,
}
# keys of a controller section that its constructor takes under the same name (the gains are specs:
# ExperimentConfig.controller_specs)
_OPTIONS = ("min_singular_value", "compile", "adapt")


def torch_dtype(name: str) -> torch.dtype:
    return _DTYPES[name]


def build_robot(cfg: ExperimentConfig) -> RobotDescription:
    """The arm of ``cfg.robot`` (embedded or a model file), compiled by MuJoCo."""
    return load_robot(cfg.robot.model, cfg.robot.ee_site)


def build_controller(cfg: ExperimentConfig, batch_size: int | None = None) -> TaskSpaceController:
    """The controller named by ``cfg.controller.type``, with fresh (initial) weights and state.

    ``batch_size`` defaults to ``cfg.run.batch_size`` (per-robot gains need that size).
    """
    B = cfg.run.batch_size if batch_size is None else batch_size
    if cfg.run.batch_size != B:
        cfg = _with_batch(cfg, B)
    c = cfg.controller
    robot = build_robot(cfg)
    specs = cfg.controller_specs(robot.n_dof)
    options = {name: getattr(c, name) for name in _OPTIONS if hasattr(c, name)}
    return _CONTROLLERS[c.type](
        robot,
        dt=cfg.plant.control_period,
        batch_size=B,
        dtype=torch_dtype(cfg.run.dtype),
        device=cfg.run.device,
        **options,
        **specs,
    )


def _with_batch(cfg: ExperimentConfig, batch_size: int) -> ExperimentConfig:
    import copy

    out = copy.deepcopy(cfg)
    out.run.batch_size = batch_size
    return out.validate("<batch>")


def build_plant(cfg: ExperimentConfig, batch_size: int | None = None):
    """The simulated arm of ``cfg.plant`` (MuJoCo)."""
    from torch_nnosc.sim.plant import Plant

    return Plant(
        cfg.run.batch_size if batch_size is None else batch_size,
        build_robot(cfg),
        **cfg.plant.plant_kwargs(),
        dtype=torch_dtype(cfg.run.dtype),
        device=cfg.run.device,
    )


def build_trajectory(
    cfg: ExperimentConfig, kinematics: Kinematics | None = None, seconds: float | None = None
) -> tuple[Trajectory, ValidatedPath]:
    """The trajectory of ``cfg.trajectory``, validated over ``seconds`` (default: a pass).

    Starts at the home pose's tool pose moved by ``center_offset``; the returned path's ``q[0]`` is
    the start joint configuration. Raises :class:`~torch_nnosc.errors.TrajectoryError` before a
    run if the path cannot be followed.
    """
    kin = Kinematics(build_robot(cfg)) if kinematics is None else kinematics
    t = cfg.trajectory
    home = torch.tensor(kin.robot.keyframe("home"), dtype=torch.float64)
    p0, R0 = kin.forward_kinematics(home)
    start = p0[0].double().cpu() + torch.tensor(t.center_offset, dtype=torch.float64)
    traj = make_trajectory(
        t.shape,
        start,
        R0[0].double().cpu(),
        size=t.size,
        period=t.period,
        plane=t.plane,
        ramp=t.ramp,
        displacement=t.displacement,
    )
    horizon = cfg.warmup.seconds if seconds is None else seconds
    # the path repeats, so checking the ramp and two periods covers a pass of any length
    if t.shape != "point_to_point":
        horizon = min(horizon, t.ramp + 2 * traj.period)
    try:
        # at least 50 samples per period of the path itself, whatever check_dt says (a short period aliases)
        path = validate_trajectory(traj, kin, horizon, home, check_dt=min(t.check_dt, traj.period / 50))
    except TrajectoryError as exc:  # name the keys that made the path
        offset = ", ".join(f"{v:g}" for v in t.center_offset)
        keys = f"size {t.size:g} m" if t.shape != "point_to_point" else f"displacement {t.displacement} m"
        raise TrajectoryError(
            f"{exc} (trajectory.shape {t.shape}, {keys}, center_offset [{offset}] m, robot {kin.robot.name})"
        ) from None
    return traj, path
