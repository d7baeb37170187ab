"""torch_nnosc.control.networks: the three-layer network of eqs. 37-40 against a direct einsum of its
definition, per-robot weights, and the input features of the four estimators for n = 6 and 7."""

import pytest
import torch

from torch_nnosc.control.networks import NETWORKS, TermNetworks, ThreeLayerNetwork, joint_features, network_forward
from torch_nnosc.errors import ConfigError, ShapeError


def _random_net(out_shape, B=3, N1=7, N2=5, seed=0, dtype=torch.float64):
    net = ThreeLayerNetwork(N1, N2, out_shape, batch_size=B, slope=1.7, dtype=dtype)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        net.V.copy_(torch.randn(net.V.shape, generator=gen, dtype=torch.float64))
        net.W.copy_(torch.randn(net.W.shape, generator=gen, dtype=torch.float64))
    z = torch.cat(
        [torch.ones(B, 1, dtype=torch.float64), torch.randn(B, N1 - 1, generator=gen, dtype=torch.float64)], 1
    )
    return net, z.to(dtype)


@pytest.mark.parametrize("out_shape", [(6,), (6, 6)])
def test_forward_is_eq38_to_40(out_shape):
    net, z = _random_net(out_shape)
    out = net(z)
    sigma = 1 / (1 + torch.exp(-1.7 * torch.einsum("bl,blk->bk", z, net.V)))
    torch.testing.assert_close(out.sigma, sigma)
    torch.testing.assert_close(out.sigma_prime, 1.7 * sigma * (1 - sigma))
    expected = torch.einsum("bk,bk...->b...", sigma, net.W)
    torch.testing.assert_close(out.u, expected)
    torch.testing.assert_close(out.z, z, rtol=0, atol=0)
    assert out.u.shape == (3, *out_shape)


def test_network_forward_is_the_module_kernel():
    net, z = _random_net((6, 6), seed=1)
    a, b = net(z), network_forward(net.W, net.V, z, net.slope)
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y, rtol=0, atol=0)


def test_sigma_prime_is_the_derivative_of_sigma():
    """σ' = a σ (1 − σ) against autograd of σ(a s)."""
    net, z = _random_net((6,), seed=2)
    s = torch.einsum("bl,blk->bk", z, net.V).requires_grad_(True)
    (grad,) = torch.autograd.grad(torch.sigmoid(1.7 * s).sum(), s)
    torch.testing.assert_close(net(z).sigma_prime, grad, rtol=1e-12, atol=1e-14)


def test_zero_weights_give_zero_output():
    net = ThreeLayerNetwork(13, 10, (6, 6), batch_size=2)
    out = net(torch.randn(2, 13, dtype=torch.float64))
    assert float(out.u.abs().max()) == 0.0
    torch.testing.assert_close(out.sigma, torch.full((2, 10), 0.5, dtype=torch.float64))


def test_random_init_is_seeded_and_breaks_symmetry():
    a = ThreeLayerNetwork(13, 10, (6,), init="random", init_scale=0.2, seed=3)
    b = ThreeLayerNetwork(13, 10, (6,), init="random", init_scale=0.2, seed=3)
    c = ThreeLayerNetwork(13, 10, (6,), init="random", init_scale=0.2, seed=4)
    torch.testing.assert_close(a.V, b.V, rtol=0, atol=0)
    assert not torch.equal(a.V, c.V)
    assert float(a.W.abs().max()) == 0.0  # output still starts at zero
    assert 0.15 < float(a.V.std()) < 0.25
    sigma = a(torch.randn(1, 13, dtype=torch.float64)).sigma
    assert float(sigma.std()) > 1e-3  # hidden nodes differ
    a.reset_weights()
    assert float(a.V.abs().max()) == 0.0


def test_batch_of_robots_equals_loop_of_single_robots():
    net, z = _random_net((6, 6), B=4)
    out = net(z)
    for b in range(4):
        single = ThreeLayerNetwork(7, 5, (6, 6), batch_size=1, slope=1.7)
        single.load_state_dict({"V": net.V[b : b + 1].clone(), "W": net.W[b : b + 1].clone()})
        torch.testing.assert_close(single(z[b : b + 1]).u, out.u[b : b + 1], rtol=0, atol=1e-14)


def test_float32_state_dict_round_trip_and_to():
    net, z = _random_net((6,), dtype=torch.float64)
    clone = ThreeLayerNetwork(7, 5, (6,), batch_size=3, slope=1.7)
    clone.load_state_dict(net.state_dict())
    torch.testing.assert_close(clone(z).u, net(z).u, rtol=0, atol=0)
    net32 = net.to(torch.float32)
    assert net32.W.dtype == net32.V.dtype == torch.float32
    assert net32(z.float()).u.dtype == torch.float32


def test_weights_are_buffers_not_parameters():
    net = ThreeLayerNetwork(13, 10, (6,))
    assert list(net.parameters()) == []
    assert set(dict(net.named_buffers())) == {"V", "W"}
    assert net.V.shape == (1, 13, 10) and net.W.shape == (1, 10, 6)


def test_shapes_are_checked_at_the_public_boundary():
    net = ThreeLayerNetwork(13, 10, (6,), batch_size=2)
    with pytest.raises(ShapeError, match=r"expected shape \(2, 13\)"):
        net(torch.zeros(2, 12))
    with pytest.raises(ShapeError, match="batch 2"):
        net(torch.zeros(3, 13))
    with pytest.raises(ConfigError, match="slope"):
        ThreeLayerNetwork(13, 10, (6,), slope=0.0)
    with pytest.raises(ConfigError, match="init"):
        ThreeLayerNetwork(13, 10, (6,), init="xavier")
    with pytest.raises(ConfigError, match="out_shape"):
        ThreeLayerNetwork(13, 10, (6, 6, 6))
    with pytest.raises(ConfigError, match="n_hidden"):
        ThreeLayerNetwork(13, 0, (6,))


@pytest.mark.parametrize("n", [6, 7])
def test_term_networks_inputs_and_outputs(n):
    """N1 = 1 + 2n for M̂, ĝ; 7 + 2n for B̂ (ẋ0 / v_scale); 1 + 3n for τ̂ (q̂̇ / qd_scale); m = 6 rows."""
    nets = TermNetworks(n_dof=n, batch_size=2)
    gen = torch.Generator().manual_seed(n)
    q = torch.randn(2, n, dtype=torch.float64, generator=gen)
    x0 = torch.randn(2, 6, dtype=torch.float64, generator=gen)
    qd = torch.randn(2, n, dtype=torch.float64, generator=gen)
    z = nets.inputs(q, x0, qd)
    torch.testing.assert_close(z["M"], joint_features(q))
    torch.testing.assert_close(z["M"], torch.cat([torch.ones(2, 1).double(), q.sin(), q.cos()], 1))
    torch.testing.assert_close(z["g"], z["M"])
    assert z["M"].shape == (2, 1 + 2 * n) and z["B"].shape == (2, 7 + 2 * n) and z["tau"].shape == (2, 1 + 3 * n)
    torch.testing.assert_close(z["B"][:, 1 + 2 * n :], x0 / nets.task_velocity_scale)
    torch.testing.assert_close(z["tau"][:, 1 + 2 * n :], qd / nets.joint_velocity_scale)
    assert {t: nets.nets[t].n_inputs for t in NETWORKS} == {
        "M": 1 + 2 * n,
        "B": 7 + 2 * n,
        "g": 1 + 2 * n,
        "tau": 1 + 3 * n,
    }
    out = nets(q, x0, qd)
    assert out.M.shape == out.B.shape == (2, 6, 6) and out.g.shape == out.tau.shape == (2, 6)
    assert set(out.nets) == set(NETWORKS)
    assert set(nets.weight_norms()) == {"W_M", "V_M", "W_B", "V_B", "W_g", "V_g", "W_tau", "V_tau"}
    with pytest.raises(ShapeError, match="q"):
        nets(torch.zeros(2, n + 1), x0, qd)


def test_term_networks_estimates_come_from_their_own_networks():
    nets = TermNetworks(batch_size=1, n_hidden=3)
    gen = torch.Generator().manual_seed(5)
    with torch.no_grad():
        for net in nets.nets.values():
            net.V.copy_(torch.randn(net.V.shape, generator=gen, dtype=torch.float64))
            net.W.copy_(torch.randn(net.W.shape, generator=gen, dtype=torch.float64))
    q, x0 = torch.randn(2, 1, 6, dtype=torch.float64, generator=gen)
    qd = torch.randn(1, 6, dtype=torch.float64, generator=gen)
    out = nets(q, x0, qd)
    z = nets.inputs(q, x0, qd)
    for term, value in (("M", out.M), ("B", out.B), ("g", out.g), ("tau", out.tau)):
        torch.testing.assert_close(value, nets.nets[term](z[term]).u, rtol=0, atol=0)
    norms = nets.weight_norms()
    torch.testing.assert_close(norms["W_B"], nets.nets["B"].W.flatten(1).norm(dim=1))
    assert nets.nets["M"].V.shape != nets.nets["tau"].V.shape  # distinct inputs, distinct seeds


def test_stacked_weight_norms_are_each_networks_norms_in_name_order():
    nets = TermNetworks(n_dof=6, n_hidden=4, batch_size=3, init="random", seed=1)
    stacked = nets.weight_norms_stacked()
    assert stacked.shape == (8, 3)
    for row, name in zip(stacked, nets.weight_norm_names, strict=True):
        kind, term = name.split("_", 1)
        tensor = getattr(nets.nets[term], kind)
        assert torch.equal(row, torch.linalg.vector_norm(tensor.reshape(3, -1), dim=1)), name
    assert nets.weight_norm_names == ("W_M", "V_M", "W_B", "V_B", "W_g", "V_g", "W_tau", "V_tau")
