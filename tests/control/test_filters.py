"""torch_nnosc.control.filters: backward difference + cascaded first-order low-pass, against the closed-form
step response of the zero-order-hold discretisation."""

import math

import pytest
import torch

from torch_nnosc.control.filters import BackwardDifferenceFilter, filter_alpha, filter_step
from torch_nnosc.errors import ConfigError


def test_starts_at_zero_and_converges_to_the_slope():
    f = BackwardDifferenceFilter(2, 1e-3, cutoff_hz=20.0, order=2)
    slope = torch.tensor([[0.5, -1.5]], dtype=torch.float64)
    out = f(torch.zeros(1, 2, dtype=torch.float64))
    assert float(out.abs().max()) == 0.0
    for k in range(1, 400):
        out = f(slope * k * 1e-3)
    torch.testing.assert_close(out, slope, rtol=1e-6, atol=1e-9)


def test_first_order_step_response_is_exact():
    dt, fc = 1e-3, 10.0
    f = BackwardDifferenceFilter(1, dt, cutoff_hz=fc, order=1)
    alpha = 1 - math.exp(-2 * math.pi * fc * dt)
    f(torch.zeros(1, 1, dtype=torch.float64))
    for k in range(1, 50):
        out = f(torch.full((1, 1), k * dt, dtype=torch.float64))  # unit-slope ramp: velocity step to 1
        assert float(out) == pytest.approx(1 - (1 - alpha) ** k, rel=1e-12)


@pytest.mark.parametrize("order", [2, 3])
def test_cascaded_step_response_is_the_binomial_sum(order):
    """``order`` = n identical sections α / (1 − (1 − α) z⁻¹): the unit-step response is the negative-binomial
    sum y_k = 1 − Σ_{j<n} C(k + n − 1, j) α^j (1 − α)^(k + n − 1 − j)."""
    dt, fc = 1e-3, 15.0
    alpha = 1 - math.exp(-2 * math.pi * fc * dt)
    f = BackwardDifferenceFilter(1, dt, cutoff_hz=fc, order=order)
    f(torch.zeros(1, 1, dtype=torch.float64))
    for k in range(1, 60):
        out = float(f(torch.full((1, 1), k * dt, dtype=torch.float64)))
        trials = k + order - 1
        expected = 1 - sum(math.comb(trials, j) * alpha**j * (1 - alpha) ** (trials - j) for j in range(order))
        assert out == pytest.approx(expected, rel=1e-10, abs=1e-14)


def test_filter_alpha_is_the_zoh_discretisation_per_robot():
    alpha = filter_alpha(torch.tensor([[10.0], [100.0]]), 1e-3)
    assert alpha.shape == (2, 1)
    torch.testing.assert_close(
        alpha[:, 0], torch.tensor([1 - math.exp(-2 * math.pi * f * 1e-3) for f in (10, 100)], dtype=torch.float64)
    )


def test_per_robot_cutoffs_equal_separate_filters():
    q = torch.cumsum(torch.randn(40, 2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1)), 0) * 1e-3
    both = BackwardDifferenceFilter(3, 1e-3, cutoff_hz=[20.0, 80.0], order=2, batch_size=2)
    a = BackwardDifferenceFilter(3, 1e-3, cutoff_hz=20.0, order=2)
    b = BackwardDifferenceFilter(3, 1e-3, cutoff_hz=80.0, order=2)
    for k in range(40):
        out = both(q[k])
        torch.testing.assert_close(out[:1], a(q[k, :1]), rtol=0, atol=1e-15)
        torch.testing.assert_close(out[1:], b(q[k, 1:]), rtol=0, atol=1e-15)


def test_filter_step_is_pure_and_matches_the_module():
    f = BackwardDifferenceFilter(2, 1e-3, cutoff_hz=30.0, order=2)
    q_prev, stages, init = f.q_prev.clone(), f.stages.clone(), f.initialized.clone()
    readings = [torch.tensor([[0.0, 0.1]]).double(), torch.tensor([[0.002, 0.099]]).double()]
    for q in readings:
        qd, q_prev, stages, init = filter_step(q, q_prev, stages, init, f.alpha, f.dt)
        torch.testing.assert_close(f(q), qd, rtol=0, atol=0)
    torch.testing.assert_close(f.stages, stages, rtol=0, atol=0)
    assert bool(init.all()) and float(qd[0, 0]) > 0 > float(qd[0, 1])


def test_validation_and_reset():
    with pytest.raises(ConfigError, match="Nyquist"):
        BackwardDifferenceFilter(6, 1e-3, cutoff_hz=600.0)
    with pytest.raises(ConfigError, match="order"):
        BackwardDifferenceFilter(6, 1e-3, cutoff_hz=20.0, order=4)
    with pytest.raises(ConfigError, match="cutoff_hz must be positive"):
        BackwardDifferenceFilter(6, 1e-3, cutoff_hz=0.0)
    with pytest.raises(ConfigError, match="dt"):
        BackwardDifferenceFilter(6, 0.0, cutoff_hz=20.0)
    f = BackwardDifferenceFilter(1, 1e-3, 20.0)
    f(torch.ones(1, 1, dtype=torch.float64))
    f(2 * torch.ones(1, 1, dtype=torch.float64))
    f.reset()
    assert float(f(torch.full((1, 1), 5.0, dtype=torch.float64))) == 0.0
    assert {"alpha", "q_prev", "stages", "initialized"} <= set(f.state_dict())
