"""Headway metrics of a car-following run (paper §IV.C: mean headway time HT and VARdec), pure numpy.

Input: one ego's samples over time — ``t`` [s] strictly increasing, ``gap`` [m] bumper-to-bumper distance
from the ego's front bumper to the leader's rear bumper (NaN when there is no leader), ``ego_speed`` [m/s],
``ego_accel`` [m/s²] (longitudinal, negative when braking) and ``lead_speed`` [m/s] (NaN without leader).
Sampling may be irregular: each sample ``i`` carries the duration ``dt_i = t[i+1] − t[i]`` (the last sample
repeats the previous interval), and every mean, SD and variance below is weighted by ``dt_i`` so that a
recording at 100 Hz and one at 1 kHz of the same run give the same figures.

Definitions (the parameters are :class:`HeadwayParams`):

* **Car-following sample**: a leader is present (``gap`` finite), ``0 < gap < g_max_m`` and
  ``ego_speed > v_min_mps``. A **car-following phase** is a maximal run of consecutive car-following samples
  whose duration ``Σ dt_i`` is at least ``min_duration_s``; shorter runs (a leader cutting in and leaving,
  the ego crawling through a jam) are ignored. ``following_s`` is the total duration of the phases.
* **Time headway** (HT) of a sample: ``HT = gap / ego_speed`` [s] (bumper-to-bumper, i.e. the time the ego
  needs to reach the leader's current rear position at its current speed). ``mean_headway_time_s`` and
  ``sd_headway_time_s`` are the time-weighted mean and population standard deviation (ddof = 0) of HT over
  all car-following-phase samples. ``None`` when there is no phase.
* **Distance headway**: ``mean_distance_headway_m`` is the time-weighted mean bumper-to-bumper ``gap`` [m]
  over the same samples (add the leader's length for the front-to-front spacing of traffic flow theory).
* **VARdec**: the paper (§IV.C) says "VARdec indication refers to the changes of deceleration". We take the
  deceleration signal ``d = −a`` on the samples where the ego decelerates, ``a < −a_min_mps2`` (default
  0.1 m/s², below which the car is cruising and ``d`` is noise), over the **whole run** (braking to a stop
  ends the car-following phase at ``v_min``, but is the manoeuvre of interest), and report the
  time-weighted population variance ``Var(d) = Σ dt_i (d_i − d̄)² / Σ dt_i`` [m²/s⁴]. ``None`` when the ego
  never decelerates. A smooth driver brakes at a steady rate (low VARdec), a jerky one pumps the brake.
* **Minimum TTC**: on samples with a leader, ``gap > 0`` and closing speed ``c = ego_speed − lead_speed > 0``,
  ``TTC = gap / c`` [s]; ``min_ttc_s`` is its minimum over the whole run, ``None`` if the ego never closes in.
* **Collisions**: the number of events where ``gap ≤ 0`` with a leader present, counted at the sample where
  the condition becomes true (a contact lasting several samples is one collision).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class HeadwayParams:
    """Thresholds of the car-following phase and of the deceleration samples (see the module docstring)."""

    v_min_mps: float = 5.0  # [m/s] below this the ego is crawling / stopping, not following
    g_max_m: float = 100.0  # [m] farther than this the leader does not constrain the ego
    min_duration_s: float = 3.0  # [s] shortest run of car-following samples that counts as a phase
    a_min_mps2: float = 0.1  # [m/s²] |a| below this with a < 0 is not a deceleration (VARdec)

    def __post_init__(self) -> None:
        for name in ("v_min_mps", "g_max_m", "min_duration_s", "a_min_mps2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if self.g_max_m <= 0:
            raise ValueError(f"g_max_m must be > 0, got {self.g_max_m!r}")


@dataclass(frozen=True, slots=True)
class HeadwayMetrics:
    """Summary of one ego's run; ``None`` where the quantity is undefined (see the module docstring)."""

    mean_headway_time_s: float | None  # [s] time-weighted mean of gap / ego speed over car-following phases
    sd_headway_time_s: float | None  # [s] population SD (ddof = 0) of the same
    mean_distance_headway_m: float | None  # [m] time-weighted mean bumper-to-bumper gap over the phases
    var_deceleration: float | None  # [m²/s⁴] VARdec: variance of −a over samples with a < −a_min
    min_ttc_s: float | None  # [s] min gap / closing speed over closing samples
    collisions: int  # [-] number of gap ≤ 0 onsets
    following_s: float  # [s] total duration of the car-following phases


def sample_durations(t: FloatArray) -> FloatArray:
    """``dt_i = t[i+1] − t[i]``, the last sample repeating the previous interval (1 s for a single sample)."""
    if t.size == 0:
        return np.zeros(0)
    if t.size == 1:
        return np.ones(1)
    d = np.diff(t)
    return np.append(d, d[-1])


def car_following_mask(t: FloatArray, gap: FloatArray, ego_speed: FloatArray,
                       p: HeadwayParams = HeadwayParams()) -> BoolArray:
    """Samples that belong to a car-following phase (runs of car-following samples lasting ≥ min_duration_s)."""
    with np.errstate(invalid="ignore"):
        cand = np.isfinite(gap) & (gap > 0) & (gap < p.g_max_m) & (ego_speed > p.v_min_mps)
    dt = sample_durations(t)
    out = np.zeros_like(cand)
    # run boundaries: indices where cand switches
    edges = np.flatnonzero(np.diff(np.concatenate(([False], cand, [False])).astype(np.int8)))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        if float(dt[start:stop].sum()) >= p.min_duration_s - 1e-9:
            out[start:stop] = True
    return out


def _weighted_mean_var(x: FloatArray, w: FloatArray) -> tuple[float, float]:
    wsum = float(w.sum())
    mean = float((w * x).sum() / wsum)
    var = float((w * (x - mean) ** 2).sum() / wsum)
    return mean, max(var, 0.0)


def collision_count(gap: FloatArray) -> int:
    """Onsets of ``gap ≤ 0`` (NaN = no leader = no contact); a contact over several samples counts once."""
    with np.errstate(invalid="ignore"):
        contact = np.isfinite(gap) & (gap <= 0)
    onsets = contact & ~np.concatenate(([False], contact[:-1]))
    return int(onsets.sum())


def headway_metrics(t: npt.ArrayLike, gap: npt.ArrayLike, ego_speed: npt.ArrayLike, ego_accel: npt.ArrayLike,
                    lead_speed: npt.ArrayLike, p: HeadwayParams = HeadwayParams()) -> HeadwayMetrics:
    """HT mean/SD, distance headway, VARdec, minimum TTC and collisions of one run (module docstring)."""
    ta = np.asarray(t, dtype=np.float64)
    g = np.asarray(gap, dtype=np.float64)
    v = np.asarray(ego_speed, dtype=np.float64)
    a = np.asarray(ego_accel, dtype=np.float64)
    vl = np.asarray(lead_speed, dtype=np.float64)
    arrays = {"t": ta, "gap": g, "ego_speed": v, "ego_accel": a, "lead_speed": vl}
    for name, arr in arrays.items():
        if arr.ndim != 1 or arr.size != ta.size:
            raise ValueError(f"{name}: expected a 1-D array of {ta.size} samples, got shape {arr.shape}")
    if ta.size and not (np.all(np.isfinite(ta)) and np.all(np.diff(ta) > 0)):
        raise ValueError("t: must be finite and strictly increasing")
    dt = sample_durations(ta)

    follow = car_following_mask(ta, g, v, p)
    following_s = float(dt[follow].sum())
    mean_ht = sd_ht = mean_dh = None
    if follow.any():
        ht = g[follow] / v[follow]
        mean_ht, var_ht = _weighted_mean_var(ht, dt[follow])
        sd_ht = math.sqrt(var_ht)
        mean_dh, _ = _weighted_mean_var(g[follow], dt[follow])

    with np.errstate(invalid="ignore"):
        dec = np.isfinite(a) & (a < -p.a_min_mps2)
    var_dec = _weighted_mean_var(-a[dec], dt[dec])[1] if dec.any() else None

    with np.errstate(invalid="ignore", over="ignore"):   # a closing speed of 1e-300 m/s: a TTC of inf, not a warning
        closing = v - vl
        ok = np.isfinite(g) & (g > 0) & np.isfinite(closing) & (closing > 0)
        min_ttc = float(np.min(g[ok] / closing[ok])) if ok.any() else None

    return HeadwayMetrics(mean_headway_time_s=mean_ht, sd_headway_time_s=sd_ht, mean_distance_headway_m=mean_dh,
                          var_deceleration=var_dec, min_ttc_s=min_ttc, collisions=collision_count(g),
                          following_s=following_s)


class EgoSample(NamedTuple):
    """One time step of one ego, as read from a :class:`~services.traffic.world.Snapshot` or a recorded
    ``world/traffic`` message: ``gap`` and ``lead_speed`` are NaN without a leader."""

    t: float  # [s]
    ego_speed: float  # [m/s]
    ego_accel: float  # [m/s²]
    gap: float  # [m] bumper to bumper
    lead_speed: float  # [m/s]


class EgoSeries(NamedTuple):
    """Arrays of :class:`EgoSample` fields, in time order (the inputs of :func:`headway_metrics`)."""

    t: FloatArray
    ego_speed: FloatArray
    ego_accel: FloatArray
    gap: FloatArray
    lead_speed: FloatArray

    def time_headway(self, p: HeadwayParams = HeadwayParams()) -> FloatArray:
        """``gap / ego_speed`` [s] per sample, NaN without leader or below ``p.v_min_mps`` (undefined there)."""
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return np.where(np.isfinite(self.gap) & (self.ego_speed > p.v_min_mps), self.gap / self.ego_speed,
                            np.nan)

    def metrics(self, p: HeadwayParams = HeadwayParams()) -> HeadwayMetrics:
        return headway_metrics(self.t, self.gap, self.ego_speed, self.ego_accel, self.lead_speed, p)


def ego_series(samples: Iterable[EgoSample]) -> EgoSeries:
    """Samples sorted by ``t``; a sample whose ``t`` repeats an earlier one (a re-sent message) is dropped."""
    rows = sorted(samples, key=lambda s: s.t)
    keep: list[EgoSample] = []
    for s in rows:
        if math.isfinite(s.t) and (not keep or s.t > keep[-1].t):
            keep.append(s)
    cols = np.array(keep, dtype=np.float64).reshape(-1, 5).T
    return EgoSeries(*(np.ascontiguousarray(c) for c in cols))
