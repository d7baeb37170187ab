"""Closed-loop runs, warm-up passes and the paper's Table 1 experiment.

A *run* connects a plant and a controller at the control period for T seconds from the start
pose at rest and records, from the plant's **ground truth** (never shown to the controller):
‖e_pos‖ [m] and ‖e_ori‖ (the rotation angle of Rd·Rᵀ) at every step, the desired and the actual
tool position, the commanded torques, saturation, the weight norms ‖Ŵ_p‖, ‖V̂_p‖, and — at a
stride — how far the networks' estimates are from the model (‖ĝx − gx‖/‖gx‖, ‖M̂x − Mx‖/‖Mx‖, and
‖(ĝx + τ̂x) − (gx + τx)‖/‖gx + τx‖, since with identical hidden nodes ĝx and τ̂x learn together).

The loop itself does only what each step needs (controller, plant, one copy of the true tool
pose into a preallocated chunk, the divergence check); errors, saturation and torque steps are
computed a chunk at a time, torques, weight norms and logs at the recording stride.

A *warm-up* is N passes (each a run from the start pose at rest, weights carried over); the
*measured run* follows with the weights learned so far (adaptation on unless configured off).
:func:`run_table1` does that for the three controllers and returns Table 1 next to the paper's.

Divergence never fills a log with NaN: a robot whose ‖e_pos‖ exceeds ``run.divergence_bound_m``
is marked diverged at that time (its metrics stop there); the run stops when every robot has
diverged or when the controller/plant raises (non-finite values, a singular Jacobian), and
reports ``status = "diverged"`` with the time and the reason.

Saturation: a run whose commanded torques exceed the limits on more than ``run.saturation_limit``
(default 5 %) of its steps, and for ``SATURATION_GRACE_S`` (0.25 s) or more in all, reports ``status
= "saturated"``: it is finite and within its bound, but a controller that saturates that often is a
bang-bang one (torque chatter between the limits), whatever its position error, so the run is not
ok. The message names the share, the limit, the robots and the joint that saturated most. Divergence
wins over saturation (``"diverged"``). The grace is for the start from zero weights, which saturates
in one burst of up to 0.14 s (the Panda's presets): in a pass of under 3 s that burst alone is over
5 % of the steps. An ok run past the limit for less than the grace, or past ``SATURATION_WARNING``
(10 %) under a higher limit, carries a ``RunMetrics.warnings`` line. The presets' 60 s first passes
saturate on well under 1 % of their steps (the most, the Panda's nn_filtered: 0.23 %).

Payload: when the plant picks up a payload at ``payload_at > 0``, the metrics give the error
level before the step (max ‖e_pos‖ over the second before it), the peak after it, the recovery
time (until ‖e_pos‖ is back within 2× the level for good) and the lasting error (max over the
last trajectory period of the run).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import gc
import logging
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from torch_nnosc._checks import TensorLike
from torch_nnosc._machine import describe
from torch_nnosc.control.controllers import TaskSpaceController, _NNController
from torch_nnosc.control.trajectory import Trajectory
from torch_nnosc.errors import ConfigError, NNOSCError
from torch_nnosc.model.dynamics import TaskSpaceDynamics
from torch_nnosc.model.kinematics import Kinematics, rotation_angle_tensor
from torch_nnosc.model.linalg import jacobian_inverse_tensor
from torch_nnosc.model.targets import TaskTarget
from torch_nnosc.workflow.build import build_controller, build_plant, build_trajectory
from torch_nnosc.workflow.config import ExperimentConfig, config_to_dict
from torch_nnosc.workflow.logger import NullLogger, RunLogger

if TYPE_CHECKING:
    from torch_nnosc.sim.plant import Plant

Progress = Callable[[int, int, float], None]  # (steps done, steps in all, current ‖e_pos‖ [mm])

__all__ = [
    "RunMetrics",
    "RunRecord",
    "closed_loop_run",
    "Experiment",
    "run_table1",
    "format_table1",
    "PAPER_TABLE1",
    "LABELS",
    "table_row",
]

log = logging.getLogger(__name__)

PAPER_TABLE1 = {  # Soewandito, Oetomo & Ang (2010), Table 1, real PUMA 560
    "lagrangian": {"max_pos_mm": 7.90, "max_ori_deg": 11.16},
    "nn_filtered": {"max_pos_mm": 28.80, "max_ori_deg": 7.83},
    "nn_observer": {"max_pos_mm": 6.80, "max_ori_deg": 6.58},
}
LABELS = {
    "lagrangian": "Lagrangian inverse dynamics",
    "nn_filtered": "NN with filtered velocity",
    "nn_observer": "NN with velocity observer",
}
_CHUNK = 512  # steps of true tool poses held before their errors are computed
SATURATION_LIMIT = 0.05  # default run.saturation_limit: a larger share of saturated steps is not ok
SATURATION_WARNING = 0.10  # share of saturated steps from which an ok run (limit raised) gets a warning
# saturated time [s] a run needs before it is called saturated: the start from zero weights saturates
# in one burst (0.14 s for the Panda's nn_filtered preset, 0.1 s for its nn_observer, 0.03-0.05 s on the
# PUMA's), which is most of the share of a short run but not a bang-bang controller
SATURATION_GRACE_S = 0.25


@dataclass
class RunMetrics:
    """Summary of one run (worst robot of the batch). Errors from the plant's ground truth."""

    status: str = "ok"  # "ok", "saturated" (more saturated steps than saturation_limit) or "diverged"
    message: str = ""
    seconds: float = 0.0  # simulated time completed [s]
    max_pos_mm: float = math.nan
    rms_pos_mm: float = math.nan
    max_ori_deg: float = math.nan
    rms_ori_deg: float = math.nan
    max_pos_mm_after_first_period: float = math.nan
    rms_pos_mm_after_first_period: float = math.nan
    max_ori_deg_after_first_period: float = math.nan
    saturation_fraction: float = 0.0  # share of steps with any joint commanded beyond its torque limit
    saturation_limit: float = SATURATION_LIMIT  # the share above which the run was reported "saturated"
    joint_saturation_fraction: list = field(default_factory=list)  # (n_dof,) each joint's share, worst robot
    max_torque_step: float = 0.0  # largest |τ[k] − τ[k−1]| of the commanded torques after the first period [N m]
    diverged_robots: int = 0  # robots of the batch that crossed the divergence bound
    per_robot_max_pos_mm: list = field(default_factory=list)  # (B,) max ‖e_pos‖ of each robot
    per_robot_saturation_fraction: list = field(default_factory=list)  # (B,) saturation_fraction of each robot
    per_robot_max_torque_step: list = field(default_factory=list)  # (B,) max_torque_step of each robot [N m]
    per_robot_torque_step_ratio: list = field(default_factory=list)  # (B,) max over joints of |Δτ_j| / τ_max,j
    per_robot_diverged: list = field(default_factory=list)  # (B,) whether each robot crossed the bound or failed
    null_space_max_rad: float = math.nan  # redundant arm: max |(I − J⁺J)(q − q_home)| of any joint [rad]
    payload: dict = field(default_factory=dict)  # level_mm, peak_mm, recovery_s, lasting_mm (payload_at > 0)
    weight_norms: dict = field(default_factory=dict)  # final ‖Ŵ_p‖, ‖V̂_p‖
    model_error: dict = field(default_factory=dict)  # g_rel_mean/max, M_rel_mean/max, g_plus_tau_rel_mean
    warnings: list = field(default_factory=list)  # what makes a run suspect beyond its status, one line each
    wall_seconds: float = 0.0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> RunMetrics:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


@dataclass
class RunRecord:
    """Time series of one run; arrays are time-first: ``(n, B)`` or ``(n, B, k)``."""

    metrics: RunMetrics
    t: np.ndarray  # (n,) [s]
    e_pos: np.ndarray  # (n, B) [m]
    e_ori: np.ndarray  # (n, B) [rad]
    p_desired: np.ndarray  # (n, 3) [m]
    p_actual: np.ndarray  # (n, B, 3) [m]
    stride_t: np.ndarray  # (m,) [s]
    torque: np.ndarray  # (m, B, n_dof) [N m], commanded (before saturation)
    weight_norms: dict  # name -> (m, B)
    model_t: np.ndarray  # (k,) [s]
    g_rel: np.ndarray  # (k, B)
    M_rel: np.ndarray  # (k, B)


@contextlib.contextmanager
def _collector_off() -> Iterator[None]:
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


_MODEL_ROWS = 4096  # model comparisons held (steps × robots) before one batched evaluation


def closed_loop_run(
    plant: Plant,
    controller: TaskSpaceController,
    trajectory: Trajectory,
    seconds: float,
    q0: TensorLike | None = None,
    *,
    logger: RunLogger | None = None,
    step_offset: int = 0,
    stride: int = 10,
    model_stride: int = 0,
    divergence_bound_m: float = 0.1,
    progress: Progress | None = None,
    progress_every: int = 200,
    on_step: Callable[[int, torch.Tensor], None] | None = None,
    saturation_limit: float = SATURATION_LIMIT,
) -> RunRecord:
    """Run ``controller`` on ``plant`` along ``trajectory`` for ``seconds`` from ``q0`` at rest.

    Args:
        plant: a :class:`~torch_nnosc.sim.plant.Plant` (or anything with its interface).
        controller: called as ``controller(q_measured, target)``; reset here (weights kept).
        stride: record torques and weight norms (and log) every ``stride`` steps.
        model_stride: compare the networks' ĝx, M̂x with the model every ``model_stride`` steps (0: off).
        divergence_bound_m: a robot whose ‖e_pos‖ exceeds it is marked diverged.
        saturation_limit: a run with a commanded torque beyond a limit on more than this share of its
            steps (worst robot) reports ``status = "saturated"``; in [0, 1], 1 turns the check off.
        progress: ``progress(steps_done, steps_total, current ‖e_pos‖ [mm])`` every ``progress_every`` steps.
        on_step: ``on_step(k, q_measured)`` after step ``k``'s control and plant step, with the reading
            the controller was given (a recorder: it may read ``controller.last`` and the plant's torques).
    """
    if not 0.0 <= saturation_limit <= 1.0:  # NaN too
        raise ConfigError(f"saturation_limit: must be a share in [0, 1], got {saturation_limit!r}")
    logger = logger or NullLogger()
    run = _Run(plant, controller, trajectory, seconds, stride, model_stride, divergence_bound_m, saturation_limit)
    q = run.start(q0)
    wall0 = time.perf_counter()
    run.loop(q, logger, step_offset, progress, progress_every, on_step)
    run.finish()
    wall = time.perf_counter() - wall0
    ep, eo = run.valid_errors()
    run.log_orientation(eo, logger, step_offset)
    return run.record(run.metrics(ep, eo, wall))


class _Run:
    """One closed-loop run of :func:`closed_loop_run`: its targets and buffers (:meth:`__init__`), the
    step loop (:meth:`loop`), what is computed a chunk at a time (:meth:`_finish_chunk`,
    :meth:`_compare_model`) and the summary (:meth:`metrics`, :meth:`record`). The loop itself does
    only what each step needs; everything else happens at a stride, a chunk, or a failure."""

    def __init__(
        self,
        plant: Plant,
        controller: TaskSpaceController,
        trajectory: Trajectory,
        seconds: float,
        stride: int,
        model_stride: int,
        divergence_bound_m: float,
        saturation_limit: float = SATURATION_LIMIT,
    ):
        self.plant, self.controller, self.trajectory = plant, controller, trajectory
        self.stride, self.model_stride, self.bound = stride, model_stride, divergence_bound_m
        self.saturation_limit = saturation_limit
        dt = self.dt = plant.control_period
        n = self.n = int(round(seconds / dt))
        B, n_dof = self.B, self.n_dof = plant.batch_size, plant.robot.n_dof
        self.t = np.arange(n) * dt
        samples = trajectory.sample(torch.from_numpy(self.t))
        self.p_des, self.R_des = samples.p.numpy(), samples.R
        targets = samples.to(controller.dtype, controller.device)
        # contiguous (1, ...) views, one C call per field (TaskTarget.row per step costs ~30 µs); with the
        # collector on, its passes over the new objects tripled the cost (6.5 against 2.1 µs per step)
        with _collector_off():
            self.rows = [TaskTarget(*parts) for parts in zip(*(x.unsqueeze(1).unbind(0) for x in targets), strict=True)]
        nn_controller = controller if isinstance(controller, _NNController) else None  # one with networks
        self.nn_controller = nn_controller
        self.model = (
            TaskSpaceDynamics(plant.robot, dtype=torch.float64, check_singular=False)
            if (model_stride and nn_controller is not None)
            else None
        )
        self.p_act = np.full((n, B, 3), np.nan)
        self.e_pos = np.full((n, B), np.nan)
        self.e_ori = np.full((n, B), np.nan)
        self.R_chunk = np.zeros((_CHUNK, B, 3, 3))
        self.tau_chunk = np.zeros((_CHUNK + 1, B, n_dof))  # row 0: the last command of the previous chunk
        self.q_chunk = np.zeros((_CHUNK, B, n_dof)) if plant.robot.is_redundant else None
        self.null_kin = Kinematics(plant.robot) if self.q_chunk is not None else None
        m = (n + stride - 1) // stride
        self.stride_t = np.arange(m) * stride * dt
        self.torque = np.full((m, B, n_dof), np.nan)
        self.norm_names = nn_controller.networks.weight_norm_names if nn_controller is not None else ()
        self.norm_tags = [f"weights/{name}" for name in self.norm_names]
        self.norm_table = np.full((len(self.norm_names), m, B), np.nan)  # row j: ‖·‖ of norm_names[j] per record
        k_model = (n + model_stride - 1) // model_stride if self.model is not None else 0
        self.model_t = np.arange(k_model) * (model_stride or 1) * dt
        self.g_rel, self.M_rel, self.gt_rel = (np.full((k_model, B), np.nan) for _ in range(3))
        self.model_at: list[int] = []  # the model steps reached, and the state and estimates at each
        self.model_samples: dict[str, list[torch.Tensor]] = {name: [] for name in ("q", "qd", "g", "M", "tau")}
        self.sat_rows, self.max_step, self.step_ratio = np.zeros(B), np.zeros(B), np.zeros(B)
        self.sat_joints = np.zeros((B, n_dof))  # saturated steps of each robot's joints
        self.null_dev = 0.0  # the largest null-space posture deviation [rad]
        self.limit = plant.torque_limit
        self.first_period = int(round(trajectory.period / dt))
        self.diverged_at = np.full(B, n)  # step at which each robot crossed the bound (n: never)
        self.q_home = plant.robot.keyframe("home")
        self.status, self.message, self.done = "ok", "", n
        self.chunk_start = 0

    def start(self, q0: TensorLike | None) -> torch.Tensor:
        """Reset the plant (to ``q0`` at rest) and the controller (weights kept); the first reading."""
        q = self.plant.reset(q0)
        c = self.controller
        c.reset()
        if self.n:
            self.rows[0] = c._check_target(self.rows[0])  # the strict path below takes what forward would
            q = q.to(device=c.device, dtype=c.dtype).contiguous()
        return q

    def loop(
        self,
        q: torch.Tensor,
        logger: RunLogger,
        step_offset: int,
        progress: Progress | None,
        progress_every: int,
        on_step: Callable[[int, torch.Tensor], None] | None,
    ) -> None:
        """The control loop: per step the true pose, the divergence check, the control step, the plant step
        and the commanded torque; the rest at a stride, per chunk or on a failure. Stops when every robot
        has diverged or a step fails for the whole batch (``status``, ``message``, ``done``)."""
        plant, controller, rows, n, B, dt = self.plant, self.controller, self.rows, self.n, self.B, self.dt
        p_act, p_des, e_pos, R_chunk, tau_chunk, q_chunk = (
            self.p_act,
            self.p_des,
            self.e_pos,
            self.R_chunk,
            self.tau_chunk,
            self.q_chunk,
        )
        bound, stride, model, model_stride = self.bound, self.stride, self.model, self.model_stride
        c_dtype, c_device = controller.dtype, controller.device  # fixed for the run; properties cost µs per step
        chunk_start = 0
        held_seen = 0
        hold_before = controller.hold_failed_rows
        controller.hold_failed_rows = B > 1  # one robot's failed step must not stop the others
        # as in a real-time loop: collector passes over the run's many small tensors cost more than steps
        with _collector_off():
            try:
                for k in range(n):
                    j = k - chunk_start
                    if j == _CHUNK:
                        self._finish_chunk(chunk_start, k)
                        chunk_start, j = k, 0
                    plant.ee_pose_into(p_act[k], R_chunk[j])
                    d = p_act[k] - p_des[k]
                    err = np.sqrt(np.einsum("bi,bi->b", d, d))
                    e_pos[k] = err
                    if not (err <= bound).all() and self._over_bound(k, err):  # NaN counts as over
                        break
                    try:
                        tau = controller.step_tensor(q, rows[k])
                    except NNOSCError as exc:  # a batch of one (or an error without rows): the run stops
                        self._stop(k, f"stopped at t = {k * dt:.3f} s: {exc}", exc.rows)
                        break
                    if controller.held_events != held_seen:  # a robot's step failed: it is held, the others go on
                        held_seen = controller.held_events
                        if self._held(k):
                            break
                    q_in = q
                    try:
                        q = plant.step(tau)
                    except NNOSCError as exc:
                        if not self._plant_failed(k, exc):
                            break
                        q = plant.measure()
                    if q.dtype != c_dtype or q.device != c_device:
                        q = q.to(device=c_device, dtype=c_dtype)
                    plant.commanded_torque_into(tau_chunk[j + 1])
                    if q_chunk is not None:
                        plant.joint_positions_into(q_chunk[j])
                    if k % stride == 0:
                        self._record_stride(k, j, err, logger, step_offset)
                    if model is not None and k % model_stride == 0:  # compared with the model in batches
                        self._sample_model(k)
                    if on_step is not None:
                        on_step(k, q_in)
                    if progress is not None and (k % progress_every == 0 or k == n - 1):
                        progress(k + 1, n, float(np.nanmax(err)) * 1e3)
                self.chunk_start = chunk_start
            finally:
                controller.hold_failed_rows = hold_before

    # --- the rare events of the loop -------------------------------------------------------------
    def _over_bound(self, k: int, err: np.ndarray) -> bool:
        """Mark the robots that crossed the divergence bound at step ``k``; True when none is left."""
        n, diverged_at = self.n, self.diverged_at
        new = ~(err <= self.bound) & (diverged_at == n)
        if new.any():
            diverged_at[new] = k
            worst = float(np.nanmax(err)) if np.isfinite(err).any() else math.inf
            self.message = (
                f"position error {worst * 1e3:.1f} mm exceeds the divergence bound "
                f"{self.bound * 1e3:.0f} mm at t = {k * self.dt:.3f} s (robots "
                f"{np.flatnonzero(diverged_at < n)[:8].tolist()})"
            )
        return self._all_diverged(k)

    def _held(self, k: int) -> bool:
        """Mark the robots whose control step failed at step ``k`` (held by the controller); True when
        none is left."""
        newly = self.controller.held_rows.cpu().numpy() & (self.diverged_at == self.n)
        if newly.any():
            self.diverged_at[newly] = k
            self.message = (
                f"control step failed at t = {k * self.dt:.3f} s for robots {np.flatnonzero(newly)[:8].tolist()}"
            )
        return self._all_diverged(k)

    def _plant_failed(self, k: int, exc: NNOSCError) -> bool:
        """Mark the robots whose simulation failed at step ``k``; True when the others go on."""
        self._mark(k, exc.rows)
        if self.B > 1 and exc.rows and not (self.diverged_at < self.n).all():
            # MuJoCo reset the diverged simulations and stepped the others: go on without them
            self.message = f"simulation of robots {exc.rows[:8]} diverged at t = {k * self.dt:.3f} s"
            return True
        self.status, self.done, self.message = "diverged", k, f"stopped at t = {k * self.dt:.3f} s: {exc}"
        return False

    def _all_diverged(self, k: int) -> bool:
        if (self.diverged_at < self.n).all():
            self.status, self.done = "diverged", k
            return True
        return False

    def _stop(self, k: int, message: str, robots: list[int] | None) -> None:
        """The run stops at step ``k`` (before its control or plant step); ``robots`` (None: all) diverged."""
        self.status, self.done, self.message = "diverged", k, message
        self._mark(k, robots)

    def _mark(self, k: int, robots: list[int] | None) -> None:
        B, n, diverged_at = self.B, self.n, self.diverged_at
        bad = [r for r in (robots or range(B)) if 0 <= r < B]
        diverged_at[[r for r in bad if diverged_at[r] == n]] = k

    # --- at a stride ------------------------------------------------------------------------------
    def _record_stride(self, k: int, j: int, err: np.ndarray, logger: RunLogger, step_offset: int) -> None:
        """Step ``k`` (row ``j`` of the chunk) is a recorded one: its torque, weight norms and log."""
        i = k // self.stride
        self.torque[i] = self.tau_chunk[j + 1]
        scalars = {"error/pos_mm": float(np.nanmax(err)) * 1e3}
        if self.nn_controller is not None:
            now = self.nn_controller.networks.weight_norms_stacked().detach().cpu().numpy()  # (8, B)
            self.norm_table[:, i] = now
            scalars.update(zip(self.norm_tags, now.max(axis=1).tolist(), strict=True))
        logger.scalars(scalars, step_offset + k)

    def _sample_model(self, k: int) -> None:
        """Keep the true state and the networks' estimates of step ``k``, compared in batches."""
        assert self.nn_controller is not None  # a model comparison needs networks
        truth, est = self.plant.ground_truth(), self.nn_controller.last_terms
        assert est is not None  # set by the step just taken
        self.model_at.append(k // self.model_stride)
        for name, value in zip(self.model_samples, (truth.q, truth.qd, est.g, est.M, est.tau), strict=True):
            self.model_samples[name].append(value.detach().to("cpu", torch.float64, copy=True))
        if len(self.model_at) * self.B >= _MODEL_ROWS:
            self._compare_model()

    # --- a chunk at a time --------------------------------------------------------------------------
    def _finish_chunk(self, start: int, stop: int, poses: int | None = None) -> None:
        """Errors, saturation and torque steps of the steps ``start:stop`` (orientation errors of
        ``poses`` steps, default the same), vectorised."""
        tau_chunk, q_chunk, limit = self.tau_chunk, self.q_chunk, self.limit
        c = stop - start
        p = c if poses is None else poses
        if p > 0:
            self.e_ori[start : start + p] = rotation_angle_tensor(
                self.R_des[start : start + p, None], torch.from_numpy(self.R_chunk[:p])
            ).numpy()
        if c <= 0:
            return
        live = (start + np.arange(c))[:, None] < self.diverged_at[None, :]  # (c, B): a diverged robot stops counting
        taus = tau_chunk[1 : c + 1]
        over = (np.abs(taus) > limit) & live[:, :, None]  # (c, B, n)
        self.sat_rows += over.any(axis=2).sum(axis=0)
        self.sat_joints += over.sum(axis=0)
        jumps = np.abs(np.diff(tau_chunk[: c + 1], axis=0)) * live[:, :, None]  # (c, B, n): |τ[k] − τ[k−1]|
        first = max(self.first_period - start, 0)
        if first < c:
            np.maximum(self.max_step, jumps[first:].max(axis=(0, 2)), out=self.max_step)
            ratio = (jumps[first:] / limit).max(axis=(0, 2))
            np.maximum(self.step_ratio, ratio, out=self.step_ratio)
        tau_chunk[0] = tau_chunk[c]
        if q_chunk is not None and live.any():  # the posture error's null-space part, (I − J⁺J)(q − q_home)
            assert self.null_kin is not None  # built with q_chunk
            qs = torch.from_numpy(q_chunk[:c][live])
            J = self.null_kin.jacobian(qs)
            J_inv, _ = jacobian_inverse_tensor(J)
            dq = (qs - torch.from_numpy(self.q_home)).unsqueeze(-1)
            null = dq - J_inv @ (J @ dq)
            self.null_dev = max(self.null_dev, float(null.abs().max()))

    def _compare_model(self) -> None:
        """The relative errors of ĝx, M̂x and ĝx + τ̂x at the model steps sampled since the last call,
        against the rigid-body model: one batched evaluation (one per step cost ~4 ms at B = 1)."""
        if not self.model_at:
            return
        assert self.model is not None  # model_at fills only with a model
        rows_at = np.asarray(self.model_at)
        q_m, qd_m, gh, Mh, th = (torch.cat(self.model_samples[name]) for name in self.model_samples)
        terms = self.model.terms_tensor(q_m, qd_m)
        shape = (len(rows_at), self.B)
        self.g_rel[rows_at] = ((gh - terms.gx).norm(dim=-1) / terms.gx.norm(dim=-1)).view(shape).numpy()
        M_err = (Mh - terms.Mx).flatten(1).norm(dim=-1) / terms.Mx.flatten(1).norm(dim=-1)
        self.M_rel[rows_at] = M_err.view(shape).numpy()
        both = terms.gx + terms.tau_x
        self.gt_rel[rows_at] = ((gh + th - both).norm(dim=-1) / both.norm(dim=-1)).view(shape).numpy()
        self.model_at.clear()
        for samples in self.model_samples.values():
            samples.clear()

    # --- after the loop -------------------------------------------------------------------------------
    def finish(self) -> None:
        """The last (partial) chunk and the model comparisons still held."""
        n, done = self.n, self.done
        # a break leaves step `done` with a recorded pose but without a torque
        last = n if self.status == "ok" else done
        self._finish_chunk(self.chunk_start, last, min(done + 1, n) - self.chunk_start if self.status != "ok" else None)
        self._compare_model()

    def valid_errors(self) -> tuple[np.ndarray, np.ndarray]:
        """``(e_pos, e_ori)`` of each robot up to its divergence (NaN after)."""
        valid = np.arange(self.n)[:, None] < self.diverged_at[None, :]
        return np.where(valid, self.e_pos, np.nan), np.where(valid, self.e_ori, np.nan)

    def log_orientation(self, eo: np.ndarray, logger: RunLogger, step_offset: int) -> None:
        """The orientation error at the recorded stride (computed a chunk at a time, so logged late)."""
        for i in range(0, min(self.done, self.n), self.stride):
            logger.late_scalars({"error/ori_deg": math.degrees(float(np.nanmax(eo[i])))}, step_offset + i)

    def metrics(self, ep: np.ndarray, eo: np.ndarray, wall: float) -> RunMetrics:
        """The run's summary from the valid errors ``ep``, ``eo`` (:meth:`valid_errors`)."""
        done, n, dt = self.done, self.n, self.dt
        metrics = _summarise(ep[:done], eo[:done], self.first_period)
        metrics.status, metrics.message, metrics.seconds, metrics.wall_seconds = (
            self.status,
            self.message,
            done * dt,
            wall,
        )
        if self.status == "ok" and (self.diverged_at < n).any():
            metrics.status = "diverged"
        self._robot_metrics(metrics)
        if self.q_chunk is not None:
            metrics.null_space_max_rad = self.null_dev
        payload_at = float(getattr(self.plant, "payload_at", 0.0))
        if getattr(self.plant, "payload_mass", 0.0) > 0 and 0 < payload_at < done * dt:
            metrics.payload = _payload_metrics(ep[:done], dt, payload_at, self.trajectory.period)
        if self.nn_controller is not None:
            metrics.weight_norms = {k: float(v.max()) for k, v in self.nn_controller.networks.weight_norms().items()}
        if self.model is not None and np.isfinite(self.g_rel).any():
            metrics.model_error = {
                "g_rel_mean": float(np.nanmean(self.g_rel)),
                "g_rel_max": float(np.nanmax(self.g_rel)),
                "M_rel_mean": float(np.nanmean(self.M_rel)),
                "M_rel_max": float(np.nanmax(self.M_rel)),
                "g_plus_tau_rel_mean": float(np.nanmean(self.gt_rel)),
            }
        return metrics

    def _robot_metrics(self, metrics: RunMetrics) -> None:
        """Divergence, saturation and torque steps per robot and their worst; a run with a robot that
        saturated on more than ``saturation_limit`` of its steps, for ``SATURATION_GRACE_S`` or more in
        all, becomes ``"saturated"`` (when it did not diverge)."""
        done, diverged = self.done, self.diverged_at < self.n
        metrics.diverged_robots = int(diverged.sum())
        metrics.saturation_fraction = float(self.sat_rows.max() / max(done, 1))
        metrics.saturation_limit = self.saturation_limit
        metrics.joint_saturation_fraction = (self.sat_joints.max(axis=0) / max(done, 1)).tolist()
        metrics.max_torque_step = float(self.max_step.max())
        metrics.per_robot_saturation_fraction = (self.sat_rows / max(done, 1)).tolist()
        metrics.per_robot_max_torque_step = self.max_step.tolist()
        metrics.per_robot_torque_step_ratio = self.step_ratio.tolist()
        metrics.per_robot_diverged = diverged.tolist()
        share = metrics.saturation_fraction
        if not done or share == 0.0:
            return
        past = self.sat_rows / done > self.saturation_limit
        lasting = past & (self.sat_rows * self.dt >= SATURATION_GRACE_S)
        if lasting.any():
            line = self._saturation_line(share, lasting)
            if metrics.status == "ok":
                metrics.status, metrics.message = "saturated", line
            else:  # divergence wins; the saturation may be why
                metrics.warnings.append(line)
        elif past.any() or share >= SATURATION_WARNING:  # a burst too short to count, or a limit raised past 10 %
            metrics.warnings.append(self._saturation_line(share, past | (self.sat_rows / done >= SATURATION_WARNING)))

    def _saturation_line(self, share: float, robots: np.ndarray) -> str:
        """What saturated: the share of the steps against ``run.saturation_limit`` (and the grace), the
        robots (``robots``: a mask), the joint that saturated most, and what to change."""
        limit, done = self.saturation_limit, max(self.done, 1)
        worst = int(np.argmax(self.sat_joints.max(axis=0)))
        names = self.plant.robot.joint_names
        joint = names[worst] if worst < len(names) else f"joint {worst}"
        who = f" (robots {np.flatnonzero(robots)[:8].tolist()})" if self.B > 1 else ""
        seconds = float(self.sat_rows.max()) * self.dt
        against = f"run.saturation_limit = {limit:g} ({100 * limit:g} %)"
        if share <= limit:
            verdict = f"within {against}"
        elif seconds < SATURATION_GRACE_S:
            verdict = (
                f"more than {against} but for {seconds:.3f} s in all, under the {SATURATION_GRACE_S:g} s a run "
                "must saturate to be reported saturated (the start from zero weights saturates in a burst)"
            )
        else:
            verdict = f"more than {against}"
        joint_share = self.sat_joints[:, worst].max() / done
        line = f"the commanded torque saturated on {100 * share:.1f} % of the steps{who}, {verdict}; most on {joint} "
        if seconds < SATURATION_GRACE_S:
            return line + f"({100 * joint_share:.1f} %)"
        return line + (
            f"({100 * joint_share:.1f} %): bang-bang torque between the limits rather than tracking (lower the "
            "gains or raise the torque limits; --set run.saturation_limit=1 turns the check off)"
        )

    def record(self, metrics: RunMetrics) -> RunRecord:
        """The run's time series with ``metrics``."""
        # no weight-norm curves when the run stopped before its first recorded step (as before)
        norms = dict(zip(self.norm_names, self.norm_table, strict=True)) if min(self.done, self.n) > 0 else {}
        return RunRecord(
            metrics,
            self.t,
            self.e_pos,
            self.e_ori,
            self.p_des,
            self.p_act,
            self.stride_t,
            self.torque,
            norms,
            self.model_t,
            self.g_rel,
            self.M_rel,
        )


def _summarise(e_pos: np.ndarray, e_ori: np.ndarray, first_period: int) -> RunMetrics:
    m = RunMetrics()
    if len(e_pos) == 0 or not np.isfinite(e_pos).any():
        return m
    with np.errstate(invalid="ignore"), _quiet_nan():
        m.per_robot_max_pos_mm = (np.nanmax(e_pos, axis=0) * 1e3).tolist()
        m.max_pos_mm = float(np.nanmax(e_pos)) * 1e3
        m.rms_pos_mm = float(np.nanmax(np.sqrt(np.nanmean(e_pos**2, axis=0)))) * 1e3
        m.max_ori_deg = math.degrees(float(np.nanmax(e_ori)))
        m.rms_ori_deg = math.degrees(float(np.nanmax(np.sqrt(np.nanmean(e_ori**2, axis=0)))))
        if len(e_pos) > first_period and np.isfinite(e_pos[first_period:]).any():
            after_p, after_o = e_pos[first_period:], e_ori[first_period:]
            m.max_pos_mm_after_first_period = float(np.nanmax(after_p)) * 1e3
            m.rms_pos_mm_after_first_period = float(np.nanmax(np.sqrt(np.nanmean(after_p**2, axis=0)))) * 1e3
            m.max_ori_deg_after_first_period = math.degrees(float(np.nanmax(after_o)))
    return m


class _quiet_nan:
    """Silence numpy's all-NaN-slice warnings (a robot that diverged at once has none)."""

    def __enter__(self) -> None:
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc: Any) -> None:
        self._ctx.__exit__(*exc)


def _payload_metrics(e_pos: np.ndarray, dt: float, payload_at: float, period: float) -> dict:
    """Recovery after the payload step, worst robot: level before (max over the preceding
    second), peak after, time until ‖e_pos‖ stays within 2× the level, lasting error."""
    k0 = max(int(round(payload_at / dt)), 1)  # at least the first step before it
    before = e_pos[max(0, k0 - int(round(1.0 / dt))) : k0]
    after = e_pos[k0:]
    with _quiet_nan():
        level = np.nanmax(before, axis=0)  # (B,)
        over = ~(after <= 2.0 * level[None, :])  # NaN (a robot that diverged) counts as over
        last_over = np.array(
            [np.flatnonzero(over[:, b]).max() + 1 if over[:, b].any() else 0 for b in range(over.shape[1])]
        )
        recovered = last_over < len(after)  # the error is back within 2x before the run ends
        recovery = np.where(recovered, last_over * dt, np.inf)
        tail = e_pos[max(k0, len(e_pos) - int(round(period / dt))) :]
        return {
            "payload_at_s": payload_at,
            "level_mm": float(np.nanmax(level)) * 1e3,
            "peak_mm": float(np.nanmax(after)) * 1e3,
            "recovery_s": float(recovery.max()) if recovered.all() else None,
            "lasting_mm": float(np.nanmax(tail)) * 1e3,
        }


class Experiment:
    """One configured experiment: the plant, the controller and the validated trajectory.

    The trajectory is checked (workspace, joint limits, singularities) when the experiment is
    built, so a bad path fails before any simulation with a :class:`~torch_nnosc.errors.TrajectoryError`.
    """

    def __init__(
        self, cfg: ExperimentConfig, controller: TaskSpaceController | None = None, batch_size: int | None = None
    ):
        self.cfg = cfg
        torch.set_num_threads(cfg.run.threads)
        self.controller = build_controller(cfg, batch_size) if controller is None else controller
        self.trajectory, self.path = build_trajectory(cfg, self.controller.kinematics)
        self.q0 = self.path.q[0]
        self.plant = build_plant(cfg, self.controller.batch_size)
        self.steps_per_pass = int(round(cfg.warmup.seconds / cfg.plant.control_period))

    def run(
        self,
        seconds: float | None = None,
        logger: RunLogger | None = None,
        step_offset: int = 0,
        progress: Progress | None = None,
        on_step: Callable[[int, torch.Tensor], None] | None = None,
    ) -> RunRecord:
        """One run from the start pose at rest (weights carried over from earlier runs)."""
        lg = self.cfg.logging
        return closed_loop_run(
            self.plant,
            self.controller,
            self.trajectory,
            self.cfg.warmup.seconds if seconds is None else seconds,
            self.q0,
            logger=logger,
            step_offset=step_offset,
            stride=lg.stride,
            model_stride=lg.model_stride,
            divergence_bound_m=self.cfg.run.divergence_bound_m,
            progress=progress,
            on_step=on_step,
            saturation_limit=self.cfg.run.saturation_limit,
        )

    def warmup(
        self,
        passes: int | None = None,
        start_pass: int = 0,
        logger: RunLogger | None = None,
        on_pass: Callable[[int, RunRecord], None] | None = None,
        progress_factory: Callable[[int, int], Progress | None] | None = None,
    ) -> list[RunRecord]:
        """Warm-up passes ``start_pass .. passes-1``; ``on_pass(index, record)`` after each (checkpoints).

        Stops early after a pass that is not ok: one that diverged, or saturated (its weights are finite,
        but a bang-bang pass teaches nothing worth more passes). The Lagrangian baseline does not learn;
        its passes still run.
        """
        passes = self.cfg.warmup.passes if passes is None else passes
        records = []
        for i in range(start_pass, passes):
            progress = progress_factory(i, passes) if progress_factory else None
            rec = self.run(logger=logger, step_offset=i * self.steps_per_pass, progress=progress)
            _log_pass(logger, "pass", i, rec.metrics)
            records.append(rec)
            if on_pass is not None:
                on_pass(i, rec)
            if rec.metrics.status != "ok":
                break
        return records


def _log_pass(logger: RunLogger | None, prefix: str, index: int, m: RunMetrics) -> None:
    if logger is None:
        return
    logger.scalars(
        {
            f"{prefix}/max_pos_mm": m.max_pos_mm,
            f"{prefix}/max_ori_deg": m.max_ori_deg,
            f"{prefix}/rms_pos_mm": m.rms_pos_mm,
            f"{prefix}/saturation_fraction": m.saturation_fraction,
        },
        index,
    )
    logger.flush()


def run_table1(
    configs: dict[str, ExperimentConfig],
    progress_factory: Callable[[str, int, int], Progress | None] | None = None,
    report: Callable[[str], None] | None = log.info,
) -> dict:
    """Warm up and measure every controller of ``configs`` (name -> config); Table 1 as a dict.

    Returns ``{"controllers": {name: {"max_pos_mm", "max_ori_deg", "rms_pos_mm", "status", "message",
    "saturation_fraction", "payload", "failed_pass", "measured": metrics, "passes": [metrics, ...]}},
    "paper": PAPER_TABLE1, "machine": versions and CPU (:func:`torch_nnosc._machine.describe`),
    "wall_seconds": s}``. Learning controllers get ``warmup.passes`` passes; the Lagrangian baseline
    (nothing to learn) goes straight to its measured run.

    A controller whose warm-up pass ``k`` (1-based) diverged or saturated has no measured run: its row
    has ``failed_pass = k``, that pass's status and ``message`` (why), NaN errors and ``measured =
    None`` (the pass's metrics stay in ``passes``); otherwise ``failed_pass`` is ``None``.
    """
    # the maxima depend on the CPU's instruction set (summation order): the file says which one
    out: dict = {"controllers": {}, "paper": PAPER_TABLE1, "machine": describe()}
    wall0 = time.perf_counter()
    for name, cfg in configs.items():
        exp = Experiment(cfg)
        passes = 0 if cfg.controller.type == "lagrangian" else cfg.warmup.passes

        def on_pass(i: int, rec: RunRecord, _name: str = name, _passes: int = passes) -> None:
            if report:
                m = rec.metrics
                report(
                    f"{_name}: pass {i + 1}/{_passes}: max {m.max_pos_mm:.2f} mm / {m.max_ori_deg:.3f} deg, "
                    f"after first period {m.max_pos_mm_after_first_period:.2f} mm, "
                    f"saturated {100 * m.saturation_fraction:.2f} %, status {m.status}"
                    + "".join(f"; WARNING: {w}" for w in m.warnings)
                )

        records = exp.warmup(
            passes,
            on_pass=on_pass,
            progress_factory=functools.partial(progress_factory, name) if progress_factory else None,
        )
        if records and records[-1].metrics.status != "ok":
            # the warm-up stopped at a failed pass: what was measured there is not Table 1's measured run
            out["controllers"][name] = _failed_row(cfg, exp.plant.robot.name, records)
            if report:
                report(f"{name}: no measured run: warm-up pass {len(records)} {records[-1].metrics.status}")
            continue
        m = exp.run(progress=progress_factory(name, passes, passes) if progress_factory else None).metrics
        out["controllers"][name] = {
            **table_row(cfg.controller.type, exp.plant.robot.name, m),
            "failed_pass": None,
            "null_space_max_rad": m.null_space_max_rad,
            "measured": m.to_dict(),
            "passes": [r.metrics.to_dict() for r in records],
            "config": config_to_dict(cfg),
        }
        if report:
            report(
                f"{name}: measured run: max {m.max_pos_mm:.2f} mm / {m.max_ori_deg:.3f} deg, "
                f"saturated {100 * m.saturation_fraction:.2f} %, status {m.status}"
                + "".join(f"; WARNING: {w}" for w in m.warnings)
            )
    out["wall_seconds"] = time.perf_counter() - wall0
    return out


def _failed_row(cfg: ExperimentConfig, robot: str, records: list[RunRecord]) -> dict:
    """The Table 1 entry of a controller whose last warm-up pass failed: that pass's status and why, no
    errors (NaN) and no measured run."""
    last = records[-1].metrics
    k = len(records)  # the warm-up starts at pass 1 and stops at the failed one
    row = table_row(cfg.controller.type, robot, RunMetrics(status=last.status))
    row.update(
        saturation_fraction=last.saturation_fraction,
        message=last.message,  # why (failed_pass says where)
        failed_pass=k,
        null_space_max_rad=math.nan,
        measured=None,
        passes=[r.metrics.to_dict() for r in records],
        config=config_to_dict(cfg),
    )
    return row


def table_row(kind: str, robot: str, m: RunMetrics) -> dict:
    """One controller's entry of a Table 1 result (what :func:`format_table1` prints)."""
    return {
        "type": kind,
        "robot": robot,
        "max_pos_mm": m.max_pos_mm,
        "max_ori_deg": m.max_ori_deg,
        "rms_pos_mm": m.rms_pos_mm,
        "status": m.status,
        "message": m.message,
        "saturation_fraction": m.saturation_fraction,
        "payload": m.payload,
    }


def _cell(value: Any, digits: int) -> str:
    """A table number, or "-" where there is none (NaN: no measured run, or it failed at once)."""
    return f"{value:.{digits}f}" if isinstance(value, (int, float)) and math.isfinite(value) else "-"


def _flag(r: dict) -> str:
    """What the row's label says besides the controller: how it failed, or a saturation warning."""
    share = r.get("saturation_fraction", (r.get("measured") or {}).get("saturation_fraction", 0.0))
    if r.get("failed_pass"):
        return f" ({r['status']} in warm-up pass {r['failed_pass']}: not measured)"
    if r["status"] == "saturated":
        return f" (saturated {100 * share:.0f} %: not ok)"
    if r["status"] != "ok":
        return f" ({r['status']})"
    if (r.get("measured") or {}).get("warnings"):
        return f" (warning: saturated {100 * share:.0f} %)"
    return ""


def format_table1(result: dict) -> str:
    """Table 1 (max errors of the measured run) beside the paper's real-robot figures, with the
    payload recovery columns when a payload was picked up. A row that is not ok says so in its label
    (a warm-up pass that failed: which one, and no numbers)."""
    ctrls = result["controllers"]
    with_payload = any(r.get("payload") for r in ctrls.values())
    head = "| controller | max ‖e_pos‖ (mm) | max ‖e_ori‖ (deg) | RMS ‖e_pos‖ (mm) | paper (mm / deg) |"
    rule = "|---|---|---|---|---|"
    if with_payload:
        head += " payload peak (mm) | recovery (s) | lasting (mm) |"
        rule += "---|---|---|"
    rows = [head, rule]
    for name, r in ctrls.items():
        kind = r.get("type", name)
        paper = PAPER_TABLE1.get(kind, {}) if r.get("robot", "puma560") == "puma560" else {}
        ref = f"{paper['max_pos_mm']:.2f} / {paper['max_ori_deg']:.2f}" if paper else "-"
        label = LABELS.get(kind, name) + (f", {r['label']}" if r.get("label") else "")
        row = (
            f"| {label}{_flag(r)} | {_cell(r['max_pos_mm'], 2)} | {_cell(r['max_ori_deg'], 3)} | "
            f"{_cell(r['rms_pos_mm'], 2)} | {ref} |"
        )
        if with_payload:
            p = r.get("payload") or {}
            rec = p.get("recovery_s")
            recovery = "-" if not p else ("not recovered" if rec is None else f"{rec:.2f}")
            row += f" {_cell(p.get('peak_mm', math.nan), 2)} | {recovery} | {_cell(p.get('lasting_mm', math.nan), 2)} |"
        rows.append(row)
    return "\n".join(rows)
