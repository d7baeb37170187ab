"""The safety layer on its own (no robot, no controller): every rule trips exactly at its limit and
not before, the trip latches, and the limits that shape the command (clamp, rate limit, joint-band
repulsion, fallback) give the values their definitions say.

References: the rules' documented thresholds (strict ``>`` / ``<``), and for the velocity guard a
first-order low-pass at ``velocity_cutoff_hz``: the closed-form response of the backward difference
of a ramp ``q = v t`` (``v (1 − (1 − α)ⁿ)``, ``α = 1 − exp(−2π f_c T)``) and a one-pole filter's
gain ``1 / √(1 + (f / f_c)²)`` on a sine.
"""

import math

import numpy as np
import pytest

from torch_nnosc.errors import ConfigError, NNOSCError, SafetyTrip
from torch_nnosc.hardware.safety import RULES, Flag, SafetyLayer, SafetySpec, flag_names

T = 1e-3  # the nominal period [s]
TORQUE = np.array([10.0, 20.0, 5.0])
LIMITS = np.array([[-1.0, 1.0], [-2.0, 2.0], [-3.0, 0.5]])
# every rule off or far away unless a test sets it
QUIET = dict(
    joint_velocity_limit=None,
    tracking_error_limit=None,
    deadline=None,
    late_ticks=10_000,
    joint_band=0.0,
)


def _layer(gravity_compensated: bool = False, workspace=None, period: float = T, **spec) -> SafetyLayer:
    layer = SafetyLayer(
        SafetySpec(**{**QUIET, **spec}),
        torque_limits=TORQUE,
        joint_limits=LIMITS,
        period=period,
        gravity_compensated=gravity_compensated,
        workspace=workspace,
    )
    return layer


def _q(*values) -> np.ndarray:
    return np.array(values, dtype=np.float64)


Q0 = _q(0.0, 0.0, 0.0)


def _started(**spec) -> SafetyLayer:
    layer = _layer(**spec)
    layer.reset(Q0)
    assert layer.check(0, Q0, 0.0)
    return layer


def _assert_tripped(layer: SafetyLayer, rule: str, tick: int) -> SafetyTrip:
    trip = layer.trip
    assert isinstance(trip, SafetyTrip) and isinstance(trip, NNOSCError)
    assert (trip.rule, trip.tick) == (rule, tick), str(trip)
    assert f"{rule!r}" in str(trip) and f"tick {tick}" in str(trip)
    assert layer.flags & RULES[rule], flag_names(layer.flags)
    return trip


# --- the trip rules -------------------------------------------------------------------------------
def test_deadline_trips_just_over_not_at_or_under():
    layer = _started(deadline=0.02)
    for tick, period in enumerate((0.019999, 0.02, 0.0199999999), start=1):
        assert layer.check(tick, Q0, period), period
        assert layer.trip is None
        assert layer.flags & Flag.LATE  # late (over 1.5 periods) but not over the deadline
    assert not layer.check(4, Q0, 0.020000001)
    trip = _assert_tripped(layer, "deadline", 4)
    assert trip.values["period"] == 0.020000001 and trip.values["limit"] == 0.02


def test_deadline_none_never_trips_but_counts_late():
    layer = _started(deadline=None)
    assert layer.check(1, Q0, 5.0)
    assert layer.trip is None and layer.late_count == 1 and layer.flags & Flag.LATE


def test_late_ticks_trip_only_in_a_row():
    late_limit = 1.5 * T  # late_factor × nominal
    layer = _started(late_ticks=5, late_factor=1.5)
    tick = 1
    for _ in range(3):  # four late periods, then an on-time one: the run starts again
        for _ in range(4):
            assert layer.check(tick, Q0, 2 * T)
            assert layer.flags & Flag.LATE
            tick += 1
        assert layer.check(tick, Q0, late_limit)  # exactly late_factor × nominal is not late
        assert not layer.flags & Flag.LATE
        tick += 1
    assert layer.trip is None and layer.late_count == 12
    for _ in range(4):
        assert layer.check(tick, Q0, 2 * T)
        tick += 1
    assert not layer.check(tick, Q0, 2 * T)  # the fifth in a row
    trip = _assert_tripped(layer, "late_ticks", tick)
    assert trip.values["in_a_row"] == 5 and trip.values["late_over"] == pytest.approx(late_limit)
    assert layer.late_count == 17


def test_late_ticks_of_one_trips_at_the_first_late_period():
    layer = _started(late_ticks=1)
    assert layer.check(1, Q0, 1.5 * T)
    assert not layer.check(2, Q0, 1.5000001 * T)
    _assert_tripped(layer, "late_ticks", 2)


@pytest.mark.parametrize("joint, side", [(0, 0), (0, 1), (1, 0), (2, 1)])
def test_joint_limit_trips_inside_joint_trip_not_at_it(joint, side):
    limit = LIMITS[joint, side]
    inward = 1.0 if side == 0 else -1.0
    trip_at = 0.01
    for depth, trips in ((trip_at, False), (trip_at + 1e-6, False), (trip_at - 1e-6, True), (-0.2, True)):
        layer = _layer(joint_trip=trip_at)
        q = Q0.copy()
        q[joint] = limit + inward * depth  # depth from the limit, inward (negative: beyond it)
        layer.reset(q)
        assert layer.check(0, q, 0.0) is not trips, depth
        if trips:
            trip = _assert_tripped(layer, "joint_limit", 0)
            assert trip.values["joint"] == joint + 1  # 1-based, as a person counts joints
            assert trip.values["q"] == q[joint]
            assert trip.values["limits"] == LIMITS[joint].tolist()
        else:
            assert layer.trip is None


def test_joint_limit_names_the_first_joint_out():
    layer = _layer(joint_trip=0.01)
    q = _q(0.0, 1.995, 0.499)  # joints 2 and 3 both within 0.01 rad of their upper limits
    layer.reset(q)
    assert not layer.check(0, q, 0.0)
    assert layer.trip.values["joint"] == 2


def _ramp_trip_tick(v: float, limit: float, alpha: float) -> int:
    """The first n with v (1 − (1 − α)ⁿ) > limit: the low-passed difference of q = v t."""
    return math.ceil(math.log(1.0 - limit / v) / math.log(1.0 - alpha))


@pytest.mark.parametrize("v, limit", [(4.0, 2.0), (-2.2, 2.0), (0.9, 0.5)])
def test_joint_velocity_guard_on_a_ramp_trips_on_the_predicted_tick(v, limit):
    """q(t) = v t from rest: the low-passed backward difference rises as v (1 − (1 − α)ⁿ), so the
    guard trips on the first tick where that passes the limit, not one before."""
    cutoff = 50.0
    alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * T)
    expected = _ramp_trip_tick(abs(v), limit, alpha)
    assert expected >= 2
    layer = _started(joint_velocity_limit=limit, velocity_cutoff_hz=cutoff)
    for k in range(1, expected):
        q = _q(0.0, v * k * T, 0.0)
        assert layer.check(k, q, T), k
        assert layer.velocity[1] == pytest.approx(v * (1 - (1 - alpha) ** k), rel=1e-9)
    assert not layer.check(expected, _q(0.0, v * expected * T, 0.0), T)
    trip = _assert_tripped(layer, "joint_velocity", expected)
    assert trip.values["joint"] == 2 and trip.values["limit"] == limit
    assert abs(trip.values["qd"]) > limit and math.copysign(1.0, trip.values["qd"]) == math.copysign(1.0, v)


def test_joint_velocity_guard_converges_to_the_ramp_speed_and_never_trips_under_the_limit():
    limit = 2.0
    v = limit * (1 - 1e-6)
    layer = _started(joint_velocity_limit=limit)
    for k in range(1, 501):
        assert layer.check(k, _q(0.0, -v * k * T, 0.0), T)
    np.testing.assert_allclose(layer.velocity, [0.0, -v, 0.0], rtol=1e-9, atol=1e-12)


def test_joint_velocity_guard_uses_the_reported_period():
    """A late tick (the robot moved for 5 periods): the difference is divided by the period reported,
    so a steady ramp stays at its speed across it."""
    v = 1.0
    layer = _started(joint_velocity_limit=1.5)
    t = 0.0
    for k in range(1, 400):
        period = 5 * T if k == 200 else T
        t += period
        assert layer.check(k, _q(v * t, 0.0, 0.0), period), k
        if k > 150:
            assert layer.velocity[0] == pytest.approx(v, rel=1e-6)


@pytest.mark.parametrize("f", [10.0, 50.0])
def test_joint_velocity_guard_is_a_first_order_low_pass(f):
    """q = A sin(2π f t): the guard's estimate settles to an amplitude of A·2πf / √(1 + (f/f_c)²), a
    one-pole low-pass of the true speed (discretisation: within 3 % at 1 kHz)."""
    cutoff, A = 50.0, 0.01
    layer = _started(velocity_cutoff_hz=cutoff)
    est = []
    for k in range(1, 2001):
        assert layer.check(k, _q(A * math.sin(2 * math.pi * f * k * T), 0.0, 0.0), T)
        est.append(layer.velocity[0])
    amplitude = np.max(np.abs(est[1000:]))
    expected = A * 2 * math.pi * f / math.sqrt(1 + (f / cutoff) ** 2)
    assert amplitude == pytest.approx(expected, rel=0.03)


def test_workspace_box_from_the_spec_trips_outside_not_on_its_faces():
    lo, hi = (-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)
    layer = _started(workspace_min=lo, workspace_max=hi)
    tick = 1
    for p in ((0.5, 0.5, 1.0), (-0.5, -0.5, 0.0), (0.0, 0.0, 0.5)):
        assert layer.check(tick, Q0, T, np.array(p)), p
        tick += 1
    assert layer.trip is None
    for p in ((0.5000001, 0.0, 0.5), (0.0, -0.5000001, 0.5), (0.0, 0.0, -1e-7), (0.0, 0.0, 1.0000001)):
        fresh = _started(workspace_min=lo, workspace_max=hi)
        assert not fresh.check(7, Q0, T, np.array(p)), p
        trip = _assert_tripped(fresh, "workspace", 7)
        assert trip.values["p"] == list(p) and trip.values["box"] == [list(lo), list(hi)]


def test_workspace_box_argument_is_used_only_where_the_spec_gives_none():
    box = (np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]))
    layer = _layer(workspace=box)
    layer.reset(Q0)
    assert layer.check(0, Q0, 0.0, np.array([0.9, 0.0, 0.0]))
    assert not layer.check(1, Q0, T, np.array([1.1, 0.0, 0.0]))
    _assert_tripped(layer, "workspace", 1)
    spec_box = _layer(workspace=box, workspace_min=(-2.0, -2.0, -2.0), workspace_max=(2.0, 2.0, 2.0))
    spec_box.reset(Q0)
    assert spec_box.check(0, Q0, 0.0, np.array([1.9, 0.0, 0.0]))  # the spec's box wins
    no_box = _layer()
    no_box.reset(Q0)
    assert no_box.check(0, Q0, 0.0, np.array([1e3, -1e3, 1e3]))  # no box anywhere: no rule


def test_tracking_error_trips_just_over_its_limit():
    layer = _started(tracking_error_limit=0.05)
    p = np.array([0.1, 0.2, 0.3])
    direction = np.array([3.0, 4.0, 12.0]) / 13.0
    assert layer.check(1, Q0, T, p, p + 0.0499 * direction)
    assert layer.check(2, Q0, T, p, p + 0.04999999 * direction)
    assert layer.check(3, Q0, T, None, p + 1.0)  # no tool position yet (the first tick): not checked
    assert not layer.check(4, Q0, T, p, p + 0.0500001 * direction)
    trip = _assert_tripped(layer, "tracking_error", 4)
    assert trip.values["error"] == pytest.approx(0.0500001, rel=1e-9) and trip.values["limit"] == 0.05
    off = _started(tracking_error_limit=None)
    assert off.check(1, Q0, T, p, p + 10.0)


@pytest.mark.parametrize(
    "q, period, p",
    [
        (_q(0.0, math.nan, 0.0), T, None),
        (_q(math.inf, 0.0, 0.0), T, None),
        (_q(0.0, 0.0, -math.inf), T, None),
        (Q0, math.nan, None),
        (Q0, math.inf, None),
        (Q0, T, np.array([0.0, math.nan, 0.0])),
        (Q0, T, np.array([math.inf, 0.0, 0.0])),
    ],
)
def test_non_finite_reading_period_or_tool_position_trips(q, period, p):
    layer = _started(deadline=0.02, workspace_min=(-1, -1, -1), workspace_max=(1, 1, 1))
    assert not layer.check(5, q, period, p, np.zeros(3))
    _assert_tripped(layer, "non_finite", 5)


def test_non_finite_torque_trips_on_the_tick_checked_and_sends_the_fallback():
    layer = _started(gravity_compensated=True)
    layer.check(1, Q0, T)
    layer.command(_q(1.0, 2.0, 3.0), Q0)
    assert layer.check(2, Q0, T)
    out = layer.command(_q(1.0, math.nan, 3.0), Q0)
    trip = _assert_tripped(layer, "non_finite", 2)
    assert math.isnan(trip.values["tau"][1])
    assert layer.flags & Flag.FALLBACK
    np.testing.assert_array_equal(out, 0.0)  # no rate limit set: straight to the zero fallback
    assert not layer.check(3, Q0, T)


def test_controller_trip_latches_like_a_rule():
    layer = _started()
    layer.latch("controller", 9, {"error": "singular"})
    trip = _assert_tripped(layer, "controller", 9)
    assert trip.values == {"error": "singular"} and "singular" in str(trip)
    assert not layer.check(10, Q0, T)


# --- latching and precedence ------------------------------------------------------------------------
def test_the_trip_latches_the_first_rule_and_later_ticks_return_false():
    layer = _started(deadline=0.02, joint_trip=0.01, tracking_error_limit=0.05)
    assert not layer.check(3, Q0, 0.05)
    first = _assert_tripped(layer, "deadline", 3)
    bad_q = _q(0.0, 1.9999, 0.0)  # at a joint limit, late, far off the path
    for tick in range(4, 20):
        assert not layer.check(tick, bad_q, 0.05, np.zeros(3), np.ones(3))
        assert layer.trip is first
        assert not layer.flags & ~Flag.LATE, flag_names(layer.flags)  # no rule bit after its tick
        layer.fallback(bad_q)
        assert layer.flags & Flag.FALLBACK
    assert (first.rule, first.tick) == ("deadline", 3)
    layer.latch("controller", 30, {})
    assert layer.trip is first


AT_LIMIT = _q(0.0, 1.9999, 0.0)  # joint 2 within joint_trip of its upper limit
FAR = np.full(3, 9.0)  # outside the box


@pytest.mark.parametrize(
    "q, period, p, rule",
    [  # a reading that breaks several rules trips the first of the documented order
        (_q(math.nan, 1.9999, 0.0), 1.0, FAR, "non_finite"),
        (AT_LIMIT, 1.0, FAR, "deadline"),  # over the deadline, and late with late_ticks = 1
        (AT_LIMIT, 0.01, FAR, "late_ticks"),  # late, under the deadline
        (AT_LIMIT, T, FAR, "joint_limit"),
        (_q(0.5, 0.0, 0.0), T, FAR, "joint_velocity"),  # 0.5 rad in one tick
        (Q0, T, FAR, "workspace"),  # and far off the path
        (Q0, T, np.full(3, 0.5), "tracking_error"),
    ],
)
def test_rule_precedence_within_a_tick(q, period, p, rule):
    layer = _started(
        deadline=0.02,
        late_ticks=1,
        joint_velocity_limit=2.0,
        workspace_min=(-1, -1, -1),
        workspace_max=(1, 1, 1),
        tracking_error_limit=0.01,
    )
    assert not layer.check(1, q, period, p, np.zeros(3))
    _assert_tripped(layer, rule, 1)


def test_reset_clears_a_trip():
    layer = _started(deadline=0.02)
    assert not layer.check(1, Q0, 1.0)
    layer.reset(Q0)
    assert layer.trip is None and layer.fallback_ticks == 0 and layer.late_count == 0
    assert layer.check(0, Q0, 0.0)


# --- limits that shape the command --------------------------------------------------------------
def test_clamp_at_torque_limits_times_margin():
    layer = _started(torque_margin=0.8)
    cap = TORQUE * 0.8
    out = layer.command(_q(1e6, -1e6, 3.0), Q0)
    np.testing.assert_array_equal(out, [cap[0], -cap[1], 3.0])
    assert layer.flags & Flag.CLAMPED
    layer.check(1, Q0, T)
    out = layer.command(cap * _q(1, -1, 1), Q0)  # exactly at the cap: passes, not flagged
    np.testing.assert_array_equal(out, cap * _q(1, -1, 1))
    assert not layer.flags & Flag.CLAMPED
    layer.check(2, Q0, T)
    np.testing.assert_array_equal(layer.command(_q(-1.0, 2.0, -3.0), Q0), [-1.0, 2.0, -3.0])
    assert layer.flags == 0


def _ramp_to(layer, target, ticks, q=Q0, start_tick=1):
    outs = []
    for k in range(ticks):
        assert layer.check(start_tick + k, q, T)
        outs.append(layer.command(np.asarray(target, float), q).copy())
    return np.array(outs)


def test_rate_limit_steps_at_most_rate_times_period_and_reaches_the_target_exactly():
    rate = 1000.0  # [N m/s]: 1 N m a tick
    step = rate * T
    layer = _started(torque_rate_limit=rate)
    target = _q(4.5, -3.0, 0.25)  # ceil(|jump| / step) = 5, 3 and 1 ticks from zero
    outs = _ramp_to(layer, target, 8)
    steps = np.abs(np.diff(np.vstack([np.zeros(3), outs]), axis=0))
    assert np.all(steps <= step * (1 + 1e-12))
    for j in range(3):
        n = math.ceil(abs(target[j]) / step)
        assert outs[n - 1, j] == target[j], j  # exactly there on tick n
        assert np.all(outs[: n - 1, j] != target[j])  # not before
        np.testing.assert_array_equal(outs[n - 1 :, j], target[j])  # and held
    # a reversal: from (4.5, -3, 0.25) to (-4.5, 3, -0.25) in 9, 6 and 1 ticks
    outs = _ramp_to(layer, -target, 12, start_tick=9)
    steps = np.abs(np.diff(np.vstack([target, outs]), axis=0))
    assert np.all(steps <= step * (1 + 1e-12))
    for j, n in enumerate((9, 6, 1)):
        assert outs[n - 1, j] == -target[j] and (n == 1 or outs[n - 2, j] != -target[j])


def test_rate_limit_flags_only_while_it_cuts():
    layer = _started(torque_rate_limit=1000.0)
    assert layer.check(1, Q0, T)
    layer.command(_q(2.5, 0.0, 0.0), Q0)
    assert layer.flags & Flag.RATE_LIMITED
    for k in (2, 3):
        assert layer.check(k, Q0, T)
        layer.command(_q(2.5, 0.0, 0.0), Q0)
    assert not layer.flags & Flag.RATE_LIMITED  # the third tick's step (0.5) is within the limit


def test_rate_limit_applies_after_the_clamp():
    layer = _started(torque_rate_limit=1000.0, torque_margin=0.5)
    outs = _ramp_to(layer, _q(100.0, 0.0, 0.0), 8)
    np.testing.assert_array_equal(outs[:, 0], [1, 2, 3, 4, 5, 5, 5, 5])  # the cap is 10 × 0.5


@pytest.mark.parametrize("joint, side, depth", [(0, 0, 0.05), (1, 1, 0.03), (2, 0, 0.1), (2, 1, 0.001)])
def test_joint_band_repulsion_is_stiffness_times_depth_away_from_the_limit(joint, side, depth):
    band, stiffness = 0.1, 20.0
    layer = _layer(joint_band=band, joint_band_stiffness=stiffness, joint_trip=0.0)
    q = Q0.copy()
    q[joint] = LIMITS[joint, side] + (band - depth if side == 0 else -(band - depth))
    layer.reset(q)
    assert layer.check(0, q, 0.0)
    tau = _q(0.5, -0.5, 0.25)
    out = layer.command(tau, q)
    expected = tau.copy()
    expected[joint] += stiffness * depth * (1.0 if side == 0 else -1.0)  # pushes back inside
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)
    assert layer.flags & Flag.JOINT_BAND


def test_joint_band_is_zero_outside_the_band_and_at_its_edge():
    layer = _layer(joint_band=0.1, joint_band_stiffness=20.0)
    for q in (Q0, _q(-1.0 + 0.1, 2.0 - 0.1, 0.5 - 0.1)):  # the middle; exactly at the band's inner edges
        layer.reset(q)
        assert layer.check(0, q, 0.0)
        np.testing.assert_array_equal(layer.command(_q(1.0, 2.0, 3.0), q), [1.0, 2.0, 3.0])
        assert not layer.flags & Flag.JOINT_BAND
    off = _layer(joint_band=0.1, joint_band_stiffness=0.0)
    q = _q(-0.95, 0.0, 0.0)
    off.reset(q)
    off.check(0, q, 0.0)
    np.testing.assert_array_equal(off.command(_q(1.0, 2.0, 3.0), q), [1.0, 2.0, 3.0])


def test_joint_band_repulsion_is_clamped_and_rate_limited_with_the_command():
    layer = _layer(joint_band=0.1, joint_band_stiffness=1000.0, torque_rate_limit=2000.0)
    q = _q(-0.95, 0.0, 0.0)  # 0.05 rad deep: 50 N m of repulsion, over joint 1's 10 N m
    layer.reset(q)
    outs = []
    for k in range(8):
        assert layer.check(k, q, T if k else 0.0)
        outs.append(layer.command(np.zeros(3), q)[0])
    np.testing.assert_allclose(outs, [2, 4, 6, 8, 10, 10, 10, 10])


# --- the fallback -----------------------------------------------------------------------------------
def test_fallback_of_a_gravity_compensated_robot_ramps_to_zero_torque():
    rate = 1000.0
    layer = _started(gravity_compensated=True, torque_rate_limit=rate, deadline=0.02, fallback_seconds=0.012)
    last = _ramp_to(layer, _q(3.5, -2.0, 0.5), 5)[-1]
    np.testing.assert_array_equal(last, [3.5, -2.0, 0.5])
    assert not layer.check(6, Q0, 0.05)
    _assert_tripped(layer, "deadline", 6)
    outs = [layer.fallback(Q0).copy()]
    for tick in range(7, 18):
        assert not layer.check(tick, Q0, T)
        outs.append(layer.fallback(Q0).copy())
        assert layer.flags & Flag.FALLBACK
    outs = np.array(outs)
    steps = np.abs(np.diff(np.vstack([last, outs]), axis=0))
    assert np.all(steps <= rate * T * (1 + 1e-12))  # no jump from the last torque
    np.testing.assert_array_equal(outs[:3, 0], [2.5, 1.5, 0.5])
    np.testing.assert_array_equal(outs[3:, :], 0.0)  # zero from the fourth tick on
    np.testing.assert_array_equal(outs[:2, 1], [-1.0, 0.0])


def test_fallback_without_gravity_compensation_is_a_damped_hold_at_the_trip_pose():
    """k (q_trip − q) − d q̇ (nothing was sent before the trip: no feedforward), q̇ the guard's
    estimate; no rate limit here, so the values show raw."""
    k, d = 50.0, 5.0
    layer = _layer(hold_stiffness=k, hold_damping=d, joint_trip=0.01)
    q_start = _q(0.2, 1.98, -0.1)
    layer.reset(q_start)
    assert layer.check(0, q_start, 0.0)
    assert layer.check(1, _q(0.2, 1.985, -0.1), T)  # moving: the q̇ estimate is nonzero
    q_trip = _q(0.2, 1.995, -0.1)  # joint 2 within joint_trip of its upper limit
    assert not layer.check(2, q_trip, T)
    _assert_tripped(layer, "joint_limit", 2)
    for tick, q in enumerate((q_trip, _q(0.21, 1.99, -0.12), _q(0.25, 1.95, -0.2), _q(0.25, 1.95, -0.2)), start=3):
        assert not layer.check(tick, q, T)
        qd = layer.velocity
        expected = np.clip(k * (q_trip - q) - d * qd, -TORQUE, TORQUE)
        np.testing.assert_allclose(layer.fallback(q), expected, rtol=0, atol=1e-12)


def test_fallback_hold_velocity_stays_right_across_a_deadline_trip():
    """A ramp q = v t that goes on through a late tick which trips the deadline: the robot really
    moved for the whole reported period, so the guard's estimate stays v, and the hold's damping
    is −d v (no kick from a difference over two readings divided by one period)."""
    v, k, d = 0.5, 50.0, 5.0
    layer = _started(hold_stiffness=k, hold_damping=d, deadline=0.02)
    t = 0.0
    for tick in range(1, 300):
        t += T
        assert layer.check(tick, _q(v * t, 0.0, 0.0), T)
    t += 0.031
    q_trip = _q(v * t, 0.0, 0.0)
    assert not layer.check(300, q_trip, 0.031)
    _assert_tripped(layer, "deadline", 300)
    for tick in range(301, 320):
        t += T
        q = _q(v * t, 0.0, 0.0)
        assert not layer.check(tick, q, T)
        assert layer.velocity[0] == pytest.approx(v, rel=1e-6), tick
        out = layer.fallback(q)
        assert out[0] == pytest.approx(k * (q_trip[0] - q[0]) - d * v, rel=1e-6, abs=1e-9)


def test_fallback_hold_is_ramped_from_the_last_torque():
    rate = 500.0  # 0.5 N m a tick
    layer = _started(torque_rate_limit=rate, hold_stiffness=50.0, hold_damping=0.0, deadline=0.02)
    last = _ramp_to(layer, _q(4.0, -4.0, 2.0), 10)[-1]
    np.testing.assert_array_equal(last, [4.0, -4.0, 2.0])
    q = _q(0.0, 0.0, 0.0)
    assert not layer.check(11, q, 0.05)
    q_later = _q(0.02, -0.04, 0.0)  # the hold wants (−1, 2, 0) here
    outs = []
    for tick in range(12, 40):
        assert not layer.check(tick, q_later, T)
        outs.append(layer.fallback(q_later).copy())
    outs = np.array(outs)
    steps = np.abs(np.diff(np.vstack([last, outs]), axis=0))
    assert np.all(steps <= rate * T * (1 + 1e-12))
    # the hold on top of the last torque sent: [4, -4, 2] + (-1, 2, 0)
    np.testing.assert_allclose(outs[-1], [3.0, -2.0, 2.0], atol=1e-12)
    assert outs[0, 0] == 3.5 and outs[0, 1] == -3.5  # the first fallback tick moves one step


def test_fallback_of_a_non_finite_reading_is_finite():
    layer = _started(hold_stiffness=50.0)
    assert not layer.check(1, _q(0.0, math.nan, 0.0), T)
    out = layer.fallback(_q(0.0, math.nan, 0.0))
    assert np.all(np.isfinite(out))
    assert not layer.check(2, _q(0.01, 0.0, 0.0), T)
    out = layer.fallback(_q(0.01, 0.0, 0.0))
    assert np.all(np.isfinite(out))
    assert out[0] < 0  # held at the last finite pose (q = 0): pushed back


@pytest.mark.parametrize("seconds, period", [(0.5, 1e-3), (0.3, 1e-3), (0.01, 2e-3), (0.1, 1 / 1000), (0.25, 1 / 500)])
def test_fallback_done_after_fallback_seconds(seconds, period):
    layer = _layer(gravity_compensated=True, fallback_seconds=seconds, period=period)
    layer.reset(Q0)
    layer.latch("controller", 0, {})
    n = round(seconds / period)
    for _ in range(n - 1):
        layer.fallback(Q0)
        assert not layer.fallback_done
    layer.fallback(Q0)
    assert layer.fallback_done and layer.fallback_ticks == n


# --- the spec -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "key, value",
    [
        ("torque_margin", 0.0),
        ("torque_margin", 1.5),
        ("torque_margin", math.nan),
        ("torque_margin", "1"),
        ("torque_margin", True),
        ("torque_rate_limit", 0.0),
        ("torque_rate_limit", -5.0),
        ("torque_rate_limit", math.inf),
        ("joint_band", -0.1),
        ("joint_band_stiffness", -1.0),
        ("joint_trip", math.nan),
        ("joint_velocity_limit", 0.0),
        ("velocity_cutoff_hz", 0.0),
        ("workspace_margin", -0.01),
        ("tracking_error_limit", -1.0),
        ("deadline", 0.0),
        ("deadline", "20ms"),
        ("late_factor", 1.0),
        ("late_factor", 0.5),
        ("late_ticks", 0),
        ("late_ticks", 2.0),
        ("late_ticks", True),
        ("fallback_seconds", -1.0),
        ("hold_stiffness", math.inf),
        ("hold_damping", -0.5),
    ],
)
def test_spec_refuses_bad_values_naming_the_key(key, value):
    with pytest.raises(ConfigError, match=rf"safety\.{key}"):
        SafetySpec(**{key: value})


@pytest.mark.parametrize(
    "lo, hi",
    [
        ((0, 0, 0), None),
        (None, (1, 1, 1)),
        ((0, 0), (1, 1)),
        ((0, 0, math.nan), (1, 1, 1)),
        ((0, 0, 1), (1, 1, 1)),
        ((0, 2, 0), (1, 1, 1)),
    ],
)
def test_spec_refuses_a_bad_workspace_box(lo, hi):
    with pytest.raises(ConfigError, match=r"safety\.workspace_m"):
        SafetySpec(workspace_min=lo, workspace_max=hi)


def test_spec_accepts_zeros_where_a_rule_allows_them_and_none_to_turn_rules_off():
    SafetySpec(joint_band=0.0, joint_trip=0.0, workspace_margin=0.0, fallback_seconds=0.0, hold_damping=0.0)
    SafetySpec(torque_rate_limit=None, joint_velocity_limit=None, tracking_error_limit=None, deadline=None)


def test_layer_refuses_joint_limits_of_the_wrong_shape_and_a_bad_period():
    with pytest.raises(ConfigError, match=r"joint_limits must be \(3, 2\)"):
        SafetyLayer(SafetySpec(), torque_limits=TORQUE, joint_limits=LIMITS[:2], period=T, gravity_compensated=True)
    with pytest.raises(ConfigError, match="period"):
        SafetyLayer(SafetySpec(), torque_limits=TORQUE, joint_limits=LIMITS, period=0.0, gravity_compensated=True)


def test_flag_bits_are_distinct_and_named():
    bits = [Flag.CLAMPED, Flag.RATE_LIMITED, Flag.JOINT_BAND, Flag.LATE, Flag.FALLBACK, *RULES.values()]
    assert len(set(bits)) == len(bits) and all(b & (b - 1) == 0 for b in bits)
    assert flag_names(Flag.LATE | Flag.DEADLINE | Flag.FALLBACK) == ["late", "fallback", "deadline"]
    assert flag_names(0) == []
    for name, bit in RULES.items():
        assert flag_names(bit) == [name]
