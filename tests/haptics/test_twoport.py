"""Two-port chain matrices: the product against the series mechanism's transfer functions derived by hand, and the
impedance / hybrid conversions (Hannaford 1989; Pozar, Microwave Engineering, Table 4.2)."""

from __future__ import annotations

import numpy as np
import pytest

from services.haptics import twoport as tp
from services.haptics.twoport import LinkageParams

F = np.logspace(np.log10(0.1), np.log10(100.0), 400)  # [Hz] 0.1–100 Hz
S = 2j * np.pi * F


def polyval(c_desc: np.ndarray, s: np.ndarray) -> np.ndarray:
    return np.polyval(c_desc, s)


@pytest.mark.parametrize("direction", ["backward", "forward"])
@pytest.mark.parametrize("extra", [0.0, 0.17])
def test_chain_input_impedance_equals_hand_derived_transfer_function(direction: tp.Direction, extra: float) -> None:
    """Z_in(s) = T_w/ω_w with the road end free (T2 = 0), derived by hand for the series mechanism:

    wheel J_w s + b_w, then the torsion bar (admittance s/(k + c s)) in series with everything after it, which is
    the rack J_r s + b_r plus the tire spring K_a/s reflected through the gear as e/n² (e = η_b or 1/η_f)::

        Z_d = J_e s + b_e + K_e/s,  J_e = J_r, b_e = b_r + b_v, K_e = e K_a/n²
        Z_in = J_w s + b_w + Z_d (k + c s)/(s Z_d + k + c s)
             = N(s)/D(s),  D = s (J_e s² + (b_e + c) s + K_e + k),
                           N = (J_w s + b_w) D + (J_e s² + b_e s + K_e)(k + c s)
    """
    p = LinkageParams()
    e = p.efficiency_backward if direction == "backward" else 1.0 / p.efficiency_forward
    je, be, ke = p.rack_inertia, p.rack_damping + extra, e * p.aligning_stiffness / p.ratio ** 2
    k, c = p.column_stiffness, p.column_damping
    q = np.array([je, be, ke])                                   # J_e s² + b_e s + K_e (descending)
    den = np.polymul([1.0, 0.0], [je, be + c, ke + k])
    num = np.polyadd(np.polymul([p.wheel_inertia, p.wheel_damping], den), np.polymul(q, [c, k]))
    ref = polyval(num, S) / polyval(den, S)
    chain = tp.steering_chain(S, p, direction, extra_damping=extra)
    got = tp.input_impedance(chain)
    rel = np.abs(got - ref) / np.abs(ref)
    assert rel.max() < 1e-6, rel.max()


@pytest.mark.parametrize("direction", ["backward", "forward"])
def test_chain_angle_transmission_equals_hand_derived(direction: tp.Direction) -> None:
    """δ/θ_w = ω2/ω1 (road end free): (1/n)(k + c s)/(J_e s² + (b_e + c) s + K_e + k), same symbols as above."""
    p = LinkageParams()
    e = p.efficiency_backward if direction == "backward" else 1.0 / p.efficiency_forward
    je, be, ke = p.rack_inertia, p.rack_damping, e * p.aligning_stiffness / p.ratio ** 2
    k, c = p.column_stiffness, p.column_damping
    ref = polyval(np.array([c, k]), S) / polyval(np.array([je, be + c, ke + k]), S) / p.ratio
    got = tp.transmission(tp.steering_chain(S, p, direction))
    assert (np.abs(got - ref) / np.abs(ref)).max() < 1e-6
    # at low frequency the linkage is rigid: δ/θ_w → 1/n (1/n·k/(K_e + k))
    assert abs(got[0]) == pytest.approx(k / (ke + k) / p.ratio, rel=1e-3)


def test_elements_and_product_order() -> None:
    p = LinkageParams()
    s = np.array([2j * np.pi * 3.0])
    # ideal transformer conserves power: T1 ω1 = T2 ω2 for e = 1
    g = tp.gear(s, LinkageParams(efficiency_backward=1.0), "backward")[0]
    t2, w2 = 5.0, 0.3
    t1, w1 = g @ np.array([t2, w2])
    assert t1 * w1 == pytest.approx(t2 * w2)
    assert np.linalg.det(tp.gear(s, p, "backward")[0]) == pytest.approx(p.efficiency_backward)
    assert np.linalg.det(tp.gear(s, p, "forward")[0]) == pytest.approx(1 / p.efficiency_forward)
    # lossless elements are reciprocal (det = 1)
    for m in (tp.wheel(s, p), tp.column(s, p), tp.rack(s, p), tp.tire(s, p)):
        assert np.linalg.det(m[0]) == pytest.approx(1.0)
    # cascade = left-to-right product; the order matters (a spring then a mass ≠ a mass then a spring)
    a, b = tp.column(s, p), tp.wheel(s, p)
    assert np.allclose(tp.cascade(a, b), a @ b)
    assert not np.allclose(tp.cascade(a, b), tp.cascade(b, a))
    with pytest.raises(ValueError, match="direction"):
        tp.efficiency_factor(p, "sideways")  # type: ignore[arg-type]


def test_impedance_and_hybrid_conversions_round_trip_and_known_values() -> None:
    p = LinkageParams()
    k = tp.steering_chain(S, p)
    z = tp.impedance(k)
    assert np.allclose(tp.chain_from_impedance(z), k, rtol=1e-12, atol=0)
    h = tp.hybrid(k)
    assert np.allclose(tp.chain_from_hybrid(h), k, rtol=1e-12, atol=0)
    # h11 = input impedance with the far end free (T2 = 0); Z11 = T1/ω1 with ω2 = 0 (the road wheels blocked)
    assert np.allclose(h[..., 0, 0], tp.input_impedance(k))
    assert np.allclose(z[..., 0, 0], tp.input_impedance(k, load=1e15), rtol=1e-6)
    # the transparent teleoperator: identity chain ↔ H = [[0, 1], [−1, 0]] (Hannaford 1989)
    ident = np.broadcast_to(np.eye(2, dtype=complex), (3, 2, 2)).copy()
    assert np.allclose(tp.hybrid(ident), [[0, 1], [-1, 0]])
    # reciprocity: a lossless chain has Z12 = Z21 (det = 1); the lossy gear breaks it by the factor e
    zl = tp.impedance(tp.steering_chain(S, LinkageParams(efficiency_backward=1.0)))
    assert np.allclose(zl[..., 0, 1], zl[..., 1, 0])
    assert np.allclose(z[..., 0, 1] / z[..., 1, 0], p.efficiency_backward)
    with pytest.raises(ZeroDivisionError, match="C = 0"):
        tp.impedance(tp.wheel(S, p))   # a rigid inertia has no impedance form


def test_linear_tire_load_is_a_spring() -> None:
    """The tire element alone: T1 = (K_a/s) ω = K_a δ — a static torque per angle, as M = −K_a δ."""
    p = LinkageParams()
    s = np.array([1j * 0.01])
    z = tp.input_impedance(tp.tire(s, p))
    assert (z * s)[0] == pytest.approx(p.aligning_stiffness)


@pytest.mark.parametrize("bad", [{"ratio": 0.0}, {"efficiency_forward": 1.2}, {"rack_mass": -1.0},
                                 {"rack_mass": 0.0, "road_wheel_inertia": 0.0}, {"column_stiffness": float("nan")}])
def test_params_validate(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        LinkageParams(**bad)
