"""torch_nnosc.model.linalg: the Cholesky inverses against torch.linalg.inv / pinv / svdvals."""

import math

import pytest
import torch
from conftest import random_poses

from torch_nnosc.errors import SingularityError
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.linalg import jacobian_inverse_tensor, raise_if_singular, solve, spd_inverse, transpose_solve
from torch_nnosc.model.robot import load_robot

GEN = 123


def _random_jacobians(B: int, n: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(B, 6, n, dtype=torch.float64, generator=gen)


def test_spd_inverse_equals_torch_inverse():
    gen = torch.Generator().manual_seed(GEN)
    X = torch.randn(4, 6, 6, dtype=torch.float64, generator=gen)
    A = X @ X.transpose(1, 2) + 0.1 * torch.eye(6, dtype=torch.float64)
    torch.testing.assert_close(spd_inverse(A), torch.linalg.inv(A), rtol=1e-10, atol=1e-10)


def test_spd_inverse_is_nan_for_a_non_positive_definite_row_only():
    """Row 1 is indefinite, row 2 negative definite: NaN there, exact inverse in row 0, no exception."""
    A = torch.stack(
        [torch.diag(torch.tensor([2.0, 3.0, 4.0])), torch.diag(torch.tensor([1.0, -1.0, 1.0])), -torch.eye(3)]
    ).double()
    out = spd_inverse(A)
    torch.testing.assert_close(out[0], torch.linalg.inv(A[0]))
    assert bool(torch.isnan(out[1]).all()) and bool(torch.isnan(out[2]).all())


def test_spd_inverse_is_nan_for_a_singular_semidefinite_matrix():
    A = torch.diag(torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)).unsqueeze(0)
    assert bool(torch.isnan(spd_inverse(A)).all())


def test_square_jacobian_inverse_is_the_inverse():
    """6×6, damping 0: J⁺ = J⁻¹ (torch.linalg.inv)."""
    J = Kinematics().jacobian(random_poses(3, seed=1))
    J_inv, sigma = jacobian_inverse_tensor(J, 0.0)
    torch.testing.assert_close(J_inv, torch.linalg.inv(J), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(J @ J_inv, torch.eye(6, dtype=torch.float64).expand(3, 6, 6), rtol=0, atol=1e-10)
    assert sigma.shape == (3,)


@pytest.mark.parametrize("damping", [0.0, 1e-3, 0.05])
def test_redundant_jacobian_inverse_is_the_damped_pseudo_inverse(damping):
    """6×7: J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹ (torch.linalg.solve), = torch.linalg.pinv for λ = 0."""
    J = Kinematics(load_robot("panda")).jacobian(random_poses(3, seed=2, robot="panda"))
    J_inv, _ = jacobian_inverse_tensor(J, damping)
    assert J_inv.shape == (3, 7, 6)
    A = J @ J.transpose(1, 2) + damping**2 * torch.eye(6, dtype=torch.float64)
    expected = torch.linalg.solve(A, J).transpose(1, 2)  # (A⁻¹ J)ᵀ = Jᵀ A⁻¹ (A symmetric)
    torch.testing.assert_close(J_inv, expected, rtol=1e-9, atol=1e-9)
    if damping == 0.0:
        torch.testing.assert_close(J_inv, torch.linalg.pinv(J), rtol=1e-8, atol=1e-8)
    else:  # damping shrinks the inverse: ‖J⁺‖ below the undamped one
        assert bool((torch.linalg.matrix_norm(J_inv, 2) < torch.linalg.matrix_norm(torch.linalg.pinv(J), 2)).all())


@pytest.mark.parametrize("n", [6, 7])
def test_sigma_lower_bound_is_tight_within_the_documented_factor_without_damping(n):
    """σ_min / 6^¼ ≤ σ̲ ≤ σ_min (σ_min from torch.linalg.svdvals), random and badly conditioned J
    (up to the round-off of forming J Jᵀ: 1e-7 relative at these σ_min)."""
    J = _random_jacobians(50, n, seed=3)
    J[25:, 5] = J[25:, 4] + 1e-2 * J[25:, 5]  # nearly dependent rows: σ_min ~ 1e-3 (a singularity threshold)
    s_min = torch.linalg.svdvals(J)[:, -1]
    assert float(s_min[25:].max()) < 0.05
    sigma = jacobian_inverse_tensor(J, 0.0)[1]
    assert bool((sigma <= s_min * (1 + 1e-7)).all())
    assert bool((sigma >= s_min / 6**0.25 * (1 - 1e-9)).all())


@pytest.mark.parametrize("damping", [1e-3, 0.05])
def test_sigma_with_damping_is_still_a_lower_bound(damping):
    """With λ > 0: σ̲ ≤ σ_min, and σ̲² ≥ (σ_min² + λ²)/√6 − λ² (from ‖A⁻¹‖_F ≤ √6 / λ_min(A))."""
    J = _random_jacobians(50, 7, seed=4)
    J[25:, 5] = J[25:, 4] + 1e-2 * J[25:, 5]
    s_min = torch.linalg.svdvals(J)[:, -1]
    sigma = jacobian_inverse_tensor(J, damping)[1]
    assert bool((sigma <= s_min * (1 + 1e-7)).all())
    floor = ((s_min**2 + damping**2) / math.sqrt(6) - damping**2).clamp_min(0)
    assert bool((sigma**2 >= floor * (1 - 1e-9) - 1e-15).all())
    assert float(sigma[:25].min()) > 0.1 * float(s_min[:25].min())  # not absurdly loose away from singular


def test_sigma_is_near_zero_not_nan_for_a_rank_deficient_jacobian_with_damping():
    J = _random_jacobians(2, 7, seed=5)
    J[1, 5] = J[1, 4]  # two equal rows: rank 5
    J_inv, sigma = jacobian_inverse_tensor(J, 1e-3)
    assert torch.isfinite(J_inv).all() and torch.isfinite(sigma).all()
    assert float(sigma[1]) < 1e-6 < 0.01 < float(sigma[0])  # σ_min = 0: only round-off of λ² is left


def test_raise_if_singular_names_the_rows():
    raise_if_singular(torch.tensor([0.5, 0.2]), 0.1)
    with pytest.raises(SingularityError, match=r"Jacobian near a singularity in batch rows \[1, 3\].*0\.01 < 0\.1"):
        raise_if_singular(torch.tensor([0.5, 0.05, 0.2, 0.01]), 0.1)


def test_solve_and_transpose_solve():
    J = Kinematics().jacobian(random_poses(2, seed=6))
    v = torch.randn(2, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(6))
    torch.testing.assert_close((J @ solve(J, v).unsqueeze(-1)).squeeze(-1), v, rtol=0, atol=1e-10)
    torch.testing.assert_close(
        (J.transpose(1, 2) @ transpose_solve(J, v).unsqueeze(-1)).squeeze(-1), v, rtol=0, atol=1e-10
    )
    V = torch.randn(2, 6, 3, dtype=torch.float64)
    torch.testing.assert_close(J @ solve(J, V), V, rtol=0, atol=1e-10)


def test_solve_refuses_a_nearly_singular_jacobian(toolbox):
    q = torch.tensor(toolbox["poses"]["qn"]["q"], dtype=torch.float64)
    q[4] = 1e-6  # q5 ≈ 0: the wrist singularity
    J = Kinematics().jacobian(q)
    v = torch.ones(1, 6, dtype=torch.float64)
    with pytest.raises(SingularityError, match=r"batch rows \[0\]"):
        solve(J, v)
    with pytest.raises(SingularityError):
        transpose_solve(J, v)
    y = solve(J, v, check=False, damping=1e-2)  # damped: finite and bounded
    assert torch.isfinite(y).all() and float(y.norm()) < 1e4


def test_solve_refuses_an_exactly_singular_jacobian(toolbox):
    """The old check: J at qz (q5 = 0, the wrist singularity) is refused with SingularityError."""
    J = Kinematics().jacobian(toolbox["poses"]["qz"]["q"])
    with pytest.raises(SingularityError, match=r"batch rows \[0\]"):
        solve(J, torch.ones(1, 6, dtype=torch.float64))
