"""torch_nnosc.compiled.decompositions: the compiled step's small linear algebra against torch's own kernels."""

import pytest
import torch

from torch_nnosc.compiled.decompositions import (
    bmm_as_sum,
    cholesky_ex_unrolled,
    cholesky_inverse_unrolled,
    cumsum_unrolled,
    step_decompositions,
)
from torch_nnosc.model.kinematics import jacobian_dot_from_jacobian
from torch_nnosc.model.linalg import jacobian_inverse_tensor, spd_inverse


def _spd(B: int, m: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    X = torch.randn(B, m, m, dtype=torch.float64, generator=gen)
    return X @ X.transpose(-1, -2) + 0.1 * torch.eye(m, dtype=torch.float64)


@pytest.mark.parametrize("shape", [((7, 4, 4), (7, 4, 4)), ((5, 6, 6), (5, 6, 1)), ((3, 1, 13), (3, 13, 10))])
def test_bmm_as_sum_is_torch_bmm(shape):
    gen = torch.Generator().manual_seed(1)
    a = torch.randn(*shape[0], dtype=torch.float64, generator=gen)
    b = torch.randn(*shape[1], dtype=torch.float64, generator=gen)
    torch.testing.assert_close(bmm_as_sum(a, b), torch.bmm(a, b), rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("m", [1, 3, 6, 7])
@pytest.mark.parametrize("upper", [False, True])
def test_cholesky_ex_unrolled_is_torchs_factor(m, upper):
    A = _spd(9, m, seed=m)
    L, info = torch.linalg.cholesky_ex(A, upper=upper)
    L2, info2 = cholesky_ex_unrolled(A, upper=upper)
    assert info2.dtype == info.dtype == torch.int32
    assert torch.equal(info2, info) and not bool(info.any())
    torch.testing.assert_close(L2, L, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("upper", [False, True])
def test_cholesky_ex_unrolled_reads_the_triangle_torch_reads(upper):
    """A non-symmetric input: torch factors the matrix of its lower (upper=False) or upper triangle."""
    A = _spd(5, 6, seed=21)
    gen = torch.Generator().manual_seed(22)
    noise = torch.randn(5, 6, 6, dtype=torch.float64, generator=gen)
    A = A + (noise.triu(1) if not upper else noise.tril(-1))  # junk in the triangle that is not read
    L, info = torch.linalg.cholesky_ex(A, upper=upper)
    L2, info2 = cholesky_ex_unrolled(A, upper=upper)
    assert torch.equal(info2, info) and not bool(info.any())
    torch.testing.assert_close(L2, L, rtol=1e-12, atol=1e-12)


@pytest.mark.filterwarnings("ignore:.*LeafSpec.*:FutureWarning")
@pytest.mark.parametrize("case", ["check_errors", "empty", "complex"])
def test_what_the_unrolled_factor_does_not_cover_keeps_torchs_op(case):
    """check_errors=True, a 0x0 matrix or a complex one: the table leaves linalg_cholesky_ex in the
    exported program (no wrong result, no failed compilation)."""
    m = 0 if case == "empty" else 3
    A = _spd(2, m, seed=30)
    if case == "complex":
        A = A.to(torch.complex128)

    class Factor(torch.nn.Module):
        def forward(self, A):
            return torch.linalg.cholesky_ex(A, check_errors=case == "check_errors")

    exported = torch.export.export(Factor(), (A,)).run_decompositions(step_decompositions())
    targets = {str(node.target) for node in exported.graph.nodes if node.op == "call_function"}
    assert any("cholesky" in t for t in targets), targets
    L, info = exported.module()(A)
    L0, info0 = torch.linalg.cholesky_ex(A)
    torch.testing.assert_close(L, L0)
    assert torch.equal(info, info0)


def test_cholesky_ex_unrolled_reports_the_first_failing_minor_as_torch_does():
    """Indefinite, negative definite, a NaN pivot, a zero pivot, and a failure in the last column."""
    A = _spd(6, 6, seed=3)
    A[1] = -A[1]  # fails at once: info 1
    A[2, 2, 2] = float("nan")  # NaN pivot at order 3
    A[3, 3, :] = 0.0
    A[3, :, 3] = 0.0  # a zero row and column: semidefinite, order 4
    A[4, 5, 5] -= 1e4  # the last leading minor only
    _, info = torch.linalg.cholesky_ex(A)
    _, info2 = cholesky_ex_unrolled(A)
    assert info.tolist() == [0, 1, 3, 4, 6, 0]
    assert torch.equal(info2, info)


@pytest.mark.parametrize("m", [1, 3, 6, 7])
@pytest.mark.parametrize("upper", [False, True])
def test_cholesky_inverse_unrolled_is_torchs_inverse(m, upper):
    A = _spd(9, m, seed=10 + m)
    factor = torch.linalg.cholesky(A, upper=upper)
    inv = cholesky_inverse_unrolled(factor, upper=upper)
    torch.testing.assert_close(inv, torch.cholesky_inverse(factor, upper=upper), rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(inv @ A, torch.eye(m, dtype=torch.float64).expand(9, m, m), rtol=0, atol=1e-9)
    assert torch.equal(inv, inv.transpose(-1, -2))  # built symmetric


_PYTREE_WARNING = "ignore:.*LeafSpec.*:FutureWarning"  # torch's own pytree code, inside run_decompositions


@pytest.mark.filterwarnings(_PYTREE_WARNING)
def test_the_table_replaces_the_three_ops_in_an_exported_program():
    """Exported with the table, the Jacobian inverse calls no bmm or LAPACK op and computes the same."""
    gen = torch.Generator().manual_seed(5)
    J = torch.randn(4, 6, 6, dtype=torch.float64, generator=gen)

    class Inverse(torch.nn.Module):
        def forward(self, J):
            return jacobian_inverse_tensor(J, 0.0)

    exported = torch.export.export(Inverse(), (J,)).run_decompositions(step_decompositions())
    targets = {str(node.target) for node in exported.graph.nodes if node.op == "call_function"}
    assert not {t for t in targets if "bmm" in t or "cholesky" in t}, targets
    J_inv, sigma = exported.module()(J)
    J_inv0, sigma0 = jacobian_inverse_tensor(J, 0.0)
    torch.testing.assert_close(J_inv, J_inv0, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(sigma, sigma0, rtol=1e-10, atol=1e-12)


@pytest.mark.filterwarnings(_PYTREE_WARNING)
def test_spd_inverse_through_the_table_keeps_nan_for_an_indefinite_row():
    A = torch.stack([_spd(1, 3, seed=8)[0], torch.diag(torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64))])

    class Inverse(torch.nn.Module):
        def forward(self, A):
            return spd_inverse(A)

    out = torch.export.export(Inverse(), (A,)).run_decompositions(step_decompositions()).module()(A)
    torch.testing.assert_close(out[0], torch.linalg.inv(A[0]), rtol=1e-10, atol=1e-12)
    assert bool(torch.isnan(out[1]).all())


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("dim", [0, 1, 2, -1])
def test_cumsum_unrolled_is_torchs_cumsum_bit_for_bit(dtype, dim):
    """The running sum adds in torch's order: the same bits, along every dimension."""
    gen = torch.Generator().manual_seed(40)
    x = torch.randn(5, 3, 7, dtype=torch.float64, generator=gen).to(dtype) * 1e3
    assert torch.equal(cumsum_unrolled(x, dim), torch.cumsum(x, dim))


@pytest.mark.filterwarnings(_PYTREE_WARNING)
def test_the_jacobian_derivative_through_the_table_calls_no_cumsum():
    """Exported with the table, J̇ (which sums over the joints before each one) has no cumsum op left
    and gives the eager J̇ (to rounding: export's default table rewrites the cross products too); it
    declines (NotImplemented: torch's op stays) a long, an integer or a 0-d cumsum."""
    gen = torch.Generator().manual_seed(41)
    J = torch.randn(3, 6, 7, dtype=torch.float64, generator=gen)
    qd = torch.randn(3, 7, dtype=torch.float64, generator=gen)

    class Derivative(torch.nn.Module):
        def forward(self, J, qd):
            return jacobian_dot_from_jacobian(J, qd)

    exported = torch.export.export(Derivative(), (J, qd)).run_decompositions(step_decompositions())
    targets = {str(node.target) for node in exported.graph.nodes if node.op == "call_function"}
    assert not {t for t in targets if "cumsum" in t}, targets
    torch.testing.assert_close(exported.module()(J, qd), jacobian_dot_from_jacobian(J, qd), rtol=1e-13, atol=1e-13)
    for x in (torch.ones(2, 40, dtype=torch.float64), torch.arange(6).view(2, 3), torch.tensor(2.0)):
        assert cumsum_unrolled(x, -1) is NotImplemented
