"""A real drive cycle as a vehicle trace for the cueing: WLTC class 3b (UN GTR No. 15, Annex 1, §3.3: the
worldwide harmonised light vehicles test cycle for vehicles of more than 34 W/kg and v_max ≥ 120 km/h).

Source of the numbers: the speed table of GTR 15 as the ``wltp`` package (European Commission JRC) carries it,
1801 samples at 1 Hz [km/h], checked against the table's own checksum (sum of the speeds, 83 758.6 km/h).

Conversion to ``(t, ax)``: the speeds are interpolated by a monotone cubic (PCHIP, Fritsch & Carlson 1980: no
overshoot, so never a negative speed between two stops) and its derivative is the longitudinal acceleration; the
specific force at the head is taken as that acceleration (a flat road, no pitch: what the cueing's ``ax`` is). By
construction ∫ax dt returns every tabulated speed exactly (tests/cueing/test_drive_cycles.py).
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PchipInterpolator

from services.cueing.lti import FloatArray

KMH = 1.0 / 3.6  # [m/s per km/h]
WLTC3B_CHECKSUM_KMH = 83_758.6
"""Sum of the 1801 tabulated speeds of class 3b (the ``wltp`` package's checksum of GTR 15's table)."""
WLTC3B_PHASES_S = ((0, 589), (590, 1022), (1023, 1477), (1478, 1800))
"""Low, medium, high and extra-high phases [s] (GTR 15, Annex 1, Table A1/12)."""


def wltc_class3b_speeds() -> FloatArray:
    """The 1801 speeds of WLTC class 3b at t = 0, 1, …, 1800 s [m/s], checked against the checksum."""
    from wltp.cycles import class3

    kmh = np.asarray(class3.class_data_b()["cycle"], dtype=np.float64)
    if kmh.size != 1801 or abs(float(kmh.sum()) - WLTC3B_CHECKSUM_KMH) > 0.05:
        raise ValueError(f"the wltp package's WLTC class 3b table is not GTR 15's ({kmh.size} samples, "
                         f"sum {kmh.sum():.1f} km/h)")
    return kmh * KMH


def wltc_class3b(dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(t, ax, v) of WLTC class 3b sampled every ``dt`` [s] over its 1800 s: acceleration [m/s²] and speed [m/s]."""
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt!r}")
    v = wltc_class3b_speeds()
    spline = PchipInterpolator(np.arange(v.size, dtype=np.float64), v)
    t = np.arange(0.0, float(v.size - 1), dt)
    return t, np.asarray(spline.derivative()(t)), np.asarray(spline(t))
