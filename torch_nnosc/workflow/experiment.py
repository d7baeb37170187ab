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

Saturation: a run whose commanded torques exceed the limits on ``SATURATION_WARNING`` (10 %) of its
steps or more stays ``status = "ok"`` (it did not diverge: it is finite and within its bound) but is
not reported as plain ok: ``RunMetrics.warnings`` says so, and ``nnosc`` prints it with the pass. A
controller that saturates that often is a bang-bang one (torque chatter between the limits), whatever
its position error; the first pass from zero weights saturates on well under 1 % of its steps.

Payload: when the plant picks up a payload at ``payload_at > 0``, the metrics give the error
level before the step (max ‖e_pos‖ over the second before it), the peak after it, the recovery
time (until ‖e_pos‖ is back within 2× the level for good) and the lasting error (max over the
last trajectory period of the run).
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from torch_nnosc._machine import describe
from torch_nnosc.control.controllers import TaskSpaceController
from torch_nnosc.control.trajectory import Trajectory
from torch_nnosc.errors import NNOSCError
from torch_nnosc.model.dynamics import TaskSpaceDynamics
from torch_nnosc.model.kinematics import Kinematics, rotation_angle
from torch_nnosc.model.linalg import jacobian_inverse_tensor
from torch_nnosc.model.targets import TaskTarget
from torch_nnosc.workflow.build import build_controller, build_plant, build_trajectory
from torch_nnosc.workflow.config import ExperimentConfig, config_to_dict
from torch_nnosc.workflow.logger import NullLogger, RunLogger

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
SATURATION_WARNING = 0.10  # share of saturated steps from which a run is reported with a warning


@dataclass
class RunMetrics:
    """Summary of one run (worst robot of the batch). Errors from the plant's ground truth."""

    status: str = "ok"  # "ok" or "diverged"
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
    warnings: list = field(default_factory=list)  # what makes an "ok" run suspect (saturation), one line each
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
def _collector_off():
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


_MODEL_ROWS = 4096  # model comparisons held (steps × robots) before one batched evaluation


def closed_loop_run(
    plant,
    controller: TaskSpaceController,
    trajectory: Trajectory,
    seconds: float,
    q0=None,
    *,
    logger: RunLogger | None = None,
    step_offset: int = 0,
    stride: int = 10,
    model_stride: int = 0,
    divergence_bound_m: float = 0.1,
    progress: Callable[[int, int, float], None] | None = None,
    progress_every: int = 200,
    on_step: Callable[[int, torch.Tensor], None] | None = None,
) -> RunRecord:
    """Run ``controller`` on ``plant`` along ``trajectory`` for ``seconds`` from ``q0`` at rest.

    Args:
        plant: a :class:`~torch_nnosc.sim.plant.Plant` (or anything with its interface).
        controller: called as ``controller(q_measured, target)``; reset here (weights kept).
        stride: record torques and weight norms (and log) every ``stride`` steps.
        model_stride: compare the networks' ĝx, M̂x with the model every ``model_stride`` steps (0: off).
        divergence_bound_m: a robot whose ‖e_pos‖ exceeds it is marked diverged.
        progress: ``progress(steps_done, steps_total, current ‖e_pos‖ [mm])`` every ``progress_every`` steps.
        on_step: ``on_step(k, q_measured)`` after step ``k``'s control and plant step, with the reading
            the controller was given (a recorder: it may read ``controller.last`` and the plant's torques).
    """
    logger = logger or NullLogger()
    dt = plant.control_period
    n = int(round(seconds / dt))
    B, n_dof = plant.batch_size, plant.robot.n_dof
    t = np.arange(n) * dt
    samples = trajectory.sample(torch.from_numpy(t))
    p_des, R_des = samples.p.numpy(), samples.R
    targets = samples.to(controller.dtype, controller.device)
    # contiguous (1, ...) views, one C call per field (TaskTarget.row per step costs ~30 µs); with the
    # collector on, its passes over the new objects tripled the cost (6.5 against 2.1 µs per step)
    with _collector_off():
        rows = [TaskTarget(*parts) for parts in zip(*(x.unsqueeze(1).unbind(0) for x in targets), strict=True)]
    has_nets = hasattr(controller, "networks")
    model = (
        TaskSpaceDynamics(plant.robot, dtype=torch.float64, check_singular=False)
        if (model_stride and has_nets)
        else None
    )

    p_act = np.full((n, B, 3), np.nan)
    e_pos = np.full((n, B), np.nan)
    e_ori = np.full((n, B), np.nan)
    R_chunk = np.zeros((_CHUNK, B, 3, 3))
    tau_chunk = np.zeros((_CHUNK + 1, B, n_dof))  # row 0: the last command of the previous chunk
    q_chunk = np.zeros((_CHUNK, B, n_dof)) if plant.robot.is_redundant else None
    null_kin = Kinematics(plant.robot) if q_chunk is not None else None
    m = (n + stride - 1) // stride
    stride_t = np.arange(m) * stride * dt
    torque = np.full((m, B, n_dof), np.nan)
    norm_names = controller.networks.weight_norm_names if has_nets else ()
    norm_tags = [f"weights/{name}" for name in norm_names]
    norm_table = np.full((len(norm_names), m, B), np.nan)  # row j: ‖·‖ of norm_names[j] at each recorded step
    k_model = (n + model_stride - 1) // model_stride if model is not None else 0
    model_t = np.arange(k_model) * (model_stride or 1) * dt
    g_rel, M_rel, gt_rel = (np.full((k_model, B), np.nan) for _ in range(3))
    model_at: list[int] = []  # the model steps reached, and the state and estimates at each
    model_samples: dict[str, list[torch.Tensor]] = {name: [] for name in ("q", "qd", "g", "M", "tau")}
    stats = {"sat_rows": np.zeros(B), "max_step": np.zeros(B), "step_ratio": np.zeros(B), "null_dev": 0.0}
    limit = plant.torque_limit
    first_period = int(round(trajectory.period / dt))
    diverged_at = np.full(B, n)  # step at which each robot crossed the bound (n: never)
    q_home = plant.robot.keyframe("home")
    status, message, done = "ok", "", n

    q = plant.reset(q0)
    controller.reset()
    c_dtype, c_device = controller.dtype, controller.device  # fixed for the run; properties cost µs per step
    if n:
        rows[0] = controller._check_target(rows[0])  # the strict path below takes what forward would
        q = q.to(device=c_device, dtype=c_dtype).contiguous()
    wall0 = time.perf_counter()

    def finish_chunk(start: int, stop: int, poses: int | None = None) -> None:
        """Errors, saturation and torque steps of the steps ``start:stop`` (orientation errors of
        ``poses`` steps, default the same), vectorised."""
        c = stop - start
        p = c if poses is None else poses
        if p > 0:
            e_ori[start : start + p] = rotation_angle(
                R_des[start : start + p, None], torch.from_numpy(R_chunk[:p])
            ).numpy()
        if c <= 0:
            return
        live = (start + np.arange(c))[:, None] < diverged_at[None, :]  # (c, B): a diverged robot stops counting
        taus = tau_chunk[1 : c + 1]
        stats["sat_rows"] += ((np.abs(taus) > limit).any(axis=2) & live).sum(axis=0)
        jumps = np.abs(np.diff(tau_chunk[: c + 1], axis=0)) * live[:, :, None]  # (c, B, n): |τ[k] − τ[k−1]|
        first = max(first_period - start, 0)
        if first < c:
            np.maximum(stats["max_step"], jumps[first:].max(axis=(0, 2)), out=stats["max_step"])
            ratio = (jumps[first:] / limit).max(axis=(0, 2))
            np.maximum(stats["step_ratio"], ratio, out=stats["step_ratio"])
        tau_chunk[0] = tau_chunk[c]
        if q_chunk is not None and live.any():  # the posture error's null-space part, (I − J⁺J)(q − q_home)
            qs = torch.from_numpy(q_chunk[:c][live])
            J = null_kin.jacobian(qs)
            J_inv, _ = jacobian_inverse_tensor(J)
            dq = (qs - torch.from_numpy(q_home)).unsqueeze(-1)
            null = dq - J_inv @ (J @ dq)
            stats["null_dev"] = max(stats["null_dev"], float(null.abs().max()))

    def compare_model() -> None:
        """The relative errors of ĝx, M̂x and ĝx + τ̂x at the model steps sampled since the last call,
        against the rigid-body model: one batched evaluation (one per step cost ~4 ms at B = 1)."""
        if not model_at:
            return
        rows_at = np.asarray(model_at)
        q_m, qd_m, gh, Mh, th = (torch.cat(model_samples[name]) for name in model_samples)
        terms = model.terms_tensor(q_m, qd_m)
        shape = (len(rows_at), B)
        g_rel[rows_at] = ((gh - terms.gx).norm(dim=-1) / terms.gx.norm(dim=-1)).view(shape).numpy()
        M_err = (Mh - terms.Mx).flatten(1).norm(dim=-1) / terms.Mx.flatten(1).norm(dim=-1)
        M_rel[rows_at] = M_err.view(shape).numpy()
        both = terms.gx + terms.tau_x
        gt_rel[rows_at] = ((gh + th - both).norm(dim=-1) / both.norm(dim=-1)).view(shape).numpy()
        model_at.clear()
        for samples in model_samples.values():
            samples.clear()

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
                    finish_chunk(chunk_start, k)
                    chunk_start, j = k, 0
                plant.ee_pose_into(p_act[k], R_chunk[j])
                d = p_act[k] - p_des[k]
                err = np.sqrt(np.einsum("bi,bi->b", d, d))
                e_pos[k] = err
                if not (err <= divergence_bound_m).all():  # NaN counts as over
                    new = ~(err <= divergence_bound_m) & (diverged_at == n)
                    if new.any():
                        diverged_at[new] = k
                        worst = float(np.nanmax(err)) if np.isfinite(err).any() else math.inf
                        message = (
                            f"position error {worst * 1e3:.1f} mm exceeds the divergence bound "
                            f"{divergence_bound_m * 1e3:.0f} mm at t = {k * dt:.3f} s (robots "
                            f"{np.flatnonzero(diverged_at < n)[:8].tolist()})"
                        )
                    if (diverged_at < n).all():
                        status, done = "diverged", k
                        break
                try:
                    tau = controller.step_tensor(q, rows[k])
                except NNOSCError as exc:  # a batch of one (or an error without rows): the run stops
                    status, done, message = "diverged", k, f"stopped at t = {k * dt:.3f} s: {exc}"
                    bad = [r for r in (exc.rows or range(B)) if 0 <= r < B]
                    diverged_at[[r for r in bad if diverged_at[r] == n]] = k
                    break
                if controller.held_events != held_seen:  # a robot's step failed: it is held, the others go on
                    held_seen = controller.held_events
                    newly = controller.held_rows.cpu().numpy() & (diverged_at == n)
                    if newly.any():
                        diverged_at[newly] = k
                        message = (
                            f"control step failed at t = {k * dt:.3f} s for robots {np.flatnonzero(newly)[:8].tolist()}"
                        )
                    if (diverged_at < n).all():
                        status, done = "diverged", k
                        break
                q_in = q
                try:
                    q = plant.step(tau)
                except NNOSCError as exc:
                    bad = [r for r in (exc.rows or range(B)) if 0 <= r < B]
                    diverged_at[[r for r in bad if diverged_at[r] == n]] = k
                    if B > 1 and exc.rows and not (diverged_at < n).all():
                        # MuJoCo reset the diverged simulations and stepped the others: go on without them
                        message = f"simulation of robots {exc.rows[:8]} diverged at t = {k * dt:.3f} s"
                        q = plant.measure()
                    else:
                        status, done, message = "diverged", k, f"stopped at t = {k * dt:.3f} s: {exc}"
                        break
                if q.dtype != c_dtype or q.device != c_device:
                    q = q.to(device=c_device, dtype=c_dtype)
                plant.commanded_torque_into(tau_chunk[j + 1])
                if q_chunk is not None:
                    plant.joint_positions_into(q_chunk[j])
                if k % stride == 0:
                    i = k // stride
                    torque[i] = tau_chunk[j + 1]
                    scalars = {"error/pos_mm": float(np.nanmax(err)) * 1e3}
                    if has_nets:
                        now = controller.networks.weight_norms_stacked().detach().cpu().numpy()  # (8, B)
                        norm_table[:, i] = now
                        scalars.update(zip(norm_tags, now.max(axis=1).tolist(), strict=True))
                    logger.scalars(scalars, step_offset + k)
                if model is not None and k % model_stride == 0:  # compared with the model in batches
                    truth, est = plant.ground_truth(), controller.last_terms
                    model_at.append(k // model_stride)
                    for name, value in zip(model_samples, (truth.q, truth.qd, est.g, est.M, est.tau), strict=True):
                        model_samples[name].append(value.detach().to("cpu", torch.float64, copy=True))
                    if len(model_at) * B >= _MODEL_ROWS:
                        compare_model()
                if on_step is not None:
                    on_step(k, q_in)
                if progress is not None and (k % progress_every == 0 or k == n - 1):
                    progress(k + 1, n, float(np.nanmax(err)) * 1e3)
        finally:
            controller.hold_failed_rows = hold_before
    # a break leaves step `done` with a recorded pose but without a torque
    last = n if status == "ok" else done
    finish_chunk(chunk_start, last, min(done + 1, n) - chunk_start if status != "ok" else None)
    compare_model()
    wall = time.perf_counter() - wall0

    # per robot: errors up to its divergence; the log of the ori error at the recorded stride
    valid = np.arange(n)[:, None] < diverged_at[None, :]
    ep, eo = np.where(valid, e_pos, np.nan), np.where(valid, e_ori, np.nan)
    for i in range(0, min(done, n), stride):
        logger.late_scalars({"error/ori_deg": math.degrees(float(np.nanmax(eo[i])))}, step_offset + i)
    metrics = _summarise(ep[:done], eo[:done], first_period)
    metrics.status, metrics.message, metrics.seconds, metrics.wall_seconds = status, message, done * dt, wall
    if status == "ok" and (diverged_at < n).any():
        metrics.status = "diverged"
    metrics.diverged_robots = int((diverged_at < n).sum())
    metrics.saturation_fraction = float(stats["sat_rows"].max() / max(done, 1))
    metrics.max_torque_step = float(stats["max_step"].max())
    metrics.per_robot_saturation_fraction = (stats["sat_rows"] / max(done, 1)).tolist()
    metrics.per_robot_max_torque_step = stats["max_step"].tolist()
    metrics.per_robot_torque_step_ratio = stats["step_ratio"].tolist()
    metrics.per_robot_diverged = (diverged_at < n).tolist()
    if done and metrics.saturation_fraction >= SATURATION_WARNING:
        fractions = stats["sat_rows"] / done
        robots = f" (robots {np.flatnonzero(fractions >= SATURATION_WARNING)[:8].tolist()})" if B > 1 else ""
        metrics.warnings.append(
            f"the commanded torque saturated on {100 * metrics.saturation_fraction:.1f} % of the steps{robots}: "
            "bang-bang torque between the limits rather than tracking (see the gains)"
        )
    if q_chunk is not None:
        metrics.null_space_max_rad = stats["null_dev"]
    payload_at = float(getattr(plant, "payload_at", 0.0))
    if getattr(plant, "payload_mass", 0.0) > 0 and 0 < payload_at < done * dt:
        metrics.payload = _payload_metrics(ep[:done], dt, payload_at, trajectory.period)
    if has_nets:
        metrics.weight_norms = {k: float(v.max()) for k, v in controller.networks.weight_norms().items()}
    if model is not None and np.isfinite(g_rel).any():
        metrics.model_error = {
            "g_rel_mean": float(np.nanmean(g_rel)),
            "g_rel_max": float(np.nanmax(g_rel)),
            "M_rel_mean": float(np.nanmean(M_rel)),
            "M_rel_max": float(np.nanmax(M_rel)),
            "g_plus_tau_rel_mean": float(np.nanmean(gt_rel)),
        }
    # no weight-norm curves when the run stopped before its first recorded step (as before)
    norms = dict(zip(norm_names, norm_table, strict=True)) if min(done, n) > 0 else {}
    return RunRecord(metrics, t, e_pos, e_ori, p_des, p_act, stride_t, torque, norms, model_t, g_rel, M_rel)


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

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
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
        progress=None,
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
        )

    def warmup(
        self,
        passes: int | None = None,
        start_pass: int = 0,
        logger: RunLogger | None = None,
        on_pass: Callable[[int, RunRecord], None] | None = None,
        progress_factory=None,
    ) -> list[RunRecord]:
        """Warm-up passes ``start_pass .. passes-1``; ``on_pass(index, record)`` after each (checkpoints).

        Stops early if a pass diverges. The Lagrangian baseline does not learn; its passes still run.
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
    configs: dict[str, ExperimentConfig], progress_factory=None, report: Callable[[str], None] | None = log.info
) -> dict:
    """Warm up and measure every controller of ``configs`` (name -> config); Table 1 as a dict.

    Returns ``{"controllers": {name: {"max_pos_mm", "max_ori_deg", "rms_pos_mm", "status",
    "payload", "measured": metrics, "passes": [metrics, ...]}}, "paper": PAPER_TABLE1, "machine":
    versions and CPU (:func:`torch_nnosc._machine.describe`), "wall_seconds": s}``.
    Learning controllers get ``warmup.passes`` passes; the Lagrangian baseline (nothing to learn)
    goes straight to its measured run.
    """
    # the maxima depend on the CPU's instruction set (summation order): the file says which one
    out: dict = {"controllers": {}, "paper": PAPER_TABLE1, "machine": describe()}
    wall0 = time.perf_counter()
    for name, cfg in configs.items():
        exp = Experiment(cfg)
        passes = 0 if cfg.controller.type == "lagrangian" else cfg.warmup.passes

        def on_pass(i, rec, _name=name, _passes=passes):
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
            progress_factory=(lambda i, n, _name=name: progress_factory(_name, i, n)) if progress_factory else None,
        )
        diverged = records and records[-1].metrics.status != "ok"
        measured = (
            records[-1]
            if diverged
            else exp.run(progress=progress_factory(name, passes, passes) if progress_factory else None)
        )
        m = measured.metrics
        out["controllers"][name] = {
            **table_row(cfg.controller.type, exp.plant.robot.name, m),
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


def table_row(kind: str, robot: str, m: RunMetrics) -> dict:
    """One controller's entry of a Table 1 result (what :func:`format_table1` prints)."""
    return {
        "type": kind,
        "robot": robot,
        "max_pos_mm": m.max_pos_mm,
        "max_ori_deg": m.max_ori_deg,
        "rms_pos_mm": m.rms_pos_mm,
        "status": m.status,
        "payload": m.payload,
    }


def format_table1(result: dict) -> str:
    """Table 1 (max errors of the measured run) beside the paper's real-robot figures, with the
    payload recovery columns when a payload was picked up."""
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
        flag = "" if r["status"] == "ok" else " (diverged)"
        if not flag and (r.get("measured") or {}).get("warnings"):
            flag = f" (saturated {100 * r['measured']['saturation_fraction']:.0f} %)"
        label = LABELS.get(kind, name) + (f", {r['label']}" if r.get("label") else "")
        row = f"| {label}{flag} | {r['max_pos_mm']:.2f} | {r['max_ori_deg']:.3f} | {r['rms_pos_mm']:.2f} | {ref} |"
        if with_payload:
            p = r.get("payload") or {}
            rec = p.get("recovery_s")
            row += (
                f" {p.get('peak_mm', math.nan):.2f} | {'not recovered' if rec is None else f'{rec:.2f}'} | "
                f"{p.get('lasting_mm', math.nan):.2f} |"
            )
        rows.append(row)
    return "\n".join(rows)
