"""The driver node's numeric part: observation plumbing from bus messages, replay from a CSV, coupling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.common.cli import UsageError
from services.common.messages import EgoHeadway, PlatformSetpoint, TrafficVehicle, VehicleState, WorldTraffic
from services.driver import models
from services.driver.node import DriverRunner
from services.driver.runner import read_replay


def traffic(gap: float, lead_speed: float, cabin: str = "cab0") -> WorldTraffic:
    return WorldTraffic(vehicles=[TrafficVehicle(id="lead", speed=lead_speed)],
                        egos=[EgoHeadway(cabin=cabin, vehicle_id="ego", leader_id="lead", gap=gap)])


def test_the_leader_of_this_cabin_makes_the_driver_brake() -> None:
    p = models.load_profile("normal")
    free = DriverRunner(p, 0.01)
    close = DriverRunner(p, 0.01)
    other = DriverRunner(p, 0.01)
    vs = VehicleState(t=0.0, speed=20.0, engine_rpm=2000.0, gear=4)
    for k in range(300):  # 3 s: longer than the reaction delay
        vs = VehicleState(t=k * 0.01, speed=20.0, engine_rpm=2000.0, gear=4)
        a = free.command(vs, None)
        b = close.command(vs, traffic(gap=8.0, lead_speed=10.0))
        c = other.command(vs, traffic(gap=8.0, lead_speed=10.0, cabin="cab7"))   # someone else's leader
    assert b.brake > 0.2 and b.throttle == 0.0
    assert a.brake == 0.0 and a.throttle > 0.0
    assert c.brake == a.brake and c.throttle == a.throttle
    assert a.source == "auto"


def test_replay_source_plays_on_vehicle_time(tmp_path: Path) -> None:
    f = tmp_path / "inputs.csv"
    f.write_text("t,throttle,brake,clutch,gear,steer\n0,0.5,0,0,1,0\n2,0,0.8,0,1,0.1\n")
    r = DriverRunner(models.load_profile("normal"), 0.01, replay=read_replay(str(f)))
    assert r.command(VehicleState(t=1.99), None).throttle == 0.5
    late = r.command(VehicleState(t=2.0), None)
    assert (late.brake, late.steer, late.source) == (0.8, 0.1, "replay")
    f.write_text("t,throttle,brake,clutch,gear,steer\n0,0.5,0,0,1,0\n0,0,0.8,0,1,0.1\n")
    with pytest.raises(UsageError, match="row 1"):
        read_replay(str(f))


def test_perception_coupling_feels_the_platform() -> None:
    p = models.load_profile("normal")
    import dataclasses

    coupled = DriverRunner(dataclasses.replace(p, perception_coupling=True, vestibular_weight=0.5), 0.01)
    felt = []
    for _ in range(6000):   # 60 s of a sustained 1 m/s² of specific force on the platform
        coupled.feel(PlatformSetpoint(acceleration=1.0))
        felt.append(coupled.vestibular_accel)
    # the otolith's lead (τa = 13.2 s > τL = 5.33 s) over-estimates the onset, then it settles on the stimulus
    # (its static gain K divided out): the step response of Telban & Cardullo 2005 eq. (2.2), computed by scipy
    from scipy import signal

    from services.cueing.vestibular import OtolithParams

    o = OtolithParams()
    num, den = o.tf()
    _, ref = signal.step(([c / o.K for c in num], den), T=np.arange(0, 60, 0.01))
    assert max(f for f in felt if f is not None) == pytest.approx(float(ref.max()), rel=0.02)
    assert felt[-1] == pytest.approx(1.0, rel=0.02)
