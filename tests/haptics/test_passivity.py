"""Passivity observer/controller (Hannaford & Ryu 2002): the observer's arithmetic, and the paper's motivating case
— a stiff virtual wall rendered by sample-and-hold, which returns a mass faster than it came (§II of the paper),
made passive by the controller."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.haptics import passivity
from services.haptics.passivity import PassivityParams

DT = 0.001


def test_observer_sums_energy_and_damps_exactly_the_deficit() -> None:
    p = PassivityParams(energy_margin=10.0)
    s = passivity.initial_state(0.2)
    assert s.energy == 0.2 and s.alpha == 0.0
    s = passivity.observe(s, -0.1, 2.0, DT, p)
    assert s.energy == pytest.approx(0.1) and s.alpha == 0.0          # still positive: no damping
    s = passivity.observe(s, -0.3, 2.0, DT, p)
    assert s.energy == pytest.approx(-0.2)
    # α = −E/(ΔT ω²) (paper eq. (10)), capped at max_damping: −(−0.2)/(0.001·4) = 50 → 2
    assert s.alpha == p.max_damping
    s2 = passivity.observe(passivity.initial_state(), -1e-3, 2.0, DT, p)
    assert s2.alpha == pytest.approx(1e-3 / (DT * 4.0))                 # 0.25 N·m·s/rad: dissipates 1 mJ in 1 ms
    assert s2.dissipated == pytest.approx(1e-3)
    assert s2.min_energy == pytest.approx(-1e-3) and s2.active == 1
    # no velocity, nothing to dissipate with; disabled, observe only
    assert passivity.observe(passivity.initial_state(), -1.0, 1e-5, DT, p).alpha == 0.0
    assert passivity.observe(passivity.initial_state(), -1.0, 2.0, DT, PassivityParams(enabled=False)).alpha == 0.0
    # the credit is capped at the stored energy + margin (the cap only lowers the observed energy)
    assert passivity.observe(passivity.initial_state(), 50.0, 0.0, DT, p).energy == p.energy_margin
    assert passivity.observe(passivity.initial_state(), 50.0, 0.0, DT, p, stored=3.0).energy == 3.0 + p.energy_margin
    assert passivity.observe(passivity.initial_state(), 1.0, 0.0, DT, p, stored=3.0).energy == 1.0
    with pytest.raises(ValueError):
        PassivityParams(max_damping=-1.0)


def bounce(k: float, mass: float, v0: float, pc: bool) -> tuple[float, float]:
    """A mass (no friction) at v0 < 0 hits a sampled wall τ = −k θ (θ < 0), zero-order hold at 1 kHz; the mass is
    integrated exactly between samples. Returns (exit speed, lowest observed energy)."""
    # α capped where the sampled damper itself stays passive-ish (α ΔT/m = 1 < 2), no cap on the credit
    p = PassivityParams(enabled=pc, max_damping=mass / DT, energy_margin=1e9)
    s = passivity.initial_state()
    q, v = 0.01, v0
    tau_prev, q_prev = 0.0, q
    for _ in range(20_000):
        s = passivity.observe(s, -tau_prev * (q - q_prev), v, DT, p)   # energy in to the wall (motor side)
        tau = (-k * q if q < 0 else 0.0) - s.alpha * v
        q_prev = q
        a = tau / mass
        q, v = q + v * DT + 0.5 * a * DT * DT, v + a * DT
        tau_prev = tau
        if q > 0.02 and v > 0:
            break
    return v, s.min_energy


@given(k=st.floats(50.0, 3000.0), v0=st.floats(0.5, 20.0))
@settings(max_examples=60, deadline=None)
def test_sampled_wall_gains_energy_without_pc_and_not_with_it(k: float, v0: float) -> None:
    """Hannaford & Ryu 2002 §II: the sampled wall does net work on the mass (exit speed > entry speed: +2.8 % at
    k = 50, +25 % at k = 3000 N·m/rad on 0.04 kg·m²), i.e. it is active; with the PC the mass leaves no faster than
    it came (to 0.5 %) and the observed deficit is smaller. It is not zero: the energy the wall stores while
    compressed counts as credit, so the PO only sees the excess once the release has used that credit up (the known
    limitation of the observer, paper §V)."""
    mass = 0.04
    v_off, e_off = bounce(k, mass, -v0, pc=False)
    v_on, e_on = bounce(k, mass, -v0, pc=True)
    assert v_off > v0 * (1 + 0.02) and e_off < 0
    assert v_on <= v0 * (1 + 5e-3)
    assert 0.7 * e_off <= e_on <= 0.0
