"""The offline optimum: the best any motion within the limits could do on a whole trace, known in advance.

Issue 14 asks that a goal out of reach be shown so with a bound, not by moving the goal. This module computes
that bound: the platform motion that minimises the driver's perceived specific-force error over the *whole*
trace, with full preview, subject only to the platform's limits — one sparse QP, solved by OSQP::

    min  Σ_k h·ê²_(k+1)            ê = C_o ze: the otolith's response to (vehicle − simulator) specific force
    s.t. x' = x + v h + a h²/2,  v' = v + a h,  θ' = θ + ω h           (a, ω held over each interval h)
         ze' = Φ_o ze + Γ_o (w − a − g·θ)                              (otolith, exact ZOH; w the vehicle's force)
         |x| ≤ x_max, |v| ≤ v_max, |a| ≤ a_max, |θ| ≤ θ_max, |ω| ≤ θ̇_max;   everything at rest at k = 0

It is a lower bound for every algorithm (causal or not) under the same limits and the same otolith model: it
has no stopping-distance constraint, no envelope margin and the whole future. It bounds the cueing's rail and
tilt, the seat as a pure rotation: the cabin's bust restitution and the head's swing −r·θ̈ are not in it. Two
simplifications, in its favour or neutral: the tilt's gravity is linearised (g·θ instead of g·sin θ, 0.5 % at
10°), and it runs on a coarser grid ``h`` (the trace is averaged over each interval; the otolith's fastest time
constant is 0.66 s, so h = 0.1 s resolves it). The result is evaluated again through
:mod:`services.cueing.evaluate` on that grid, with the exact sin θ, beside the no-motion figure of the same grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from services.common.physics import G
from services.cueing.base import MotionLimits, guard_array
from services.cueing.evaluate import perceive
from services.cueing.lti import FloatArray, zoh
from services.cueing.mpc import prediction_model
from services.cueing.vestibular import OtolithParams, VestibularParams

__all__ = ["Bound", "offline_optimum"]

REGULARISATION = 1e-9  # [(m/s²)⁻²·s] on a and ω: makes P positive definite without changing the optimum visibly


@dataclass(frozen=True, slots=True)
class Bound:
    """The optimum on the grid ``h``: its cues (N, 5, CUE_COLUMNS), its RMS perceived error and the no-motion
    figure on the same grid [m/s²], and OSQP's status."""

    h: float
    cues: FloatArray
    rms_perceived_error_mps2: float
    no_motion_rms_perceived_error_mps2: float
    status: str

    @property
    def ratio(self) -> float:
        """RMS perceived error of the optimum / that of no motion."""
        e0 = self.no_motion_rms_perceived_error_mps2
        return self.rms_perceived_error_mps2 / e0 if e0 > 0 else 0.0


def offline_optimum(ax: FloatArray, dt: float, limits: MotionLimits, *, tilt: bool, h: float = 0.1,
                    otolith: OtolithParams | None = None, max_iter: int = 200_000) -> Bound:
    """The offline optimum of ``ax`` (N,) [m/s²] sampled at ``dt``, on a grid of ``h`` (a multiple of ``dt``).

    ``tilt``: whether the cabin may rotate the driver (a condition with the seat); the rail's limits are those of
    ``limits`` (all zero: the rail still)."""
    if not (h > 0 and dt > 0):
        raise ValueError(f"h and dt must be > 0, got h={h!r}, dt={dt!r}")
    block = max(1, round(h / dt))
    h = block * dt
    u, _, _ = guard_array(np.asarray(ax, dtype=np.float64).reshape(-1), 0.0)
    n = u.size // block
    if n < 2:
        raise ValueError(f"the trace is shorter than two intervals of {h} s")
    w = u[: n * block].reshape(n, block).mean(axis=1)
    oto = otolith or OtolithParams()
    tilt = tilt and limits.tilt_rad > 0 and limits.tilt_rate_radps > 0
    ac, bc, c = prediction_model(oto, tilt)  # the MPC's own model: [x, v, (θ), ze₁, ze₂], inputs [a, (ω), w]
    nx, nu = bc.shape[0], bc.shape[1] - 1
    iz = nx - 2
    phi, gam = zoh(ac, bc, h)
    gu, gw = gam[:, :nu], gam[:, nu]
    # variables: ξ_1 … ξ_n (nx each), then u_0 … u_{n−1} (nu each)
    nxi = n * nx
    p_xi = sp.kron(sp.eye(n), sp.csc_matrix(np.pad(2 * h * np.outer(c, c), ((iz, 0), (iz, 0)))))
    p_u = sp.eye(n * nu) * (2 * h * REGULARISATION)
    pm = sp.block_diag((p_xi, p_u), format="csc")
    # dynamics: ξ_{k+1} − Φ ξ_k − Γ_u u_k = Γ_w w_k  (ξ_0 = 0)
    a_dyn = sp.hstack((sp.eye(nxi) - sp.kron(sp.eye(n, k=-1), sp.csc_matrix(phi)),
                       -sp.kron(sp.eye(n), sp.csc_matrix(gu))))
    b_dyn = np.concatenate([gw * wk for wk in w])
    lo_x = [-limits.position_m, -limits.velocity_mps] + ([-limits.tilt_rad] if tilt else []) + [-np.inf, -np.inf]
    lo_u = [-limits.acceleration_mps2] + ([-limits.tilt_rate_radps] if tilt else [])
    a_box = sp.eye(nxi + n * nu)
    lo_box = np.concatenate((np.tile(lo_x, n), np.tile(lo_u, n)))
    am = sp.vstack((a_dyn, a_box), format="csc")
    lo = np.concatenate((b_dyn, lo_box))
    hi = np.concatenate((b_dyn, -lo_box))
    solver = osqp.OSQP()
    solver.setup(sp.triu(pm, format="csc"), np.zeros(nxi + n * nu), am, lo, hi, verbose=False, eps_abs=1e-7,
                 eps_rel=1e-7, max_iter=max_iter, polishing=True)
    res = solver.solve(raise_error=False)  # the status says what happened (checked below)
    z = np.asarray(res.x if res.x is not None else [np.nan], float)
    if z.size != nxi + n * nu or not np.all(np.isfinite(z)):
        raise RuntimeError(f"the offline optimum was not found (OSQP: {res.info.status})")
    xi = z[:nxi].reshape(n, nx)
    uu = z[nxi:].reshape(n, nu)
    cues = np.zeros((n, 5))
    cues[:, 0] = np.concatenate(([0.0], xi[:-1, 0]))  # the state at the start of each interval
    cues[:, 1] = np.concatenate(([0.0], xi[:-1, 1]))
    cues[:, 2] = uu[:, 0]
    if tilt:
        cues[:, 3] = np.concatenate(([0.0], xi[:-1, 2]))
        cues[:, 4] = uu[:, 1]
    # what the driver feels over each interval: the held acceleration and the mean tilt of the interval
    tilt_mid = cues[:, 3] + 0.5 * h * cues[:, 4]
    ves = VestibularParams(otolith=oto)
    ev = perceive(w, cues[:, 2] + G * np.sin(tilt_mid), np.zeros(n), cues[:, 4], h, ves)
    err = ev.perceived_vehicle - ev.perceived_sim
    return Bound(h, cues, float(np.sqrt(np.mean(err * err))), float(np.sqrt(np.mean(ev.perceived_vehicle ** 2))),
                 str(res.info.status))
