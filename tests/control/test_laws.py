"""torch_nnosc.control.laws: every update law (eqs. 71-78, 124-131) against torch.autograd of the
Lyapunov-derived objective it is the gradient of, and the weight bounds of eq. (61)."""

import pytest
import torch

from torch_nnosc.control.laws import (
    AdaptationGains,
    coriolis_law_eq73_74,
    e_modification_leak,
    euler_step,
    filtered_laws_eq124_131,
    friction_law_eq77_78,
    gravity_law_eq75_76,
    inertia_law_eq71_72,
    integrate_weights_,
    observer_laws_eq71_78,
    three_layer_law,
)
from torch_nnosc.control.networks import NETWORKS, TermNetworks, ThreeLayerNetwork
from torch_nnosc.control.specs import ORIENTATION_TENTH, NetworkGains
from torch_nnosc.errors import ConfigError

B, N1, N2 = 3, 8, 5
F64 = torch.float64


def _setup(out_shape, seed=0):
    gen = torch.Generator().manual_seed(seed)
    net = ThreeLayerNetwork(N1, N2, out_shape, batch_size=B, slope=1.3)
    with torch.no_grad():
        net.V.copy_(0.5 * torch.randn(net.V.shape, generator=gen, dtype=F64))
        net.W.copy_(torch.randn(net.W.shape, generator=gen, dtype=F64))
    z = torch.cat([torch.ones(B, 1, dtype=F64), torch.randn(B, N1 - 1, generator=gen, dtype=F64)], 1)
    s = torch.randn(B, 6, generator=gen, dtype=F64)
    y = torch.randn(B, 6, generator=gen, dtype=F64)
    return net, z, s, y


def _gains(net, **kw) -> AdaptationGains:
    base = dict(F=[2.5, 1.0, 4.0], G=[0.7, 0.2, 1.1], kappa=[0.3, 0.05, 0.02], W_bound=100.0, V_bound=100.0)
    base.update(kw)
    return AdaptationGains(net, NetworkGains(**base))


def _autograd_rates(W0, V0, slope, z, objective, F, G, leak):
    """Oracle: F (∂L/∂W − λ W) and G (∂L/∂V − λ V), with L the network's objective, by autograd."""
    W = W0.clone().requires_grad_(True)
    V = V0.clone().requires_grad_(True)
    sigma = torch.sigmoid(slope * torch.einsum("bl,blk->bk", z, V))
    u = torch.einsum("bk,bk...->b...", sigma, W)
    gW, gV = torch.autograd.grad(objective(u), (W, V))
    lw = leak.view(-1, *([1] * (W.ndim - 1)))
    lv = leak.view(-1, 1, 1)
    return F * (gW - lw * W0), G * (gV - lv * V0)


def _matrix_objective(s, y):
    return lambda u: (s[:, :, None] * u * y[:, None, :]).sum()  # Σ_b s_bᵀ U_b y_b


def _vector_objective(s):
    return lambda u: (s * u).sum()  # Σ_b s_bᵀ u_b


@pytest.mark.parametrize(
    "law,out_shape,uses_y",
    [
        (inertia_law_eq71_72, (6, 6), True),
        (coriolis_law_eq73_74, (6, 6), True),
        (gravity_law_eq75_76, (6,), False),
        (friction_law_eq77_78, (6,), False),
    ],
)
def test_each_law_is_the_gradient_of_its_objective(law, out_shape, uses_y):
    """Per-robot F (with row and column scalings), G and κ; L = sᵀ Û y (71-74) or sᵀ û (75-78)."""
    net, z, s, y = _setup(out_shape)
    cols = dict(F_cols=[1.0, 2.0, 0.5, 1.0, 0.1, 3.0]) if len(out_shape) == 2 else {}
    g = _gains(net, F_rows=ORIENTATION_TENTH, **cols)
    out = net(z)
    if uses_y:
        rates = law(out, net.W, net.V, s, y, g.F, g.G, g.kappa)
        objective = _matrix_objective(s, y)
    else:
        rates = law(out, net.W, net.V, s, g.F, g.G, g.kappa)
        objective = _vector_objective(s)
    expected = _autograd_rates(net.W, net.V, net.slope, z, objective, g.F, g.G, g.kappa)
    assert rates[0].shape == net.W.shape and rates[1].shape == net.V.shape
    torch.testing.assert_close(rates[0], expected[0], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(rates[1], expected[1], rtol=1e-12, atol=1e-12)
    assert float(rates[1].abs().max()) > 1e-3  # the hidden layer really adapts here


def test_three_layer_law_with_a_general_sensitivity():
    """∂L/∂U = E for any E (not only s yᵀ): L = Σ E_ij U_ij."""
    net, z, _, _ = _setup((6, 6), seed=7)
    E = torch.randn(B, 6, 6, dtype=F64, generator=torch.Generator().manual_seed(7))
    g = _gains(net)
    rates = three_layer_law(net(z), net.W, net.V, E, g.F, g.G, g.kappa)
    expected = _autograd_rates(net.W, net.V, net.slope, z, lambda u: (E * u).sum(), g.F, g.G, g.kappa)
    torch.testing.assert_close(rates[0], expected[0], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(rates[1], expected[1], rtol=1e-12, atol=1e-12)


def test_e_modification_leak_is_kappa_times_norm_r_per_robot():
    net, z, r, y = _setup((6, 6), seed=1)
    kappa = torch.tensor([0.2, 0.1, 0.4], dtype=F64)
    leak = e_modification_leak(kappa, r)
    torch.testing.assert_close(leak, kappa * r.norm(dim=1))
    g = _gains(net)
    rates = inertia_law_eq71_72(net(z), net.W, net.V, r, y, g.F, g.G, leak)
    expected = _autograd_rates(net.W, net.V, net.slope, z, _matrix_objective(r, y), g.F, g.G, leak)
    torch.testing.assert_close(rates[0], expected[0], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(rates[1], expected[1], rtol=1e-12, atol=1e-12)


def _term_setup(seed=2):
    nets = TermNetworks(batch_size=2, n_hidden=4, init="random", init_scale=0.3)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for net in nets.nets.values():
            net.W.copy_(torch.randn(net.W.shape, generator=gen, dtype=F64))
    q, x0, qd, s, F_star, xr = torch.randn(6, 2, 6, generator=gen, dtype=F64)
    out = nets(q, x0, qd)
    z = nets.inputs(q, x0, qd)
    modules = {
        t: AdaptationGains(nets.nets[t], NetworkGains(F=1.0 + i, G=0.5 + 0.1 * i, kappa=0.1 * (i + 1)), t)
        for i, t in enumerate(NETWORKS)
    }
    gains = {t: dict(m.named_buffers()) for t, m in modules.items()}
    weights = {t: (nets.nets[t].W, nets.nets[t].V) for t in NETWORKS}
    return nets, out, z, gains, weights, s, F_star, xr


def _total_objective_rates(nets, z, gains, s, F_star, xr, leak_of):
    """Autograd of L = sᵀ M̂x F* + sᵀ B̂x ẋr + sᵀ ĝx + sᵀ τ̂x (eq. 17's network terms) per network."""
    objectives = {
        "M": _matrix_objective(s, F_star),
        "B": _matrix_objective(s, xr),
        "g": _vector_objective(s),
        "tau": _vector_objective(s),
    }
    out = {}
    for t in NETWORKS:
        net, g = nets.nets[t], gains[t]
        out[t] = _autograd_rates(net.W, net.V, net.slope, z[t], objectives[t], g["F"], g["G"], leak_of(g["kappa"]))
    return out


def test_observer_laws_eq71_78_use_s_fstar_xr_and_kappa():
    nets, out, z, gains, weights, s, F_star, xr = _term_setup()
    rates = observer_laws_eq71_78(out.nets, weights, gains, s, F_star, xr)
    expected = _total_objective_rates(nets, z, gains, s, F_star, xr, lambda kappa: kappa)
    assert set(rates) == set(NETWORKS)
    for t in NETWORKS:
        torch.testing.assert_close(rates[t][0], expected[t][0], rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(rates[t][1], expected[t][1], rtol=1e-12, atol=1e-12)


def test_filtered_laws_eq124_131_use_r_and_the_e_modification():
    nets, out, z, gains, weights, r, F_star, xr = _term_setup(seed=3)
    rates = filtered_laws_eq124_131(out.nets, weights, gains, r, F_star, xr)
    expected = _total_objective_rates(nets, z, gains, r, F_star, xr, lambda kappa: kappa * r.norm(dim=1))
    for t in NETWORKS:
        torch.testing.assert_close(rates[t][0], expected[t][0], rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(rates[t][1], expected[t][1], rtol=1e-12, atol=1e-12)
    # the leak differs from the observer laws' (κ, not κ‖r‖): not the same rates
    obs = observer_laws_eq71_78(out.nets, weights, gains, r, F_star, xr)
    assert float((obs["M"][0] - rates["M"][0]).abs().max()) > 1e-6


def test_first_step_from_zero_weights_changes_W_only():
    """Hand-derived: σ = ½ and W = 0, so Ẇ = F ½ s F*ᵀ for every hidden node and V̇ = 0."""
    net = ThreeLayerNetwork(13, 10, (6, 6), batch_size=1)
    g = AdaptationGains(net, NetworkGains(F=4.0, G=2.0, kappa=0.5, W_bound=10.0, V_bound=10.0))
    z = torch.cat([torch.ones(1, 1), torch.randn(1, 12)], 1).double()
    s = torch.randn(1, 6, dtype=F64)
    Fs = torch.randn(1, 6, dtype=F64)
    W_dot, V_dot = inertia_law_eq71_72(net(z), net.W, net.V, s, Fs, g.F, g.G, g.kappa)
    integrate_weights_(net, W_dot, V_dot, 1e-3, g.W_bound, g.V_bound)
    expected = 1e-3 * 4.0 * 0.5 * (s[:, :, None] * Fs[:, None, :])
    for k in range(10):
        torch.testing.assert_close(net.W[:, k], expected, rtol=1e-14, atol=1e-16)
    assert float(net.V.abs().max()) == 0.0


def test_row_and_column_scaled_gains():
    """F_ij = F · F_rows[i] · F_cols[j]: at zero weights Ẇ_kij = F_ij ½ s_i y_j."""
    net = ThreeLayerNetwork(13, 4, (6, 6), batch_size=1)
    rows, cols = [1, 1, 1, 0.1, 0.1, 0.1], [2, 1, 1, 1, 1, 0.5]
    g = AdaptationGains(net, NetworkGains(F=2.0, G=1.0, kappa=0.1, F_rows=rows, F_cols=cols))
    assert g.F.shape == (1, 1, 6, 6)
    ones = torch.ones(1, 6, dtype=F64)
    W_dot, _ = inertia_law_eq71_72(net(torch.ones(1, 13, dtype=F64)), net.W, net.V, ones, ones, g.F, g.G, g.kappa)
    expected = 2.0 * 0.5 * torch.outer(torch.tensor(rows, dtype=F64), torch.tensor(cols, dtype=F64))
    torch.testing.assert_close(W_dot[0, 0], expected)
    vec = ThreeLayerNetwork(13, 4, (6,), batch_size=1)
    gv = AdaptationGains(vec, NetworkGains(F=2.0, F_rows=rows))
    W_dot, _ = gravity_law_eq75_76(vec(torch.ones(1, 13, dtype=F64)), vec.W, vec.V, ones, gv.F, gv.G, gv.kappa)
    torch.testing.assert_close(W_dot[0, 0], 2.0 * 0.5 * torch.tensor(rows, dtype=F64))


# --- eq. (61): bounds -----------------------------------------------------------------------------
def _bound_case():
    """Robot 0 well inside its bound, robot 1 outside it (‖W‖ = 5 > 4), robot 2 inside but stepping out."""
    gen = torch.Generator().manual_seed(11)
    X = torch.randn(3, 4, 6, dtype=F64, generator=gen)
    X = X / X.flatten(1).norm(dim=1).view(3, 1, 1) * torch.tensor([1.0, 5.0, 3.99], dtype=F64).view(3, 1, 1)
    X_dot = torch.randn(3, 4, 6, dtype=F64, generator=gen)
    X_dot[2] = 100.0 * X[2]  # straight outwards
    return X, X_dot, torch.tensor([4.0, 4.0, 4.0], dtype=F64)


def test_stop_rule_freezes_only_the_weights_outside_the_bound():
    X, X_dot, bound = _bound_case()
    out = euler_step(X, X_dot, 1e-2, bound, "stop")
    torch.testing.assert_close(out[0], X[0] + 1e-2 * X_dot[0], rtol=0, atol=0)  # inside: a plain Euler step
    torch.testing.assert_close(out[1], X[1], rtol=0, atol=0)  # outside: Ẋ = 0
    torch.testing.assert_close(out[2], X[2] + 1e-2 * X_dot[2], rtol=0, atol=0)  # inside now: may step out
    assert float(out[2].norm()) > 4.0
    assert torch.equal(euler_step(out, X_dot, 1e-2, bound, "stop")[2], out[2])  # and is stopped next step


def test_projection_scales_back_only_the_weights_that_leave_the_ball():
    X, X_dot, bound = _bound_case()
    out = euler_step(X, X_dot, 1e-2, bound, "projection")
    torch.testing.assert_close(out[0], X[0] + 1e-2 * X_dot[0], rtol=0, atol=0)  # inside: untouched
    for b in (1, 2):
        stepped = X[b] + 1e-2 * X_dot[b]
        assert float(stepped.norm()) > 4.0
        torch.testing.assert_close(out[b], stepped * 4.0 / stepped.norm(), rtol=1e-14, atol=0)  # onto the sphere
        assert float(out[b].norm()) == pytest.approx(4.0, rel=1e-14)


def test_bound_mode_is_checked():
    X, X_dot, bound = _bound_case()
    with pytest.raises(ConfigError, match="bound mode"):
        euler_step(X, X_dot, 1e-3, bound, "clip")
    net = ThreeLayerNetwork(3, 2, (2,), batch_size=1)
    with pytest.raises(ConfigError, match="bound mode"):
        integrate_weights_(net, net.W, net.V, 1e-3, torch.ones(1), torch.ones(1), mode="clip")


@pytest.mark.parametrize("mode", ["stop", "projection"])
def test_norm_bounds_eq61_under_an_adversarial_signal(mode):
    net = ThreeLayerNetwork(13, 6, (6, 6), batch_size=2, init="random", init_scale=0.1)
    g = AdaptationGains(net, NetworkGains(F=50.0, G=20.0, kappa=1e-3, W_bound=[5.0, 2.0], V_bound=3.0))
    z = torch.ones(2, 13, dtype=F64)
    s = torch.full((2, 6), 10.0, dtype=F64)
    Fs = torch.full((2, 6), 30.0, dtype=F64)
    dt = 1e-3
    max_step_W = max_step_V = 0.0
    bound_W = torch.tensor([5.0, 2.0], dtype=F64)
    for _ in range(300):
        W_dot, V_dot = inertia_law_eq71_72(net(z), net.W, net.V, s, Fs, g.F, g.G, g.kappa)
        max_step_W = max(max_step_W, float((dt * W_dot).flatten(1).norm(dim=1).max()))
        max_step_V = max(max_step_V, float((dt * V_dot).flatten(1).norm(dim=1).max()))
        integrate_weights_(net, W_dot, V_dot, dt, g.W_bound, g.V_bound, mode=mode)
        w, v = net.W.flatten(1).norm(dim=1), net.V.flatten(1).norm(dim=1)
        if mode == "stop":
            assert bool((w <= bound_W + max_step_W + 1e-12).all())
            assert float(v.max()) <= 3.0 + max_step_V + 1e-12
        else:
            assert bool((w <= bound_W * (1 + 1e-12)).all()) and float(v.max()) <= 3.0 * (1 + 1e-12)
    assert bool((w > 0.8 * bound_W).all())  # the signal really drove the weights to their (per-robot) bounds


# --- batching, dtypes and gains ------------------------------------------------------------------
def test_laws_for_a_batch_equal_a_loop_over_robots():
    net, z, s, y = _setup((6, 6), seed=4)
    g = _gains(net)
    leak = e_modification_leak(g.kappa, s)
    W_dot, V_dot = inertia_law_eq71_72(net(z), net.W, net.V, s, y, g.F, g.G, leak)
    for b in range(B):
        single = ThreeLayerNetwork(N1, N2, (6, 6), batch_size=1, slope=1.3)
        single.load_state_dict({"V": net.V[b : b + 1].clone(), "W": net.W[b : b + 1].clone()})
        sl = slice(b, b + 1)
        wb, vb = inertia_law_eq71_72(single(z[sl]), single.W, single.V, s[sl], y[sl], g.F[sl], g.G[sl], leak[sl])
        torch.testing.assert_close(wb, W_dot[sl], rtol=0, atol=1e-14)
        torch.testing.assert_close(vb, V_dot[sl], rtol=0, atol=1e-14)


def test_float32_laws_match_float64():
    net, z, s, y = _setup((6,), seed=5)
    g = _gains(net)
    r64 = gravity_law_eq75_76(net(z), net.W, net.V, s, g.F, g.G, g.kappa)
    net32 = net.to(torch.float32)
    g32 = _gains(net32)
    assert g32.F.dtype == torch.float32
    r32 = gravity_law_eq75_76(net32(z.float()), net32.W, net32.V, s.float(), g32.F, g32.G, g32.kappa)
    assert r32[0].dtype == torch.float32
    torch.testing.assert_close(r32[0].double(), r64[0], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(r32[1].double(), r64[1], rtol=1e-5, atol=1e-5)


def test_gains_are_validated_and_buffers():
    net = ThreeLayerNetwork(13, 4, (6, 6), batch_size=2)
    with pytest.raises(ConfigError, match="networks.M.F must be positive"):
        AdaptationGains(net, NetworkGains(F=0.0), "M")
    with pytest.raises(ConfigError, match="networks.B.kappa must be positive"):
        AdaptationGains(net, NetworkGains(kappa=-0.1), "B")
    with pytest.raises(ConfigError, match="networks.M.F_rows must be one value or 6 values"):
        AdaptationGains(net, NetworkGains(F_rows=[1, 1]), "M")
    with pytest.raises(ConfigError, match="one per robot"):
        AdaptationGains(net, NetworkGains(F=[1.0, 2.0, 3.0]), "M")
    vec = ThreeLayerNetwork(13, 4, (6,))
    with pytest.raises(ConfigError, match="F_cols applies to the matrix networks"):
        AdaptationGains(vec, NetworkGains(F_cols=[1] * 6), "g")
    g = AdaptationGains(net, NetworkGains(F=[1.0, 3.0], F_rows=[1] * 6, W_bound=7.0))
    assert set(dict(g.named_buffers())) == {"F", "G", "kappa", "W_bound", "V_bound"}
    assert g.F.shape == (2, 1, 6, 6) and g.G.shape == (2, 1, 1) and g.kappa.shape == g.W_bound.shape == (2,)
    assert g.F[:, 0, 0, 0].tolist() == [1.0, 3.0] and g.W_bound.tolist() == [7.0, 7.0]
