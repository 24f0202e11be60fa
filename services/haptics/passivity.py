"""Time-domain passivity observer and controller (Hannaford & Ryu 2002) at the steering wheel's 1 kHz port.

Source: B. Hannaford and J.-H. Ryu, "Time-domain passivity control of haptic interfaces", IEEE Trans. Robotics
and Automation 18(1):1–10, 2002. A network is passive when the energy that entered it is never negative,
E(n) = Σ_k P_k(n) ≥ 0 (eq. (3) of the paper, with zero initial stored energy or that energy added to E(0)). The
passivity observer (PO) adds up the energy that enters the rendered network; the passivity controller (PC) is an
adaptive series damper α at the port that, when E(n) < 0, dissipates exactly the excess over the next sample::

    E(n) = E(n−1) + ΔE_port(n) + ΔE_road(n)
    α(n) = −E(n)/(ΔT ω(n)²)  if E(n) < 0 and |ω(n)| > ω_floor,  else 0       (paper eq. (10), impedance causality)
    τ(n) = τ_VE(n) − α(n) ω(n)

The observed network here is the controller's virtual linkage (:mod:`services.haptics.controller`), a two-port:

* wheel port: ΔE_port(n) = −τ(n−1)·(θ(n) − θ(n−1)): the torque the motor held over the last interval times the
  measured displacement (exact for a zero-order-hold torque; the paper's τ(n)ω(n)ΔT is its rectangle
  approximation). The PC's own torque is part of τ, so the energy it dissipates is counted without a separate
  term (the paper adds α(n−1)ω(n−1)²ΔT explicitly);
* road port: ΔE_road(n) = Σ τ_road Δθ_p, the work of the (lossy-gear) aligning moment on the virtual rack over
  the same interval. The road is a legitimate source (the wheel returns by itself); counting its work as input
  keeps the PO from damping it away.

Two practical bounds (not in the paper): α is capped at ``max_damping`` (α → ∞ as ω → 0; the torque saturation
would clip it anyway), and the observed energy is capped at the energy the network stores now plus
``energy_margin``: E(n) ≤ E_stored(n) + margin. The observed energy of a passive network is its stored energy plus
all it ever dissipated; without the cap the dissipation credit grows for ever (minutes of driving through the
virtual dampers) and hides any later generation — the known weakness of the plain observer. The stored energy is
known exactly (the network is the controller's own model), so releasing it never triggers the controller, and
capping only lowers E, so E ≥ 0 is still sufficient for passivity (in the spirit of the reference-energy
following of Ryu, Preusche, Hannaford & Hirzinger 2005, IEEE Trans. Control Systems Technology 13(5)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

__all__ = ["PassivityParams", "PassivityState", "initial_state", "observe"]


@dataclass(frozen=True, slots=True)
class PassivityParams:
    """Passivity observer/controller settings."""

    enabled: bool = True  # False: observe only (α = 0)
    max_damping: float = 2.0  # [N·m·s/rad] cap on α (a sampled spring k needs ΔT·k/2, Colgate: 0.25 at 500 N·m/rad)
    velocity_floor: float = 1e-3  # [rad/s] below it no damping is injected (nothing to dissipate with)
    energy_margin: float = 0.1  # [J] credit allowed above the stored energy (numerical energy error of the model)
    tolerance: float = 5e-3  # [J] how far below 0 the observed energy may go (one sample's worth before the PC acts)

    def __post_init__(self) -> None:
        for name in ("max_damping", "velocity_floor", "energy_margin", "tolerance"):
            v = getattr(self, name)
            if not (v >= 0 and not math.isnan(v)):
                raise ValueError(f"{name} must be >= 0, got {v!r}")


class PassivityState(NamedTuple):
    energy: float  # [J] observed energy E(n) (after the cap)
    alpha: float  # [N·m·s/rad] damping to inject at this sample
    dissipated: float  # [J] energy the PC removed so far (Σ α ω Δθ, estimated as α ω² ΔT)
    min_energy: float  # [J] lowest E(n) seen
    active: int  # samples with α > 0


def initial_state(stored_energy: float = 0.0) -> PassivityState:
    """E(0) = the energy the network stores at the start (e.g. a pre-twisted torsion bar)."""
    e = max(float(stored_energy), 0.0)
    return PassivityState(e, 0.0, 0.0, e, 0)


def observe(s: PassivityState, energy_in: float, velocity: float, dt: float, p: PassivityParams,
            stored: float = 0.0) -> PassivityState:
    """Add the energy that entered over the last interval (capped at ``stored`` + margin) and choose α."""
    e = s.energy + energy_in
    cap = stored + p.energy_margin
    if e > cap:
        e = cap
    alpha = 0.0
    if p.enabled and e < 0.0 and abs(velocity) > p.velocity_floor:
        alpha = min(-e / (dt * velocity * velocity), p.max_damping)
    return PassivityState(e, alpha, s.dissipated + alpha * velocity * velocity * dt, min(s.min_energy, e),
                          s.active + (alpha > 0.0))
