"""Typed, strict experiment configuration: YAML files validated into dataclasses.

Every key is declared below with its type and default; the defaults are the PUMA 560 observer
controller's experiment (``configs/puma560/nn_observer.yaml`` lists them all). Loading refuses an
unknown key, a value of the wrong type, a non-finite number (``.inf``, ``.nan``), a non-positive
gain, a duplicate key and YAML aliases with a :class:`ConfigError` that names the dotted key and
the file, refuses sizes no run could hold (a run that would need more than this machine's memory,
:func:`run_memory_bytes`; more than 10,000 physics steps per control period) before anything is
allocated, and checks the forward-Euler stability products (:func:`torch_nnosc.control.specs.stability_products`).
Numbers are read as YAML 1.2 reads them: ``1e-5`` is a float (YAML 1.1 would read text).

The ``controller`` section is a tagged union: its ``type`` (``nn_observer``, ``nn_filtered``,
``lagrangian``) decides which keys it holds, and a key of another controller is an error that
says whose it is.

Gains may differ per robot of a batch (``run.batch_size``): ``{per_robot: [v1, v2, ...]}`` gives
one value (or one six-vector) per robot, ``{value: v, spread: s, seed: k}`` draws each robot's
value log-uniformly in ``[v / (1 + s), v (1 + s)]``.

Overrides use dotted keys with YAML values: ``--set warmup.passes=3 --set controller.lambda_1=25``.
Presets live in ``configs/<robot>/<controller>.yaml`` (installed with the package).
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import re
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Union

import numpy as np
import torch
import yaml

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

from torch_nnosc._checks import check_device, check_memory, gain_tensor
from torch_nnosc.choices import (
    BoundMode,
    ControllerType,
    DType,
    EmbeddedRobot,
    InitMode,
    Plane,
    StabilityPolicy,
    TrajectoryShape,
    options,
)
from torch_nnosc.control.specs import (
    MAX_HIDDEN,
    FilteredGains,
    FilterSpec,
    LagrangianGains,
    NetworkGains,
    NetworkSpec,
    NullSpaceGains,
    ObserverGains,
    check_stability,
    stability_products,
)
from torch_nnosc.errors import ConfigError, StabilityError
from torch_nnosc.hardware.safety import SafetySpec

__all__ = [
    "PerRobot",
    "RobotConfig",
    "NullSpaceConfig",
    "ObserverControllerConfig",
    "FilteredControllerConfig",
    "LagrangianControllerConfig",
    "TermConfig",
    "NetworksConfig",
    "PlantConfig",
    "TrajectoryConfig",
    "WarmupConfig",
    "LoggingConfig",
    "IdentifyConfig",
    "RunConfig",
    "ExperimentConfig",
    "load_config",
    "config_from_dict",
    "config_to_dict",
    "apply_overrides",
    "preset_path",
    "PRESETS",
    "read_yaml",
    "resolve_gain",
    "section_spec",
    "run_memory_bytes",
    "config_stability_products",
]

log = logging.getLogger(__name__)
PRESETS: tuple[str, ...] = options(ControllerType)
ROBOTS: tuple[str, ...] = options(EmbeddedRobot)
ORI_TENTH = [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]
_MAX_TEXT = 120  # characters of a value quoted in an error message


def _short(value: Any, quote: bool = True) -> str:
    """``repr(value)`` (``str`` with ``quote=False``) cut to a bounded length for error messages."""
    text = repr(value) if quote else str(value)
    return text if len(text) <= _MAX_TEXT else text[:_MAX_TEXT] + f"... ({len(text)} characters)"


@dataclass
class PerRobot:
    """A gain with one value per robot: ``per_robot`` (B values), or ``value`` spread log-uniformly
    by the factor ``1 + spread`` with the generator ``seed``."""

    per_robot: list[float | list[float]] | None = None
    value: float | list[float] | None = None
    spread: float | None = None
    seed: int = 0


Gain = float | list[float] | PerRobot  # one value, six (task axes) or n (joints), or per robot


@dataclass
class RobotConfig:
    """The arm: an embedded robot (``puma560``, ``ur5e``, ``panda``) or a path to an MJCF/URDF
    file, and its end-effector site (default ``ee``, else ``attachment_site``)."""

    model: str = "puma560"
    ee_site: str | None = None


@dataclass
class NullSpaceConfig:
    """Posture term of a redundant arm (n > 6), unused for n = 6: ``τ₀ = Kp (q_home − q) − Kv q̇_f``."""

    Kp: Gain = 20.0  # [N m/rad]
    Kv: Gain = 4.0  # [N m s/rad]
    filter_cutoff_hz: Gain = 20.0
    filter_order: int = 2


@dataclass
class ObserverControllerConfig:
    """NN controller with velocity observer (eqs. 17-32, 71-78, 112-117)."""

    type: Literal["nn_observer"] = "nn_observer"
    lambda_1: Gain = field(default_factory=lambda: [30.0, 30.0, 30.0, 10.0, 10.0, 10.0])
    lambda_2: Gain = 60.0
    l_D: Gain = 300.0
    xdot_max: Gain = field(default_factory=lambda: [1.0, 1.0, 1.0, 3.0, 3.0, 3.0])
    min_singular_value: float = 1.0e-3
    adapt: bool = True
    compile: bool = True
    null_space: NullSpaceConfig = field(default_factory=NullSpaceConfig)


@dataclass
class FilteredControllerConfig:
    """NN controller with filtered backward-difference velocity (eqs. 118-131)."""

    type: Literal["nn_filtered"] = "nn_filtered"
    lam: Gain = field(default_factory=lambda: [30.0, 30.0, 30.0, 10.0, 10.0, 10.0])
    filter_cutoff_hz: Gain = 100.0
    filter_order: int = 1
    min_singular_value: float = 1.0e-3
    adapt: bool = True
    compile: bool = True
    null_space: NullSpaceConfig = field(default_factory=NullSpaceConfig)


@dataclass
class LagrangianControllerConfig:
    """Model-based operational-space inverse dynamics (section 8, Khatib 1987)."""

    type: Literal["lagrangian"] = "lagrangian"
    Kp: Gain = field(default_factory=lambda: [900.0, 900.0, 900.0, 100.0, 100.0, 100.0])
    Kv: Gain = field(default_factory=lambda: [60.0, 60.0, 60.0, 20.0, 20.0, 20.0])
    filter_cutoff_hz: Gain = 20.0
    filter_order: int = 2
    min_singular_value: float = 1.0e-3
    compile: bool = True
    null_space: NullSpaceConfig = field(default_factory=NullSpaceConfig)


ControllerConfig = ObserverControllerConfig | FilteredControllerConfig | LagrangianControllerConfig
_CONTROLLERS: dict[str, type] = {
    "nn_observer": ObserverControllerConfig,
    "nn_filtered": FilteredControllerConfig,
    "lagrangian": LagrangianControllerConfig,
}
# the gains spec of each controller type: task-space gains of the controller section, six wide
_GAINS_SPECS: dict[str, type] = {
    "nn_observer": ObserverGains,
    "nn_filtered": FilteredGains,
    "lagrangian": LagrangianGains,
}


@dataclass
class TermConfig:
    """Adaptation of one network (eqs. 71-78): gains F, G, bounds of eq. (61), optional scalings."""

    F: Gain = 100.0
    G: Gain = 1.0
    W_bound: Gain = 1.0e4
    V_bound: Gain = 1.0e3
    F_rows: list[float] | None = None
    F_cols: list[float] | None = None
    kappa: Gain | None = None  # None: the shared networks.kappa


@dataclass
class NetworksConfig:
    """The four networks of eq. (17) and their shared settings."""

    hidden: int = 10
    slope: float = 1.0
    init: InitMode = "zero"
    init_scale: float = 0.1
    seed: int = 0
    task_velocity_scale: float = 0.25
    joint_velocity_scale: float = 0.5
    kappa: Gain = 1.0e-3
    bound_mode: BoundMode = "stop"
    M: TermConfig = field(
        default_factory=lambda: TermConfig(F=100.0, F_rows=list(ORI_TENTH), F_cols=list(ORI_TENTH), kappa=0.02)
    )
    B: TermConfig = field(
        default_factory=lambda: TermConfig(F=20.0, F_rows=list(ORI_TENTH), F_cols=list(ORI_TENTH), kappa=0.02)
    )
    g: TermConfig = field(default_factory=lambda: TermConfig(F=8000.0, F_rows=list(ORI_TENTH)))
    tau: TermConfig = field(default_factory=lambda: TermConfig(F=8000.0, F_rows=list(ORI_TENTH)))


_PLANT_ARGUMENTS = {"threads": "nthread"}  # PlantConfig field -> Plant argument, where the names differ


@dataclass
class PlantConfig:
    """The simulated arm (:class:`torch_nnosc.sim.plant.Plant`); every key is the ``Plant`` argument
    of the same name (:meth:`plant_kwargs`)."""

    control_period: float = 1.0e-3
    timestep: float | None = None  # physics step [s]; None: the model's
    friction: bool = True
    friction_smoothing: float = 0.01
    quantize: bool = True
    noise_std: float = 0.0
    payload_mass: float = 0.0
    payload_at: float = 0.0
    seed: int = 0
    threads: int | None = None  # MuJoCo batch threads (None: 1 below 64 robots, else all CPUs)

    def plant_kwargs(self) -> dict[str, Any]:
        """The section as :class:`~torch_nnosc.sim.plant.Plant`'s keyword arguments, by field name
        (renamed where ``_PLANT_ARGUMENTS`` says)."""
        return {_PLANT_ARGUMENTS.get(f.name, f.name): getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclass
class TrajectoryConfig:
    """The desired path (:mod:`torch_nnosc.control.trajectory`); it starts at the home pose + center_offset."""

    shape: TrajectoryShape = "circle"
    size: float = 0.075
    period: float = 2.0
    plane: Plane = "xy"
    ramp: float = 1.0
    center_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    displacement: list[float] = field(default_factory=lambda: [0.1, 0.0, 0.0])
    check_dt: float = 0.01


@dataclass
class WarmupConfig:
    """Number of warm-up passes, and the length of each pass and of the measured run."""

    passes: int = 5
    seconds: float = 60.0


@dataclass
class LoggingConfig:
    """TensorBoard on/off, the logging stride [control steps], the model-comparison stride
    (0: off) and the progress bars."""

    tensorboard: bool = True
    stride: int = 10
    model_stride: int = 500
    progress: bool = True


@dataclass
class RunConfig:
    """Where and how to compute: torch device and dtype of the controller, the number of robots
    simulated together, the divergence bound [m] that stops a robot, what to do with forward-Euler
    products >= 1, the torch CPU threads (1 is fastest for small batches) and the share of steps
    with a saturated torque above which a run is reported "saturated" (not ok; 1 turns it off)."""

    device: str = "cpu"
    dtype: DType = "float64"
    batch_size: int = 1
    divergence_bound_m: float = 0.1
    stability_policy: StabilityPolicy = "raise"
    threads: int = 1
    saturation_limit: float = 0.05  # share of the steps in [0, 1]


@dataclass
class IdentifyConfig:
    """``nnosc identify``: logged runs (adaptation on) on ``paths`` of ``seconds`` each, then a ridge
    least-squares refit of the ĝx and τ̂x output layers on new hidden features (see
    :mod:`torch_nnosc.workflow.identify`): a causal low-pass of ``cutoff_hz`` on both sides of the
    regression, the first ``drop_seconds`` of each run dropped, every ``decimate``-th row kept,
    ``ridge`` on unit-RMS columns, rows forcing τ̂x(q, 0) = 0 weighted by ``constraint_weight``;
    V_g ~ N(0, ``g_init_scale``²), V_τ one sigmoid of each q̂̇_j of gain ``sign_gain`` (the rest
    ~ N(0, ``tau_init_scale``²)), drawn with ``seed``."""

    paths: list[TrajectoryShape] = field(default_factory=lambda: ["circle", "figure_eight", "sweep"])
    seconds: float = 60.0
    cutoff_hz: float = 10.0
    drop_seconds: float = 2.0
    decimate: int = 10
    ridge: float = 1.0e-2
    constraint_weight: float = 1.0
    g_init_scale: float = 1.0
    tau_init_scale: float = 0.5
    sign_gain: float = 80.0
    seed: int = 0


@dataclass
class OnlineConfig:
    """``nnosc run``: how long to track, the bring-up's hold, move and ramp-down, the seconds the
    metrics cover (the last of the tracking), whether ``sim://`` runs paced to the wall clock, and
    the loop thread's CPU and SCHED_FIFO priority."""

    seconds: float = 60.0
    hold_seconds: float = 0.5
    move_speed: float = 0.05  # [m/s] average
    move_angular_speed: float = 0.25  # [rad/s] average
    min_move_seconds: float = 1.0
    stop_seconds: float = 1.0
    measure_seconds: float = 20.0
    realtime: bool = True
    cpu: int | None = None  # pin the loop's thread to this CPU (null: any)
    priority: int | None = None  # SCHED_FIFO priority 1-99 of the loop's thread (null: the normal scheduler)
    spin_us: float | None = 150.0  # busy-wait until this long before the next tick is due (null: sleep in read)


@dataclass
class ExperimentConfig:
    """One experiment: a robot, a controller with its networks, the plant, the trajectory and the warm-up."""

    name: str = "nn_observer"
    robot: RobotConfig = field(default_factory=RobotConfig)
    controller: ControllerConfig = field(default_factory=ObserverControllerConfig)
    networks: NetworksConfig = field(default_factory=NetworksConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    warmup: WarmupConfig = field(default_factory=WarmupConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    run: RunConfig = field(default_factory=RunConfig)
    identify: IdentifyConfig = field(default_factory=IdentifyConfig)
    safety: SafetySpec = field(default_factory=SafetySpec)  # the spec itself: one source of its defaults
    online: OnlineConfig = field(default_factory=OnlineConfig)

    def validate(self, source: str = "<config>") -> ExperimentConfig:
        _validate(self, source)
        return self

    # --- the specs the controllers take ------------------------------------------------------
    # each one read from its section by field name (:func:`section_spec`): a new gain is a field of
    # the spec and of the section, nothing here
    def network_spec(self) -> NetworkSpec:
        n = self.networks
        gains = {term: self._spec(_term_section(n, term), NetworkGains, f"networks.{term}") for term in _TERMS}
        return self._spec(n, NetworkSpec, "networks", gains=gains)

    def observer_gains(self) -> ObserverGains:
        assert isinstance(self.controller, ObserverControllerConfig)
        return self._spec(self.controller, ObserverGains, "controller", width=6)

    def filter_spec(self) -> FilterSpec:
        assert not isinstance(self.controller, ObserverControllerConfig)
        return self._spec(self.controller, FilterSpec, "controller", prefix="filter_")

    def null_space_gains(self, n_dof: int | None = None) -> NullSpaceGains:
        """The posture gains; a per-robot one as ``(B, n_dof)`` rows (each robot's one value or one per
        joint; without ``n_dof``, as wide as its widest row)."""
        ns = self.controller.null_space
        width = n_dof or max(_row_width(ns.Kp), _row_width(ns.Kv))
        return self._spec(ns, NullSpaceGains, "controller.null_space", width=width)

    def filtered_gains(self) -> FilteredGains:
        assert isinstance(self.controller, FilteredControllerConfig)
        return self._spec(self.controller, FilteredGains, "controller", width=6)

    def lagrangian_gains(self) -> LagrangianGains:
        assert isinstance(self.controller, LagrangianControllerConfig)
        return self._spec(self.controller, LagrangianGains, "controller", width=6)

    def controller_specs(self, n_dof: int | None = None) -> dict[str, Any]:
        """The specs the constructor of ``controller.type`` takes, as keyword arguments: ``null_space``
        (for an arm of ``n_dof`` joints), ``gains``, and ``networks`` (the learning controllers) and
        ``filter`` (the filtered-velocity ones)."""
        kind = self.controller.type
        specs: dict[str, Any] = {
            "null_space": self.null_space_gains(n_dof),
            "gains": self._spec(self.controller, _GAINS_SPECS[kind], "controller", width=6),
        }
        if kind != "lagrangian":
            specs["networks"] = self.network_spec()
        if kind != "nn_observer":
            specs["filter"] = self.filter_spec()
        return specs

    def _spec(self, section: Any, spec: type[_Spec], key: str, **kwargs: Any) -> _Spec:
        return section_spec(section, spec, self.run.batch_size, key, **kwargs)


_MAX_SPREAD = 10.0  # a per-robot spread beyond a factor of 11 is no longer a robustness study


def _row_width(value: Gain) -> int:
    """The per-joint width of a per-robot gain's rows (1: one value per robot)."""
    if isinstance(value, PerRobot):
        rows = value.per_robot or []
        lists = [len(v) for v in rows if isinstance(v, list)]
        if lists:
            return max(lists)
        if isinstance(value.value, list):
            return len(value.value)
    return 1


def resolve_gain(value: Gain, batch: int, name: str, width: int = 1):
    """A config gain as what the specs take: the number or list as is, a :class:`PerRobot` as a
    ``(B,)`` / ``(B, width)`` tensor."""
    if not isinstance(value, PerRobot):
        return value
    if value.per_robot is not None:
        if value.value is not None or value.spread is not None:
            raise ConfigError(f"{name}: give per_robot, or value with spread, not both")
        if len(value.per_robot) != batch:
            raise ConfigError(f"{name}: per_robot has {len(value.per_robot)} values, run.batch_size is {batch}")
        rows = [v if isinstance(v, list) else [v] * width for v in value.per_robot]
        try:
            return (
                gain_tensor(rows, name, batch, width).squeeze(-1)
                if width == 1
                else gain_tensor(rows, name, batch, width)
            )
        except ConfigError as exc:
            raise ConfigError(f"{name}: {str(exc).split(': ', 1)[-1]}") from None
    if value.value is None or value.spread is None:
        raise ConfigError(f"{name}: a per-robot gain needs per_robot, or value and spread")
    if not 0 <= value.spread <= _MAX_SPREAD:
        raise ConfigError(
            f"{name}.spread: must be in [0, {_MAX_SPREAD:g}] (gains from 1/{1 + _MAX_SPREAD:g} to {1 + _MAX_SPREAD:g} "
            f"times the value), got {value.spread!r}"
        )
    if isinstance(value.seed, bool) or not isinstance(value.seed, int) or value.seed < 0:
        raise ConfigError(f"{name}.seed: must be a non-negative integer, got {_short(value.seed)}")
    base = gain_tensor(value.value, name, batch, width)
    spread = math.log1p(value.spread)
    gen = torch.Generator().manual_seed(value.seed)
    factor = torch.exp((2 * torch.rand(batch, 1, generator=gen, dtype=torch.float64) - 1) * spread)
    out = base * factor
    return out.squeeze(-1) if width == 1 else out


_Spec = typing.TypeVar("_Spec", bound="DataclassInstance")
_TERMS = ("M", "B", "g", "tau")  # the four networks of eq. (17), as NetworksConfig and NetworkSpec.gains name them


def section_spec(
    section: Any, spec: type[_Spec], batch: int, key: str, *, width: int = 1, prefix: str = "", **given: Any
) -> _Spec:
    """The ``spec`` dataclass of a config ``section``, read by field name.

    Each field ``name`` of ``spec`` is the value given in ``given``, else the section's field
    ``prefix + name`` with a :class:`PerRobot` gain resolved for ``batch`` robots and ``width``
    columns (:func:`resolve_gain`; its errors name ``key.prefix+name``), else — a nested spec the
    section holds flat, as ``NullSpaceGains.filter`` — that spec read from the section's
    ``name_*`` fields (``filter_cutoff_hz``, ``filter_order``). A spec field the section lacks is a
    bug in this module, a :class:`TypeError`.
    """
    hints = typing.get_type_hints(spec)
    kwargs = {}
    for f in dataclasses.fields(spec):
        name = prefix + f.name
        if f.name in given:
            kwargs[f.name] = given[f.name]
        elif hasattr(section, name):
            kwargs[f.name] = resolve_gain(getattr(section, name), batch, f"{key}.{name}", width)
        elif dataclasses.is_dataclass(hints[f.name]):
            kwargs[f.name] = section_spec(section, hints[f.name], batch, key, width=width, prefix=f"{name}_")
        else:
            raise TypeError(f"{type(section).__name__} has no field {name!r} for {spec.__name__}.{f.name}")
    return spec(**kwargs)


def _term_section(networks: NetworksConfig, term: str) -> TermConfig:
    """``networks.<term>``, its ``kappa: null`` read as the shared ``networks.kappa``."""
    tc: TermConfig = getattr(networks, term)
    return tc if tc.kappa is not None else dataclasses.replace(tc, kappa=networks.kappa)


# --- conversion -------------------------------------------------------------------------------
def _looks_numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _text_hint(value: Any) -> str:
    if isinstance(value, str) and _looks_numeric(value):
        return " (read as text: write a plain number without quotes; YAML's non-finite .inf and .nan are refused)"
    return ""


def _fail(source: str, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{source}: {key}: {msg}")


def _convert(value: Any, tp, key: str, source: str, default: Any = None):
    origin = typing.get_origin(tp)
    if origin is Literal:
        allowed = typing.get_args(tp)
        if isinstance(value, bool) or value not in allowed:
            raise _fail(source, key, f"must be one of {', '.join(map(repr, allowed))}, got {_short(value)}")
        return value
    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None:
            if type(None) in args:
                return None
            raise _fail(source, key, "must not be null")
        kinds = [a for a in args if a is not type(None)]
        # pick the alternative by the value's kind, so the error says what was expected
        for arg in kinds:
            if (
                (dataclasses.is_dataclass(arg) and isinstance(value, dict))
                or (typing.get_origin(arg) is list and isinstance(value, list))
                or (arg in (float, int) and isinstance(value, (int, float)) and not isinstance(value, bool))
                or (arg is str and isinstance(value, str))
                or (arg is bool and isinstance(value, bool))
            ):
                return _convert(value, arg, key, source, default)
        names = {float: "a number", int: "an integer", str: "a string", bool: "true or false"}
        wanted = " or ".join(names.get(a, "a list" if typing.get_origin(a) is list else "a mapping") for a in kinds)
        raise _fail(source, key, f"expected {wanted}, got {type(value).__name__} {_short(value)}{_text_hint(value)}")
    if origin is list:
        (item,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise _fail(source, key, f"expected a list, got {type(value).__name__} {_short(value)}")
        return [_convert(v, item, f"{key}[{i}]", source) for i, v in enumerate(value)]
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):  # a section's class
        if not isinstance(value, dict):
            raise _fail(source, key, f"expected a mapping, got {type(value).__name__}")
        # a partial section keeps the defaults of its parent's field (e.g. networks.M's own F, kappa)
        return _from_dict(tp, value, source, key + ".", default if isinstance(default, tp) else None)
    if tp is bool:
        if not isinstance(value, bool):
            raise _fail(source, key, f"expected true or false, got {_short(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(source, key, f"expected an integer, got {_short(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _fail(source, key, f"expected a number, got {_short(value)}{_text_hint(value)}")
        if not math.isfinite(value):
            raise _fail(source, key, f"must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise _fail(source, key, f"expected a string, got {_short(value)}")
        return value
    raise TypeError(f"unsupported config type {tp!r}")  # a bug in this module, not in the file


def _from_dict(cls, data: dict, source: str, prefix: str = "", default=None):
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in data if k not in names]
    if unknown:
        raise ConfigError(
            f"{source}: unknown key '{prefix}{_short(unknown[0], quote=False)}' "
            f"(known keys of {prefix.rstrip('.') or 'the top level'}: {', '.join(names)})"
        )
    default = cls() if default is None else default
    kwargs = {}
    for name in names:
        if name == "controller" and cls is ExperimentConfig:
            kwargs[name] = _controller(data.get(name, {}), source, getattr(default, name))
        elif name in data:
            kwargs[name] = _convert(data[name], hints[name], prefix + name, source, getattr(default, name))
        else:
            kwargs[name] = copy.deepcopy(getattr(default, name))
    try:
        return cls(**kwargs)
    except ConfigError as exc:  # a spec used as a section (safety) checks its own values
        raise ConfigError(f"{source}: {exc}") from None


def _controller(data: Any, source: str, default) -> ControllerConfig:
    """The tagged union: ``type`` picks the dataclass; another controller's key is named as such."""
    if not isinstance(data, dict):
        raise _fail(source, "controller", f"expected a mapping, got {type(data).__name__}")
    kind = data.get("type", default.type)
    if kind not in _CONTROLLERS:
        raise _fail(source, "controller.type", f"must be one of {', '.join(map(repr, PRESETS))}, got {_short(kind)}")
    cls = _CONTROLLERS[kind]
    own = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in own:
            owners = [k for k, c in _CONTROLLERS.items() if key in {f.name for f in dataclasses.fields(c)}]
            if owners:
                raise ConfigError(
                    f"{source}: controller.{key} belongs to the {' and '.join(map(repr, owners))} "
                    f"controller, not {kind!r} (keys of {kind!r}: {', '.join(sorted(own))})"
                )
    return _from_dict(cls, data, source, "controller.", default if isinstance(default, cls) else None)


def config_from_dict(data: dict | None, source: str = "<dict>") -> ExperimentConfig:
    """Validate a plain mapping (e.g. parsed YAML) into an :class:`ExperimentConfig`."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the top level must be a mapping of keys, got {type(data).__name__}")
    return _from_dict(ExperimentConfig, data, source).validate(source)


def config_to_dict(cfg) -> dict:
    """The configuration as plain data (for YAML, checkpoints and TensorBoard hparams)."""
    return dataclasses.asdict(cfg)


def preset_path(name: str, robot: str = "puma560") -> Path:
    """Path of a bundled preset: ``configs/<robot>/<name>.yaml`` (``name`` a controller type)."""
    return Path(str(resources.files("torch_nnosc.configs") / robot / f"{name}.yaml"))


# --- strict YAML -------------------------------------------------------------------------------
class _StrictLoader(yaml.SafeLoader):
    """Safe YAML without aliases (no billion-laughs expansion) and without duplicate keys, reading
    numbers as YAML 1.2 does: ``1e-5`` and ``1e6`` are floats (YAML 1.1 reads them as text)."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, "aliases (*name) are not allowed in a config", event.start_mark
            )
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {_short(key)}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)


_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _yaml_error(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return f"{where}{str(problem)[:_MAX_TEXT]}"


def read_yaml(path: Path, what: str = "config file") -> Any:
    """Parse a YAML file strictly; a syntax error names the file and the line in one line."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the {what} ({getattr(exc, 'strerror', None) or exc})") from None
    if not text.strip():
        raise ConfigError(f"{path}: the {what} is empty")
    try:
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({_yaml_error(exc)})") from None


def apply_overrides(data: dict, overrides: list[str] | None, source: str = "--set") -> dict:
    """Apply ``KEY=VALUE`` overrides (dotted keys, YAML values) to a raw mapping, in place."""
    if isinstance(overrides, (str, bytes)) or not isinstance(overrides, (list, tuple, type(None))):
        raise ConfigError(
            f"{source}: overrides must be a list of KEY=VALUE strings, got {type(overrides).__name__} "
            f"{_short(overrides)} (a single override: [{_short(overrides)}])"
        )
    for item in overrides or []:
        if not isinstance(item, str):
            raise ConfigError(f"{source}: each override must be a KEY=VALUE string, got {type(item).__name__}")
        if "=" not in item:
            raise ConfigError(f"{source}: expected KEY=VALUE, got {_short(item)}")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key or any(not part for part in key.split(".")):
            raise ConfigError(f"{source}: empty key in {_short(item)}")
        try:
            value = yaml.load(text, Loader=_StrictLoader) if text.strip() else None  # noqa: S506
        except yaml.YAMLError as exc:
            raise ConfigError(f"{source}: {key}: cannot parse value {_short(text)} ({_yaml_error(exc)})") from None
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"{source}: {key}: {part!r} is not a section")
            node = child
        node[parts[-1]] = value
    return data


def _preset_file(name: str, robot: str) -> Path | None:
    """The preset ``name`` (a controller type, or ``robot/type``) of ``robot``; a robot of the
    user's own (a model path) starts from the PUMA 560's presets."""
    if "/" in name and name.split("/", 1)[0] in ROBOTS:
        robot, name = name.split("/", 1)
    if robot not in ROBOTS:
        robot = "puma560"
    if name in PRESETS:
        path = preset_path(name, robot)
        return path if path.is_file() else None
    return None


def load_config(
    path: str | Path | None = None, overrides: list[str] | None = None, robot: str | None = None
) -> ExperimentConfig:
    """Load a YAML config (a file, or a preset: a controller type, optionally ``robot/type``) with
    overrides; ``robot`` picks the robot (and, for a preset name, that robot's preset)."""
    if robot is not None:
        from torch_nnosc.model.robot import robot_path

        robot_path(robot)  # an embedded robot's name or a model file: refused here, typed, not at the first run
    robot_name = robot or "puma560"
    user_file = False  # a file of the user's (not a preset): it may name another robot than --robot
    if path is None:
        data, source = {}, "<defaults>"
        default_preset = _preset_file("nn_observer", robot) if robot is not None and robot in ROBOTS else None
        if default_preset is not None:
            data, source = read_yaml(default_preset), str(default_preset)
    else:
        p = Path(path)
        preset = None if p.is_file() else _preset_file(str(path), robot_name)
        if preset is not None:
            p = preset
        elif not p.is_file():
            raise ConfigError(
                f"config file not found: {_short(path, quote=False)} (presets: {', '.join(PRESETS)}, "
                f"for the robots {', '.join(ROBOTS)})"
            )
        data, source, user_file = read_yaml(p), str(p), preset is None
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the top level must be a mapping of keys, got {type(data).__name__}")
    data = copy.deepcopy(data)
    if robot is not None:
        section = data.setdefault("robot", {})
        if not isinstance(section, dict):
            raise ConfigError(f"{source}: robot: expected a mapping")
        if user_file:
            _say_other_robot(source, section.get("model"), robot)
        section["model"] = robot
    if robot is not None and robot not in ROBOTS and not user_file:
        data = _preset_fitted_to_arm(data, robot, source, overrides)
    data = apply_overrides(data, overrides)
    if overrides:
        source = f"{source} with --set {_short(' '.join(overrides), quote=False)}"
    return config_from_dict(data, source)


def _preset_fitted_to_arm(data: dict, model: str, source: str, overrides: list[str] | None) -> dict:
    """A preset for a robot that has none of its own: the adaptation and posture gains scaled to the
    arm's inertia (:mod:`torch_nnosc.control.arm_gains`), said in one line. The arm is the one the
    ``--set`` keys describe (``robot.ee_site``, ``plant.control_period``); the keys themselves are
    applied after, so a ``--set`` of a scaled gain keeps the user's value."""
    from torch_nnosc.control.arm_gains import arm_scaling
    from torch_nnosc.model.robot import load_robot

    preset = config_from_dict(apply_overrides(copy.deepcopy(data), overrides), source)
    robot = load_robot(model, preset.robot.ee_site)
    scaling = arm_scaling(robot, preset.plant.control_period)
    if not scaling.changes:
        return data
    data = copy.deepcopy(data)
    if preset.controller.type != "lagrangian":
        networks = data.setdefault("networks", {})
        for term in _TERMS:
            rows = getattr(preset.networks, term).F_rows or [1.0] * 6
            networks.setdefault(term, {})["F_rows"] = [float(v) for v in np.asarray(rows) * scaling.rows]
    if robot.is_redundant:
        ns = data.setdefault("controller", {}).setdefault("null_space", {})
        for key in ("Kp", "Kv"):
            base = getattr(preset.controller.null_space, key)
            if isinstance(base, PerRobot):
                continue  # a per-robot study's own values
            ns[key] = [
                float(v) for v in np.broadcast_to(np.asarray(base, dtype=float), (robot.n_dof,)) * scaling.joints
            ]
    log.info(scaling.summary(robot.name, networks=preset.controller.type != "lagrangian"))
    return data


def _say_other_robot(source: str, model: object, robot: str) -> None:
    """One warning when ``--robot`` replaces the robot a config file names: its gains were chosen for
    that arm (a tuned ``best.yaml``, for one), not for this one."""
    if model is None or model == robot:
        return
    try:
        if Path(str(model)).resolve() == Path(robot).resolve():
            return
    except OSError:
        pass
    log.warning(
        "%s names robot.model %s; --robot %s replaces it, keeping gains that were chosen for %s",
        source,
        _short(model, quote=False),
        _short(robot, quote=False),
        _short(model, quote=False),
    )


# --- validation -------------------------------------------------------------------------------
def _gain_values(value) -> list[float]:
    if isinstance(value, PerRobot):
        out = []
        for v in (value.per_robot or []) + ([value.value] if value.value is not None else []):
            out.extend(v if isinstance(v, list) else [v])
        return out
    return value if isinstance(value, list) else [value]


def _positive(source, key, value, allow_zero=False):
    for v in _gain_values(value):
        if not (v >= 0 if allow_zero else v > 0):
            raise _fail(source, key, f"must be {'non-negative' if allow_zero else 'positive'}, got {_short(value)}")


def _vec6(source, key, value):
    values = value.per_robot if isinstance(value, PerRobot) and value.per_robot else [value]
    for v in values:
        if isinstance(v, list) and len(v) != 6:
            raise _fail(source, key, f"needs one value or six [x, y, z, rx, ry, rz], got {len(v)}")
    _positive(source, key, value)


def _at_least(source, key, value, minimum, maximum=None):
    if value < minimum or (maximum is not None and value > maximum):
        upper = f" and <= {maximum}" if maximum is not None else ""
        raise _fail(source, key, f"must be >= {minimum}{upper}, got {value}")


_MAX_HIDDEN = MAX_HIDDEN
_MAX_BATCH = 1 << 20
_MAX_WEIGHT_BYTES = 8 << 30
_MAX_SUBSTEPS = 10_000  # physics steps per control period
# what a run holds in memory, measured on the PUMA 560 (rounded up): per robot the MuJoCo data and the
# controller's state (~250 KiB), per control step the trajectory's targets (~3 KiB), per robot and step
# the recorded errors and tool positions, per robot and recorded step the torques and weight norms
_BYTES_PER_ROBOT = 320 << 10
_BYTES_PER_STEP = 4 << 10
_BYTES_PER_ROBOT_STEP = 48
_BYTES_PER_ROBOT_RECORD = 160


def run_memory_bytes(cfg: ExperimentConfig) -> int:
    """About how many bytes one run of ``cfg`` (a pass or the measured run) needs, weights included."""
    n, r, lg = cfg.networks, cfg.run, cfg.logging
    steps = int(cfg.warmup.seconds / cfg.plant.control_period) + 1
    weights = n.hidden * 8 * (4 * 13 + 2 * 12 + 2 * 36 + 2 * 6 + 12) if cfg.controller.type != "lagrangian" else 0
    per_robot = _BYTES_PER_ROBOT + 2 * weights + steps * _BYTES_PER_ROBOT_STEP
    per_robot += (steps // lg.stride + 1) * _BYTES_PER_ROBOT_RECORD
    return r.batch_size * per_robot + steps * _BYTES_PER_STEP


def _validate(cfg: ExperimentConfig, source: str) -> None:
    """Every check of a loaded config, section by section; the first that fails raises, naming the key."""
    if not cfg.name or "/" in cfg.name or cfg.name in (".", ".."):
        raise _fail(source, "name", f"must be a plain folder name, got {_short(cfg.name)}")
    period = cfg.plant.control_period
    _validate_controller(source, cfg.controller, period)
    _validate_networks(source, cfg.networks)
    _validate_plant(source, cfg.plant)
    _validate_trajectory(source, cfg.trajectory, period)
    _validate_warmup(source, cfg.warmup, period)
    _validate_payload(source, cfg.plant, cfg.warmup)
    _validate_identify(source, cfg.identify, period)
    _validate_run(source, cfg.logging, cfg.run)
    _validate_size(source, cfg)
    _validate_stability(source, cfg)
    _validate_online(source, cfg)


def _validate_controller(source: str, c: ControllerConfig, period: float) -> None:
    """The gains of ``controller`` (six-vectors where task-space), its velocity filter below Nyquist,
    its null-space posture term and the singular-value floor."""
    for key in ("lambda_1", "lambda_2", "l_D", "xdot_max", "lam", "Kp", "Kv"):
        if hasattr(c, key):
            _vec6(source, f"controller.{key}", getattr(c, key))
    if isinstance(c, (FilteredControllerConfig, LagrangianControllerConfig)):
        _positive(source, "controller.filter_cutoff_hz", c.filter_cutoff_hz)
        if max(_gain_values(c.filter_cutoff_hz)) >= 0.5 / period:
            raise _fail(
                source,
                "controller.filter_cutoff_hz",
                f"must be below the Nyquist frequency {0.5 / period:g} Hz",
            )
        if c.filter_order not in (1, 2, 3):
            raise _fail(source, "controller.filter_order", f"must be 1, 2 or 3, got {c.filter_order}")
    ns = c.null_space
    for key in ("Kp", "Kv"):
        _positive(source, f"controller.null_space.{key}", getattr(ns, key), allow_zero=True)
    _positive(source, "controller.null_space.filter_cutoff_hz", ns.filter_cutoff_hz)
    if ns.filter_order not in (1, 2, 3):
        raise _fail(source, "controller.null_space.filter_order", f"must be 1, 2 or 3, got {ns.filter_order}")
    _positive(source, "controller.min_singular_value", c.min_singular_value)


def _validate_networks(source: str, n: NetworksConfig) -> None:
    """The networks' size and shared settings, then each network's gains and row/column scalings."""
    _at_least(source, "networks.hidden", n.hidden, 1, _MAX_HIDDEN)
    _at_least(source, "networks.seed", n.seed, 0)
    for key in ("slope", "init_scale", "task_velocity_scale", "joint_velocity_scale", "kappa"):
        _positive(source, f"networks.{key}", getattr(n, key))
    for term in _TERMS:
        tc: TermConfig = getattr(n, term)
        for key in ("F", "G", "W_bound", "V_bound"):
            _positive(source, f"networks.{term}.{key}", getattr(tc, key))
        if tc.kappa is not None:
            _positive(source, f"networks.{term}.kappa", tc.kappa)
        for key in ("F_rows", "F_cols"):
            v = getattr(tc, key)
            if v is not None:
                if len(v) != 6:
                    raise _fail(source, f"networks.{term}.{key}", f"needs six values, got {len(v)}")
                _positive(source, f"networks.{term}.{key}", v)
        if tc.F_cols is not None and term in ("g", "tau"):
            raise _fail(source, f"networks.{term}.F_cols", "applies to the matrix networks M and B only")


def _validate_plant(source: str, p: PlantConfig) -> None:
    """The control period, the physics step (at most ``_MAX_SUBSTEPS`` per period) and the plant's
    non-negative settings."""
    _positive(source, "plant.control_period", p.control_period)
    if p.timestep is not None:
        _positive(source, "plant.timestep", p.timestep)
        if p.control_period / p.timestep > _MAX_SUBSTEPS:
            raise _fail(
                source,
                "plant.timestep",
                f"{p.timestep:g} s is {p.control_period / p.timestep:.3g} physics steps per control period "
                f"(plant.control_period {p.control_period:g} s); at most {_MAX_SUBSTEPS}",
            )
    for key in ("friction_smoothing", "noise_std", "payload_mass", "payload_at"):
        _positive(source, f"plant.{key}", getattr(p, key), allow_zero=True)
    _at_least(source, "plant.seed", p.seed, 0)
    if p.threads is not None:
        _at_least(source, "plant.threads", p.threads, 0, 1024)


_MIN_PATH_PERIODS = 20  # control periods per period of the path: fewer cannot be tracked, nor checked


def _validate_trajectory(source: str, t: TrajectoryConfig, control_period: float) -> None:
    """The path's sizes and times (a period of at least ``_MIN_PATH_PERIODS`` control periods), and
    its three-vectors."""
    for key in ("size", "period", "check_dt"):
        _positive(source, f"trajectory.{key}", getattr(t, key))
    if t.period < _MIN_PATH_PERIODS * control_period:
        raise _fail(
            source,
            "trajectory.period",
            f"{t.period:g} s is shorter than {_MIN_PATH_PERIODS} control periods "
            f"({_MIN_PATH_PERIODS * control_period:g} s)",
        )
    _positive(source, "trajectory.ramp", t.ramp, allow_zero=True)
    for key in ("center_offset", "displacement"):
        if len(getattr(t, key)) != 3:
            raise _fail(source, f"trajectory.{key}", "needs three values [x, y, z] in metres")


def _validate_warmup(source: str, w: WarmupConfig, period: float) -> None:
    """The number of passes and a pass length of at least ten control periods and at most 1e6 s."""
    _at_least(source, "warmup.passes", w.passes, 0, 100_000)
    _positive(source, "warmup.seconds", w.seconds)
    if w.seconds < 10 * period:
        raise _fail(
            source,
            "warmup.seconds",
            f"{w.seconds:g} s is too short to measure: at least ten control periods ({10 * period:g} s)",
        )
    if w.seconds > 1e6:
        raise _fail(source, "warmup.seconds", f"must be <= 1e6 s, got {w.seconds:g}")


def _validate_payload(source: str, p: PlantConfig, w: WarmupConfig) -> None:
    """A payload is picked up inside the run, or it is never there."""
    if p.payload_mass > 0 and p.payload_at >= w.seconds:
        raise _fail(
            source,
            "plant.payload_at",
            f"{p.payload_at:g} s is not inside the run of warmup.seconds = {w.seconds:g} s: the payload of "
            f"{p.payload_mass:g} kg would never be picked up",
        )


def _validate_identify(source: str, ident: IdentifyConfig, period: float) -> None:
    """Distinct paths, the refit's settings, a run that keeps rows after ``drop_seconds`` and a
    low-pass below Nyquist."""
    if not ident.paths or len(set(ident.paths)) != len(ident.paths):
        raise _fail(source, "identify.paths", f"needs one or more distinct trajectory shapes, got {ident.paths}")
    for key in ("seconds", "cutoff_hz", "g_init_scale", "tau_init_scale", "sign_gain"):
        _positive(source, f"identify.{key}", getattr(ident, key))
    for key in ("drop_seconds", "ridge", "constraint_weight"):
        _positive(source, f"identify.{key}", getattr(ident, key), allow_zero=True)
    if ident.seconds > 1e5:
        raise _fail(source, "identify.seconds", f"must be <= 1e5 s per logged run, got {ident.seconds:g}")
    if ident.drop_seconds >= ident.seconds:
        raise _fail(source, "identify.drop_seconds", f"{ident.drop_seconds:g} s leaves nothing of {ident.seconds:g} s")
    if ident.cutoff_hz >= 0.5 / period:
        raise _fail(source, "identify.cutoff_hz", f"must be below the Nyquist frequency {0.5 / period:g} Hz")
    _at_least(source, "identify.decimate", ident.decimate, 1, 10_000)
    _at_least(source, "identify.seed", ident.seed, 0)


def _validate_online(source: str, cfg: ExperimentConfig) -> None:
    """The online durations are positive, the loop thread's settings in range (the safety section
    checked itself when it was built: :class:`SafetySpec`)."""
    o = cfg.online
    for key in ("seconds", "move_speed", "move_angular_speed", "measure_seconds"):
        _positive(source, f"online.{key}", getattr(o, key))
    for key in ("hold_seconds", "min_move_seconds", "stop_seconds"):
        _positive(source, f"online.{key}", getattr(o, key), allow_zero=True)
    if o.cpu is not None:
        _at_least(source, "online.cpu", o.cpu, 0, 4095)
    if o.priority is not None:
        _at_least(source, "online.priority", o.priority, 1, 99)
    if o.spin_us is not None:
        _at_least(source, "online.spin_us", o.spin_us, 0.0, 1e6)


def _validate_run(source: str, lg: LoggingConfig, r: RunConfig) -> None:
    """The logging strides, the batch size, the threads, the divergence bound, the saturation limit and
    the device."""
    _at_least(source, "logging.stride", lg.stride, 1)
    _at_least(source, "logging.model_stride", lg.model_stride, 0)
    _at_least(source, "run.batch_size", r.batch_size, 1, _MAX_BATCH)
    _at_least(source, "run.threads", r.threads, 1, 1024)
    _positive(source, "run.divergence_bound_m", r.divergence_bound_m)
    if not 0.0 <= r.saturation_limit <= 1.0:  # NaN fails this too
        raise _fail(
            source,
            "run.saturation_limit",
            f"must be a share of the steps in [0, 1] (0.05: 5 %; 1 turns the check off), "
            f"got {_short(r.saturation_limit)}",
        )
    _check_device(source, r.device)


def _validate_size(source: str, cfg: ExperimentConfig) -> None:
    """Refuse a run this machine could not hold (the weights alone, then the whole run) before anything
    is allocated."""
    n, r = cfg.networks, cfg.run
    weight_bytes = r.batch_size * n.hidden * 8 * (4 * 13 + 2 * 12 + 2 * 36 + 2 * 6 + 12)  # ~W and V of all four
    if weight_bytes > _MAX_WEIGHT_BYTES:
        raise _fail(
            source,
            "networks.hidden",
            f"{n.hidden} hidden nodes for {r.batch_size} robots need about {weight_bytes / 2**30:.0f} GiB of weights",
        )
    try:
        check_memory(
            run_memory_bytes(cfg),
            f"a run of {r.batch_size} robots with {n.hidden} hidden nodes over {cfg.warmup.seconds:g} s at "
            f"{cfg.plant.control_period:g} s per step",
        )
    except ConfigError as exc:
        raise _fail(source, "run.batch_size, networks.hidden, warmup.seconds", str(exc)) from None


def _validate_stability(source: str, cfg: ExperimentConfig) -> None:
    """The forward-Euler products of the config's gains, checked by ``run.stability_policy``."""
    try:
        check_stability(config_stability_products(cfg), cfg.run.stability_policy)
    except StabilityError as exc:
        raise StabilityError(f"{source}: {exc}") from None
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def config_stability_products(cfg: ExperimentConfig) -> dict[str, float]:
    """:func:`~torch_nnosc.control.specs.stability_products` of ``cfg``'s networks and observer, worst
    robot of ``run.batch_size``."""
    c = cfg.controller
    return stability_products(
        cfg.plant.control_period,
        cfg.network_spec() if c.type != "lagrangian" else None,
        cfg.observer_gains() if c.type == "nn_observer" else None,
        cfg.run.batch_size,
    )


def _check_device(source: str, device: str) -> None:
    check_device(device, f"{source}: run.device", error=ConfigError)
