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


def _measure(duration: float, sync_hz: float = 1000.0, cueing_hz: float | None = None,
             seat_hz: float = 1000.0) -> dict[str, Any]:
    import logging

    from services.common.record import McapSink
    from services.cosim.cabin import Cabin, CosimOptions
    from services.gateway_can.gateway import GatewayOptions

    logging.getLogger("canopen").setLevel(logging.WARNING)
    with tempfile.TemporaryDirectory() as d:
        gw = GatewayOptions(sync_hz=sync_hz, state_every=max(1, round(sync_hz / 250.0)))
        cabin = Cabin(CosimOptions(duration=duration, gateway=gw, cueing_hz=cueing_hz, seat_hz=seat_hz))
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
    duration = 5.0 if quick else 20.0
    report(f"platoon, {duration:g} s simulated")
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        r = pool.apply(_measure, (duration,))
        report("the same at SYNC 250 Hz, cueing and seat 250 Hz")
        low = pool.apply(_measure, (duration, 250.0, 250.0, 250.0))
    ratio = r["simulated"] / r["wall"]
    rows = [Row(NAME, "speed", round(ratio, 2), "× real time",
                f"platoon {r['simulated']:g} s, live rates (vehicle 1 kHz, SYNC 1 kHz), MCAP on; verdict "
                f"{'ok' if r['ok'] else 'NOT ok'}; goal ≥ 10×")]
    ticks = r["ticks"]
    parts: dict[str, int] = r["parts"]
    record = parts.pop("record", 0)
    total = sum(parts.values())
    for name, ns in sorted(parts.items(), key=lambda kv: -kv[1]):
        rows.append(Row(NAME, f"tick: {name}", round(ns / ticks / 1e3, 1), "µs",
                        f"{100 * ns / total:.0f} % of a tick"))
    rows.append(Row(NAME, "tick: MCAP encode + write", round(record / ticks / 1e3, 1), "µs",
                    f"inside the parts above; {r['messages'] / r['simulated']:.0f} messages per simulated s"))
    rows.append(Row(NAME, "speed at SYNC/cueing/seat 250 Hz", round(low["simulated"] / low["wall"], 2), "× real time",
                    f"vehicle and haptics still 1 kHz; verdict {'ok' if low['ok'] else 'NOT ok'}"))
    lp: dict[str, int] = low["parts"]
    lp.pop("record", None)
    top = max(lp.items(), key=lambda kv: kv[1])
    rows.append(Row(NAME, "  its largest part", round(top[1] / low["ticks"] / 1e3, 1), "µs", top[0]))
    return rows
