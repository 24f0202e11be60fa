"""The controller on the emulated wheel axis (services.platform.plant, [wheel] of config/platform.toml) at 1 kHz,
motor current demand = τ/k_t: wheel return at 60 km/h coupled to the vehicle model, and bounded, passive
behaviour under an adversarial driver (Hypothesis)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.haptics import controller as ctl
from services.haptics.plots import WheelReturn, simulate_wheel_return, wheel_return_figures
from services.platform import plant

P = ctl.load_haptics_params()
WP = plant.load_platform()[2]


@pytest.fixture(scope="module")
def wheel_return() -> tuple[WheelReturn, dict[str, Any]]:
    r = simulate_wheel_return(P)
    return r, wheel_return_figures(r)


def test_released_wheel_returns_to_centre_without_sustained_oscillation(
        wheel_return: tuple[WheelReturn, dict[str, Any]]) -> None:
    """Held at 30° at 60 km/h (a_y ≈ 3 m/s², M ≈ −87 N·m: η_b M/n ≈ −4.6 N·m on the wheel), then released.
    Free-control response of a car: the wheel swings back through the centre, overshoots, and the amplitude of
    successive peaks decays (each ratio < 1, the first below 0.6); it ends near the centre (Coulomb friction
    leaves a residual)."""
    r, f = wheel_return
    assert f["angle_at_release_deg"] == pytest.approx(30.0, abs=0.1)
    assert 2.5 < f["ay_at_release_mps2"] < 3.5
    m = f["aligning_at_release_nm"]
    assert isinstance(m, float) and m < 0
    assert f["torque_at_release_nm"] == pytest.approx(P.linkage.efficiency_backward * m / P.linkage.ratio, rel=0.02)
    peaks = f["peaks_deg"]
    ratios = f["decay_ratios"]
    assert isinstance(peaks, list) and isinstance(ratios, list)
    assert len(peaks) >= 2 and peaks[1] < 0                        # it swings through the centre
    assert all(x < 1.0 for x in ratios) and ratios[0] < 0.6
    assert abs(f["final_angle_deg"]) < 2.0
    # no sustained oscillation: the last 2 s move less than 1° peak to peak
    late = r.angle[r.t > r.t[-1] - 2.0]
    assert math.degrees(float(np.ptp(late))) < 1.0


def test_passivity_energy_never_negative_in_the_wheel_return(wheel_return: tuple[WheelReturn, dict[str, Any]]) -> None:
    _, f = wheel_return
    assert f["min_energy_j"] >= -P.passivity.tolerance


segments = st.lists(
    st.tuples(st.sampled_from(["const", "pump", "brake"]), st.floats(-5.0, 5.0), st.integers(5, 400)),
    min_size=1, max_size=12)


@given(segs=segments, speed=st.floats(0.0, 40.0), k_align=st.floats(0.0, 6000.0))
@settings(max_examples=60, deadline=None)
def test_adversarial_hand_keeps_wheel_speed_bounded_and_loop_passive(
        segs: list[tuple[str, float, int]], speed: float, k_align: float) -> None:
    """The driver's hand: constant torques, 'pump' (|H| in phase with the wheel velocity: the most power a hand of
    that strength can inject) and 'brake' (against it), switched at random, |τ_h| ≤ 5 N·m; the road is a linear
    tire whose aligning moment M = −K δ follows the measured wheel angle one sample late (as over the bus).

    Passivity of the loop: the wheel's kinetic energy never exceeds the work the hand has done (+ a small
    tolerance for the current loop's lag and the sampled tire spring); the observer stays above −tolerance; the
    wheel speed stays below what that work could give the rim alone, and below the terminal speed of a 5 N·m hand
    against the rim's own damping and the rendered wheel damping once the motor torque saturates,
    5/(0.05 + 0.02) = 71 rad/s."""
    ps = plant.initial_state(WP)
    hs = ctl.initial_state(P)
    m_al = 0.0
    work = 0.0
    max_w = 0.0
    min_e = 0.0
    max_work = 0.0
    for kind, h, n in segs:
        for _ in range(n):
            hs, o = ctl.step(hs, ctl.HapticsInput(ps.position, ps.velocity, m_al, speed), P)
            if kind == "pump":
                hand = abs(h) * (1.0 if ps.velocity >= 0 else -1.0)
            elif kind == "brake":
                hand = -abs(h) * (1.0 if ps.velocity >= 0 else -1.0)
            else:
                hand = h
            q0 = ps.position
            ps = plant.step(ps, o.torque / WP.k_t, P.controller.dt, WP, load=hand)
            work += hand * (ps.position - q0)
            m_al = -k_align * ps.position / P.linkage.ratio
            ke = 0.5 * WP.J * ps.velocity ** 2
            assert ke <= max(work, 0.0) + 0.05, (ke, work)
            max_w = max(max_w, abs(ps.velocity))
            max_work = max(max_work, work)
            min_e = min(min_e, o.energy)
    assert min_e >= -P.passivity.tolerance
    assert max_w <= math.sqrt(2 * (max_work + 0.05) / WP.J)
    assert max_w < 5.0 / (WP.damping + P.linkage.wheel_damping)
