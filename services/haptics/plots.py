"""The wheel-return experiment (issue 7) and its figure: the controller on the emulated wheel axis, coupled to the
vehicle model, released at 60 km/h with 30° of wheel angle.

Closed loop at 1 kHz, the way the live system runs it (one sample of delay on every hop)::

    plant (services.platform.plant, [wheel] of config/platform.toml): current demand = τ/k_t, load = hand torque
    vehicle (services.vehicle.model): steer = measured wheel angle → aligning moment, speed
    controller (services.haptics.controller): wheel angle/velocity, aligning moment, speed → τ

The driver's hand holds the wheel (a stiff PD grip) on a ramp to 30° and waits until the car corners steadily,
then lets go at ``release_s``. ``python -m services.haptics.plots OUT.png`` writes the figure and prints the
figures of :func:`wheel_return_figures`.
"""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from services.haptics import controller as ctl
from services.haptics.controller import HapticsParams

__all__ = ["WheelReturn", "peaks", "plot_wheel_return", "simulate_wheel_return", "wheel_return_figures"]


@dataclass(frozen=True)
class WheelReturn:
    """Time series of the run, one row per 1 ms sample (SI: s, rad, rad/s, N·m, J)."""

    t: NDArray[np.float64]
    angle: NDArray[np.float64]  # wheel angle (plant)
    velocity: NDArray[np.float64]
    torque: NDArray[np.float64]  # controller command
    aligning: NDArray[np.float64]  # vehicle model's aligning moment
    energy: NDArray[np.float64]  # passivity observer
    damping: NDArray[np.float64]  # injected by the passivity controller
    hand: NDArray[np.float64]  # driver's hand torque
    ay: NDArray[np.float64]  # lateral acceleration
    release_s: float


def simulate_wheel_return(p: HapticsParams | None = None, *, speed_kmh: float = 60.0, angle_deg: float = 30.0,
                          release_s: float = 3.0, duration_s: float = 7.0) -> WheelReturn:
    """Run the experiment (deterministic; ≈ 1 s of CPU for 7 s simulated)."""
    from services.platform import plant
    from services.vehicle import model as car

    p = p or ctl.load_haptics_params()
    dt = p.controller.dt
    wp = plant.load_platform()[2]
    vp = car.load_vehicle_params()
    v_ref = speed_kmh / 3.6
    target = math.radians(angle_deg)
    n = round(duration_s / dt)
    cs = car.initial_state(vp, speed=v_ref, automatic=True)
    ps = plant.initial_state(wp)
    hs = ctl.initial_state(p)
    m_al, speed, ay = 0.0, v_ref, 0.0
    cols = np.zeros((n, 9))
    k_hand, c_hand, i_hand = 200.0, 6.0, 2000.0  # [N·m/rad], [N·m·s/rad], [N·m/(rad·s)]: a firm grip that ends up
    grip = 0.0                                    # exactly on its target (PID)
    for i in range(n):
        t = i * dt
        hs, o = ctl.step(hs, ctl.HapticsInput(ps.position, ps.velocity, m_al, speed), p)
        if t < release_s:
            err = target * min(t / 0.5, 1.0) - ps.position
            grip += i_hand * err * dt
            hand = k_hand * err + grip - c_hand * ps.velocity
        else:
            hand = 0.0
        ps = plant.step(ps, o.torque / wp.k_t, dt, wp, load=hand)
        throttle = min(max(0.25 + 0.5 * (v_ref - speed), 0.0), 1.0)
        cs, out = car.step(cs, car.Controls(throttle, 0.0, 0.0, 1, ps.position), vp, dt, automatic=True)
        m_al, speed, ay = out.aligning_torque, out.speed, out.ay
        cols[i] = (t, ps.position, ps.velocity, o.torque, m_al, o.energy, o.injected_damping, hand, ay)
    c = cols.T
    return WheelReturn(c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], release_s)


def peaks(t: NDArray[np.float64], x: NDArray[np.float64]) -> list[tuple[float, float]]:
    """(time, value) of the local extrema of ``x`` (sign changes of its difference), in order."""
    d = np.diff(x)
    idx = np.flatnonzero(np.sign(d[1:]) * np.sign(d[:-1]) < 0) + 1
    return [(float(t[i]), float(x[i])) for i in idx]


def wheel_return_figures(r: WheelReturn) -> dict[str, float | list[float]]:
    """Peaks of the wheel angle after the release (degrees; the first is the release angle), the ratios of
    successive peak amplitudes and the passivity figures."""
    after = r.t >= r.release_s
    i_rel = int(np.argmax(after))
    pk = [(float(r.t[i_rel]), float(r.angle[i_rel])), *peaks(r.t[after], r.angle[after])]
    amps = [abs(v) for _, v in pk]
    ratios = [b / a for a, b in itertools.pairwise(amps) if a > 1e-9]
    return {
        "angle_at_release_deg": math.degrees(float(r.angle[i_rel])),
        "aligning_at_release_nm": float(r.aligning[i_rel]),
        "torque_at_release_nm": float(r.torque[i_rel]),
        "ay_at_release_mps2": float(r.ay[i_rel]),
        "peaks_deg": [round(math.degrees(v), 3) for _, v in pk],
        "peak_times_s": [round(tt - r.release_s, 3) for tt, _ in pk],
        "decay_ratios": [round(x, 3) for x in ratios],
        "final_angle_deg": math.degrees(float(r.angle[-1])),
        "max_speed_radps": float(np.max(np.abs(r.velocity[after]))),
        "min_energy_j": float(np.min(r.energy)),
        "max_injected_damping": float(np.max(r.damping)),
    }


def plot_wheel_return(path: str | Path, r: WheelReturn | None = None) -> Path:
    """Write a PNG of the wheel-return run (angle, torques, passivity energy and damping); returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = r or simulate_wheel_return()
    f = wheel_return_figures(r)
    fig, ax = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    ax[0].plot(r.t, np.degrees(r.angle), lw=1.0, label="wheel angle")
    after = r.t >= r.release_s
    pk = peaks(r.t[after], r.angle[after])
    ax[0].plot([a for a, _ in pk], [math.degrees(b) for _, b in pk], "o", ms=4, label="peaks after release")
    ax[0].set_ylabel("wheel angle [°]")
    ax[1].plot(r.t, r.torque, lw=1.0, label="motor torque τ")
    ax[1].plot(r.t, r.hand, lw=0.8, label="hand torque")
    ax[1].plot(r.t, r.aligning / 16.0, lw=0.8, ls="--", label="aligning moment / n")
    ax[1].set_ylabel("torque [N·m]")
    ax[2].plot(r.t, r.energy, lw=1.0, label="observed energy E(n)")
    ax[2].set_ylabel("energy [J]")
    ax2 = ax[2].twinx()
    ax2.plot(r.t, r.damping, lw=0.8, color="tab:red", label="injected damping α")
    ax2.set_ylabel("α [N·m·s/rad]", fontsize=8)
    for a in ax:
        a.axvline(r.release_s, color="k", lw=0.6, ls=":")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, loc="upper right")
    ax2.legend(fontsize=7, loc="lower right")
    ax[-1].set_xlabel("t [s]  (dotted: hand released)")
    ratios = f["decay_ratios"]
    assert isinstance(ratios, list)
    fig.suptitle(f"Wheel return at 60 km/h from {f['angle_at_release_deg']:.1f}°: peak decay ratios "
                 f"{', '.join(f'{x:.2f}' for x in ratios[:4])}; min observed energy {f['min_energy_j']:.2e} J",
                 fontsize=9)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1 or args[0].startswith("-"):
        print("usage: python -m services.haptics.plots OUT.png", file=sys.stderr)
        return 2
    r = simulate_wheel_return()
    out = plot_wheel_return(args[0], r)
    print(out)
    for k, v in wheel_return_figures(r).items():
        print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
