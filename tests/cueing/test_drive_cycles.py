"""WLTC class 3b as a cueing trace: the figures of UN GTR 15's table, and the conversion's physics."""

from __future__ import annotations

import numpy as np
import pytest

from services.cueing.drive_cycles import WLTC3B_PHASES_S, wltc_class3b, wltc_class3b_speeds


def test_the_speed_table_is_gtr_15s() -> None:
    v = wltc_class3b_speeds() * 3.6
    # GTR 15, Annex 1, Table A1/12 (class 3b): 1800 s, maximum 131.3 km/h in the extra-high phase, stops at the
    # phases' ends; total distance 23.27 km (GTR 15 Annex 1 §3.3, Table A1/14 sums to 23 266 m)
    assert v.size == 1801 and v.max() == pytest.approx(131.3) and int(np.argmax(v)) > WLTC3B_PHASES_S[3][0]
    assert all(v[end] == 0.0 for _, end in WLTC3B_PHASES_S)
    assert float(np.sum(v[:-1] / 3.6)) == pytest.approx(23_266, rel=2e-3)


def test_the_acceleration_integrates_back_to_every_tabulated_speed() -> None:
    dt = 0.01
    t, ax, v = wltc_class3b(dt)
    table = wltc_class3b_speeds()
    assert t.size == 180_000 and t[-1] == pytest.approx(1800.0 - dt)
    # trapezoidal integral of the acceleration, sampled at the whole seconds
    integ = np.concatenate(([0.0], np.cumsum(0.5 * (ax[1:] + ax[:-1]) * dt)))
    k = np.arange(0, t.size, 100)
    assert np.max(np.abs(integ[k] - table[:-1])) < 2e-3          # [m/s]
    assert np.all(v >= -1e-12)                                    # monotone cubic: never backwards
    # the interpolation keeps the table's accelerations: its extremes are those of the 1 s speed steps (GTR 15's
    # largest: +1.667 and -1.500 m/s²), within what a cubic through them adds between the knots
    steps = np.diff(table)
    assert ax.max() == pytest.approx(steps.max(), rel=0.1)
    assert ax.min() == pytest.approx(steps.min(), rel=0.3)


def test_on_wltc_the_seats_tilt_makes_the_cabin_feel_the_drive_the_rail_alone_does_not() -> None:
    """Issue 14's finding, measured: on a real drive cycle the rail alone (classical washout, full rail) leaves the
    perceived error at the no-motion figure; with the seat rendering the classical tilt coordination (S-On, the
    seat back) the whole cabin's error falls well below it (0.37× when measured; asserted below 0.6×)."""
    from services.cueing import algorithms, evaluate
    from services.cueing.base import condition
    from services.seat import cueing as sc

    dt = 0.01
    _, ax, _ = wltc_class3b(dt)
    lim = condition("S-On").limits
    alg = algorithms.get("classical")
    rail, _ = alg.run(ax, algorithms.make_params(alg, limits=lim, dt=dt, tilt=False))
    tilted, _ = alg.run(ax, algorithms.make_params(alg, limits=lim, dt=dt, tilt=True))
    sp = sc.params_for("back", "S-On", dt)
    seat, _ = sc.run(ax, sp, a_platform=rail[:, 2], tilt=tilted[:, 3:5])
    rail_only = evaluate.evaluate(ax, rail, dt)
    cabin = evaluate.evaluate_cabin(ax, rail, seat[:, :3], dt, head_radius=sp.bust.head_radius)

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(x * x)))

    still = rms(cabin.perceived_vehicle)
    assert rms(rail_only.perceived_vehicle - rail_only.perceived_sim) > 0.97 * still
    assert rms(cabin.perceived_vehicle - cabin.perceived_sim) < 0.6 * still
    assert np.max(np.abs(seat[:, 0])) <= sp.angle_max + 1e-9
