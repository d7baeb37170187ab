"""torch_nnosc.control.specs: the typed gain specifications and the forward-Euler stability products,
checked against a small case computed by hand."""

import pytest
import torch

from torch_nnosc.control.specs import (
    ORIENTATION_TENTH,
    FilteredGains,
    FilterSpec,
    LagrangianGains,
    NetworkGains,
    NetworkSpec,
    NullSpaceGains,
    ObserverGains,
    check_stability,
    resolve_network_gains,
    stability_products,
)
from torch_nnosc.errors import ConfigError, StabilityError

DT = 1e-3


def _hand_case() -> tuple[NetworkSpec, ObserverGains]:
    """Two robots; the products below are worked out by hand in the test."""
    gains = {
        "M": NetworkGains(F=500.0, G=2.0, kappa=1.0, F_rows=(1, 1, 1, 0.1, 0.1, 0.1), F_cols=(2, 1, 1, 1, 1, 1)),
        "B": NetworkGains(F=[100.0, 300.0], G=[1.0, 4.0], kappa=0.5),
        "g": NetworkGains(F=8000.0, G=1.0, kappa=1e-3),
        "tau": NetworkGains(F=10.0, G=1.0, kappa=[0.1, 0.2]),
    }
    observer = ObserverGains(l_D=[[300.0] * 6, [200.0] * 5 + [500.0]], lambda_2=60.0)
    return NetworkSpec(gains=gains), observer


def test_stability_products_of_a_hand_computed_case():
    networks, observer = _hand_case()
    p = stability_products(DT, networks, observer, batch=2)
    expected = {
        "dt*F*kappa[M]": 1e-3 * 500 * (1 * 2) * 1.0,  # max F_ij = F · max(F_rows) · max(F_cols)
        "dt*G*kappa[M]": 1e-3 * 2 * 1.0,
        "dt*F*kappa[B]": 1e-3 * 300 * 0.5,  # the worse of the two robots
        "dt*G*kappa[B]": 1e-3 * 4 * 0.5,
        "dt*F*kappa[g]": 1e-3 * 8000 * 1e-3,
        "dt*G*kappa[g]": 1e-3 * 1 * 1e-3,
        "dt*F*kappa[tau]": 1e-3 * 10 * 0.2,
        "dt*G*kappa[tau]": 1e-3 * 1 * 0.2,
        "dt*(lD+Lambda2)": 1e-3 * (500 + 60),
    }
    assert set(p) == set(expected)
    for key, value in expected.items():
        assert p[key] == pytest.approx(value, rel=1e-12), key


def test_stability_products_of_parts():
    networks, observer = _hand_case()
    assert set(stability_products(DT, observer=observer, batch=2)) == {"dt*(lD+Lambda2)"}
    assert "dt*(lD+Lambda2)" not in stability_products(DT, networks, batch=2)
    assert stability_products(DT) == {}
    assert stability_products(2e-3, observer=ObserverGains())["dt*(lD+Lambda2)"] == pytest.approx(0.72)
    with pytest.raises(ConfigError, match="control period"):
        stability_products(0.0, networks)


def test_check_stability_raises_warns_or_ignores():
    networks, observer = _hand_case()
    products = stability_products(DT, networks, observer, batch=2)  # dt*F*kappa[M] = 1.0: at the limit
    with pytest.raises(StabilityError, match=r"dt\*F\*kappa\[M\] = 1 .*lower the gain or the control period"):
        check_stability(products)
    with pytest.warns(RuntimeWarning, match=r"forward-Euler products at or above 1: dt\*F\*kappa\[M\] = 1"):
        check_stability(products, policy="warn")
    check_stability(products, policy="ignore")
    check_stability(products, limit=1.5)  # everything below 1.5
    with pytest.raises(StabilityError, match=r"dt\*\(lD\+Lambda2\) = 0.56") as info:
        check_stability(products, limit=0.5)
    assert "[B]" not in str(info.value)  # 0.15 < 0.5: not named
    with pytest.raises(ConfigError, match="stability policy"):
        check_stability(products, policy="maybe")
    assert issubclass(StabilityError, ConfigError)


def test_default_gains_are_stable_at_1_ms():
    check_stability(stability_products(DT, NetworkSpec(), ObserverGains()))


def test_resolve_network_gains_shapes_and_scalings():
    g = resolve_network_gains(
        NetworkGains(F=[1.0, 2.0], F_rows=ORIENTATION_TENTH, F_cols=(1, 2, 1, 1, 1, 1)),
        "M",
        2,
        (6, 6),
        torch.float64,
        "cpu",
    )
    assert g["F"].shape == (2, 1, 6, 6) and g["G"].shape == (2, 1, 1) and g["kappa"].shape == (2,)
    assert float(g["F"][1, 0, 3, 1]) == pytest.approx(2.0 * 0.1 * 2.0)
    v = resolve_network_gains(NetworkGains(F=3.0, F_rows=ORIENTATION_TENTH), "g", 1, (6,), torch.float32, "cpu")
    assert v["F"].shape == (1, 1, 6) and v["F"].dtype == torch.float32
    assert v["F"][0, 0].tolist() == pytest.approx([3.0, 3.0, 3.0, 0.3, 0.3, 0.3])


def test_network_spec_is_validated():
    with pytest.raises(ConfigError, match="networks.hidden"):
        NetworkSpec(hidden=0)
    with pytest.raises(ConfigError, match="networks.gains must name exactly M, B, g, tau"):
        NetworkSpec(gains={"M": NetworkGains()})
    with pytest.raises(ConfigError, match="networks.bound_mode"):
        NetworkSpec(bound_mode="clip")
    with pytest.raises(ConfigError, match="networks.init"):
        NetworkSpec(init="xavier")
    with pytest.raises(ConfigError, match="networks.slope"):
        NetworkSpec(slope=-1.0)
    with pytest.raises(ConfigError, match="filter order"):
        FilterSpec(order=5)
    assert set(NetworkSpec().gains) == {"M", "B", "g", "tau"}


def test_defaults_are_the_documented_presets():
    assert ObserverGains().lambda_1 == (30.0, 30.0, 30.0, 10.0, 10.0, 10.0)
    assert (ObserverGains().lambda_2, ObserverGains().l_D) == (60.0, 300.0)
    assert FilteredGains().lam == (30.0, 30.0, 30.0, 10.0, 10.0, 10.0)
    assert LagrangianGains().Kp[0] == 900.0 and LagrangianGains().Kv[0] == 60.0
    assert NullSpaceGains().filter.order == 2 and NullSpaceGains().filter.cutoff_hz == 20.0
    with pytest.raises(AttributeError):
        ObserverGains().l_D = 1.0  # frozen
