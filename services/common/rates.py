"""The cabin's default rates, one place for the live services, ``minisim up`` and ``minisim cosim`` [Hz].

Chosen by measurement (DESIGN.md, Timing and the CPU budget): on a 2-core machine each 1 kHz Zenoh link costs
~5 % of a core per subscriber and 7–8 % in its publisher, so what services *exchange* runs at the rate its
consumer needs, while the vehicle still *integrates* at 1 kHz. Every rate stays a command-line option.
"""

from __future__ import annotations

VEHICLE_HZ = 1000.0
"""Vehicle integration step (the cabin's master clock): the tyre and powertrain dynamics need 1 ms."""

VEHICLE_PUBLISH_HZ = 250.0
"""``vehicle/state``: the vehicle wakes and publishes every 4th step. It feeds the cueing and seat paths
(classical washout break frequencies below 2 Hz; the paper's platform bandwidth is a few Hz), the driver (125 Hz)
and traffic (100 Hz); 250 Hz keeps the sample-and-hold delay (2 ms mean) small against the 20 ms watchdog."""

CUEING_HZ = VEHICLE_PUBLISH_HZ
"""Rail cueing: one step per vehicle sample (``cueing/platform_setpoint`` at this rate); the gateway's jitter
buffer interpolates between samples at every SYNC."""

CUEING_MPC_HZ = 100.0
"""Rail cueing with the MPC (one QP per step)."""

SEAT_HZ = VEHICLE_PUBLISH_HZ
"""Seat cueing, like the rail's."""

SYNC_HZ = 500.0
"""CANopen SYNC: what a 1 Mbit/s bus carries with three axes mapped as the README says (10 frames per cycle:
~45 % nominal, ~54 % with worst-case bit stuffing at 500 Hz; 89–108 % at 1 kHz)."""

DRIVES_STATE_HZ = 250.0
"""``drives/state`` (every 2nd SYNC at 500 Hz): ample for evaluating perceived cues and for the page."""

TRAFFIC_HZ = 100.0
"""SUMO steps of 0.01 s."""

DRIVER_HZ = 125.0
"""The automatic driver's decisions (its model's reaction time is 0.6–1 s, its pedal lags 0.1–0.3 s). 125 Hz, not
100: its 8 ms period is a multiple of the vehicle's 4 ms and the SYNC's 2 ms, so with the phases below every
input waits the same 1 ms for the vehicle (at 100 Hz, alternately 1 and 3 ms); the driver's delays stay within
4 ms of their values in seconds (round(τ/dt) samples)."""


# Phases of the loops on one machine (RateLoop phase_s: deadlines at phase + k·period of CLOCK_MONOTONIC), in the
# order a driver input travels: the driver publishes at 0 (every 8 ms); the vehicle wakes 1 ms later (so every input
# waits ~1 ms for it, not up to 4 ms), steps, publishes; cueing answers in ~0.6 ms; the SYNC comes 1.2 ms after the
# vehicle's wake-up (the setpoint is there, not just missed). Measured driver → CAN on the rail, p50/p99: 4.3/6.4 ms
# unphased and 3.5/4.5 ms phased with the driver at 100 Hz (6.3 ms p99 in a busier run); 2.3/2.5 ms phased at
# 125 Hz. Across machines the phases are arbitrary and cost nothing.
DRIVER_PHASE_S = 0.0
VEHICLE_PHASE_S = 0.001
SYNC_PHASE_S = 0.0022


def cueing_hz(algorithm: str) -> float:
    return CUEING_MPC_HZ if algorithm == "mpc" else CUEING_HZ
