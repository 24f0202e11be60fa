"""The compiled loops (services/common/jit.py) give the numbers of their own Python source, bit for bit: the
plant's substeps and the drive emulator's velocity, CSP and CST loops, over random states and inputs of each axis.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from services.common.jit import python_of
from services.drives import emulator as E
from services.platform import plant as P

RAIL, SEAT, WHEEL = P.load_platform()
AXES: dict[str, P.PlantParams] = {"rail": RAIL, "seat": SEAT, "wheel": WHEEL}

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
small = st.floats(min_value=-2.0, max_value=2.0, allow_nan=False, allow_infinity=False)


def state(p: P.PlantParams, q: float, v: float, i: float, th: float, z: float) -> NDArray[np.float64]:
    qmax = p.end_stop * 1.2          # the wheel may sit beyond its end of lock (a spring), the others at it
    return P.to_array(P.PlantState(max(-qmax, min(qmax, q)), v, 0.0, i, p.k_t * i, th, False, 0.0, z))


def same(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
    return bool(np.array_equal(a, b, equal_nan=True))


@pytest.mark.parametrize("axis", AXES)
@settings(max_examples=60, deadline=None)
@given(q=small, v=small, i=finite, th=st.floats(0.0, 1.1), z=finite, demand=st.one_of(finite, st.just(math.nan)),
       load=finite, acc=small, n=st.integers(1, 12), open_loop=st.booleans(), voltage=finite)
def test_advance_is_its_python(axis: str, q: float, v: float, i: float, th: float, z: float, demand: float,
                               load: float, acc: float, n: int, open_loop: bool, voltage: float) -> None:
    p = AXES[axis]
    k = P._coefficients(p, 0.0005, n)
    a, b = state(p, q, v, i, th, z), state(p, q, v, i, th, z)
    P.advance(a, demand, 0.0005, n, k, load, acc, open_loop, voltage)
    python_of(P.advance)(b, demand, 0.0005, n, k, load, acc, open_loop, voltage)
    assert same(a, b)
    a2, b2 = state(p, q, v, i, th, z), state(p, q, v, i, th, z)
    P.advance_current(a2, demand, 0.0005, n, k, load, acc)
    python_of(P.advance_current)(b2, demand, 0.0005, n, k, load, acc)
    assert same(a2, b2)


def vparams(p: P.PlantParams, load: float) -> NDArray[np.float64]:
    ep = E.DEFAULT_PARAMS["rail"]
    return np.array([ep.velocity_bandwidth, ep.velocity_integral, 0.01, p.inertia, 5.0, p.k_t, load])


@pytest.mark.parametrize("axis", AXES)
@settings(max_examples=40, deadline=None)
@given(q=small, v=small, x1=small, integ=small, load=small, acc=small, n=st.integers(1, 8),
       ratio=st.floats(0.2, 3.0), seed=st.integers(0, 2**16))
def test_drive_loops_are_their_python(axis: str, q: float, v: float, x1: float, integ: float, load: float,
                                      acc: float, n: int, ratio: float, seed: int) -> None:
    p = AXES[axis]
    h = 0.002 / n
    k = P._coefficients(p, h, 5)
    vp = vparams(p, load)
    noise = np.random.default_rng(seed).standard_normal(n + 3)
    a, b = state(p, q, v, 0.0, 0.0, 0.0), state(p, q, v, 0.0, 0.0, 0.0)
    args = (noise, 2, n, h, 5, k, vp, integ, acc, q, x1, ratio, (x1 - q) / 0.002, 1e-5, 80.0)
    assert E._csp_steps(a, *args) == python_of(E._csp_steps)(b, *args)
    assert same(a, b)
    a, b = state(p, q, v, 0.0, 0.0, 0.0), state(p, q, v, 0.0, 0.0, 0.0)
    args2 = (v + x1, noise[0], h, 5, k, vp, integ, acc)
    assert E._velocity_step(a, *args2) == python_of(E._velocity_step)(b, *args2)
    assert same(a, b)
    a, b = state(p, q, v, 0.0, 0.0, 0.0), state(p, q, v, 0.0, 0.0, 0.0)
    args3 = (n, h, 5, k, x1 * p.current_peak, load, acc)
    assert E._cst_steps(a, *args3) == python_of(E._cst_steps)(b, *args3)
    assert same(a, b)


def test_noise_draws_follow_the_generator_across_blocks() -> None:
    """The CSP loop's draws come block after block of the axis' generator, as single draws would."""
    ax = E.DriveAxis("rail", RAIL, seed=3)
    ref = np.random.default_rng([3, ax.node_id]).standard_normal(3 * E._NOISE_BLOCK)
    start = ax._ni                             # the draws of the construction's first measurement
    got = [ax._gauss() for _ in range(E._NOISE_BLOCK - 5 - start)]
    noise, i = ax._draws(12)                   # 5 left in the block: the next block joins them
    got += noise[i:i + 12].tolist()
    ax._ni = i + 12
    got += [ax._gauss() for _ in range(E._NOISE_BLOCK)]
    assert got == ref[start:start + len(got)].tolist()
