"""``minisim cosim``: simulated seconds per wall second for the platoon scenario at the live rates, and where a tick
goes (wall time per part of the cabin, the part that caps the speed first).

Runs in a process of its own (libsumo: one world per process), recording to a temporary MCAP file as the CLI does.
"""

from __future__ import annotations

import multiprocessing
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.common import Report, Row, no_report

NAME = "cosim"


def _measure(duration: float, sync_hz: float | None = None, cueing_hz: float | None = None,
             seat_hz: float | None = None, vehicle_publish_hz: float | None = None) -> dict[str, Any]:
    """One cosim run; None: the live default (services.common.rates)."""
    import logging

    from services.common import rates
    from services.common.record import McapSink
    from services.cosim.cabin import Cabin, CosimOptions
    from services.gateway_can.gateway import GatewayOptions

    logging.getLogger("canopen").setLevel(logging.WARNING)
    sync = sync_hz or rates.SYNC_HZ
    with tempfile.TemporaryDirectory() as d:
        gw = GatewayOptions(sync_hz=sync, state_every=max(1, round(sync / rates.DRIVES_STATE_HZ)))
        cabin = Cabin(CosimOptions(duration=duration, gateway=gw, cueing_hz=cueing_hz,
                                   seat_hz=seat_hz or rates.SEAT_HZ,
                                   vehicle_publish_hz=vehicle_publish_hz or rates.VEHICLE_PUBLISH_HZ))
        sink = McapSink(Path(d) / "bench.mcap")
        cabin.sink = sink
        try:
            t0 = time.perf_counter()
            cabin.run()
            wall = time.perf_counter() - t0
        finally:
            sink.finish()
            cabin.close()
        s = cabin.summary()
        return {"wall": wall, "simulated": s["simulated_s"], "parts": dict(cabin.wall_ns), "ok": s["ok"],
                "messages": sink.total, "ticks": cabin.f.ticks}


def run(*, quick: bool = False, report: Report = no_report) -> list[Row]:
    from services.common import rates

    duration = 5.0 if quick else 20.0
    report(f"platoon, {duration:g} s simulated")
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        r = pool.apply(_measure, (duration,))
        report("the same at the previous rates: vehicle/state, cueing, seat and SYNC at 1 kHz")
        old = pool.apply(_measure, (duration, 1000.0, 1000.0, 1000.0, 1000.0))
    ratio = r["simulated"] / r["wall"]
    rows = [Row(NAME, "speed", round(ratio, 2), "× real time",
                f"platoon {r['simulated']:g} s at the live rates (vehicle steps 1 kHz, vehicle/state "
                f"{rates.VEHICLE_PUBLISH_HZ:g} Hz, cueing/seat {rates.CUEING_HZ:g} Hz, SYNC {rates.SYNC_HZ:g} Hz), "
                f"MCAP on; verdict {'ok' if r['ok'] else 'NOT ok'}; goal ≥ 10×")]
    ticks = r["ticks"]
    parts: dict[str, int] = r["parts"]
    record = parts.pop("record", 0)
    total = sum(parts.values())
    for name, ns in sorted(parts.items(), key=lambda kv: -kv[1]):
        rows.append(Row(NAME, f"tick: {name}", round(ns / ticks / 1e3, 1), "µs",
                        f"{100 * ns / total:.0f} % of a tick"))
    rows.append(Row(NAME, "tick: MCAP encode + write", round(record / ticks / 1e3, 1), "µs",
                    f"inside the parts above; {r['messages'] / r['simulated']:.0f} messages per simulated s"))
    rows.append(Row(NAME, "speed at the previous rates (all 1 kHz)", round(old["simulated"] / old["wall"], 2),
                    "× real time", f"baseline, same run; verdict {'ok' if old['ok'] else 'NOT ok'}"))
    top = max(parts.items(), key=lambda kv: kv[1])
    rows.append(Row(NAME, "the part that caps it", round(top[1] / ticks / 1e3, 1), "µs per tick", top[0]))
    return rows
