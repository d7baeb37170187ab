"""Eq. (6) friction, checked against the formula written out per case (not the vectorised code)."""

import math

import numpy as np
import pytest
import torch

from torch_nnosc.model.friction import friction_torque

VIS, CP, CN, STI, DEC = 0.5, 3.0, 2.0, 1.0, 400.0


def _eq6(v: float) -> float:
    """τ_vis q̇ + [τ_cou(sign) + τ_sti exp(−τ_dec q̇²)] sgn(q̇), with the asymmetric Coulomb level."""
    sgn = (v > 0) - (v < 0)
    coulomb = CP if v >= 0 else CN
    return VIS * v + (coulomb + STI * math.exp(-DEC * v * v)) * sgn


@pytest.mark.parametrize("v", [-2.0, -0.05, -1e-4, 0.0, 1e-4, 0.05, 2.0])
def test_exact_sign_matches_eq6_for_numpy_and_torch(v):
    args = (VIS, CP, CN, STI, DEC)
    got_np = friction_torque(np.array([v]), *(np.array([a]) for a in args))
    got_t = friction_torque(
        torch.tensor([v], dtype=torch.float64), *(torch.tensor([a], dtype=torch.float64) for a in args)
    )
    assert got_np[0] == pytest.approx(_eq6(v), abs=1e-15)
    assert float(got_t[0]) == pytest.approx(_eq6(v), abs=1e-15)


def test_asymmetric_coulomb_level_opposes_the_motion():
    args = (np.zeros(1), np.array([CP]), np.array([CN]), np.zeros(1), np.zeros(1))
    assert friction_torque(np.array([1.0]), *args)[0] == pytest.approx(CP)
    assert friction_torque(np.array([-1.0]), *args)[0] == pytest.approx(-CN)


def test_smoothing_is_a_linear_ramp_below_the_velocity_and_eq6_above():
    args = (np.array([VIS]), np.array([CP]), np.array([CN]), np.array([STI]), np.array([DEC]))
    vs = 0.01
    for v in (0.02, -0.5):
        assert friction_torque(np.array([v]), *args, smoothing_velocity=vs)[0] == pytest.approx(_eq6(v))
    v = 0.004  # inside the ramp: the sgn is replaced by v / vs
    expected = VIS * v + (CP + STI * math.exp(-DEC * v * v)) * (v / vs)
    assert friction_torque(np.array([v]), *args, smoothing_velocity=vs)[0] == pytest.approx(expected)
    assert friction_torque(np.array([0.0]), *args, smoothing_velocity=vs)[0] == 0.0
