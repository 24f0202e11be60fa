"""``minisim traffic simulate | road | metrics``: the SUMO world offline, and headways of a recording."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from services.common.cli import Parser, UsageError, dispatch, parse, positive_float, read_csv, run_cli
from services.common.keys import WORLD_TRAFFIC
from services.common.messages import RoadGeometry, WorldTraffic, decoder
from services.traffic.metrics import EgoSample, EgoSeries, ego_series
from services.traffic.outputs import check_outputs_dir
from services.traffic.scenario import check_network, load_scenario, network_path

OUT_COLUMNS = ("t", "ego_x", "ego_y", "ego_speed", "ego_accel", "gap", "time_headway", "ttc", "lead_speed",
               "vehicles")


def outputs_dir(value: str) -> Path:
    """argparse type: a folder for SUMO's outputs (existing, or new in an existing parent), else one line why."""
    try:
        return check_outputs_dir(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_outputs_argument(p: argparse.ArgumentParser) -> None:
    """``--outputs DIR``: SUMO's fcd/tripinfo/ssm outputs and a copy of the scenario (services/traffic/outputs.py)."""
    p.add_argument("--outputs", type=outputs_dir, default=None, metavar="DIR",
                   help="write SUMO's fcd.xml, tripinfo.xml and ssm.xml (TTC, DRAC, PET of every vehicle) into DIR, "
                        "and the scenario, network and vehicle types SUMO loaded into DIR/scenario/ (default: off)")


def _ego_trace(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    p = Path(path)
    _, rows = read_csv(p)
    need = ("t", "x", "y", "yaw")
    if not rows or any(c not in rows[0] for c in need):
        raise UsageError(f"{p}: needs a header with {', '.join(need)} and at least one row")
    try:
        cols = [np.asarray([float(r[c]) for r in rows]) for c in need]
    except ValueError as exc:
        raise UsageError(f"{p}: {exc}") from None
    if not all(np.isfinite(c).all() for c in cols) or np.any(np.diff(cols[0]) <= 0):
        raise UsageError(f"{p}: values must be finite and t increasing")
    return cols[0], cols[1], cols[2], cols[3]


def simulate_main(argv: Sequence[str] | None, prog: str) -> int:
    from services.traffic.world import simulate

    p = Parser(prog=prog, description="Run a traffic scenario offline with SUMO and measure headways.")
    p.add_argument("--scenario", default="platoon")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="seconds (default: the lead's profile)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--ego-trace", default=None, metavar="CSV", help="ego pose over time: columns t, x, y, yaw")
    g.add_argument("--ego-model", choices=("idm",), default="idm", help="the ego driven by SUMO's IDM (default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cache", default=None, metavar="DIR")
    p.add_argument("--output", required=True, metavar="OUT.csv")
    p.add_argument("--summary", required=True, metavar="SUMMARY.json")
    p.add_argument("--plot", default=None, metavar="PNG", help="also draw gap, headway, speeds and TTC over time")
    add_outputs_argument(p)
    args = parse(p, argv)

    def body() -> int:
        for f in (args.output, args.summary, *([args.plot] if args.plot else [])):
            if not Path(f).parent.is_dir():
                raise UsageError(f"cannot write {f}: its folder does not exist")
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise UsageError(f"--duration must be positive, got {args.duration}")
        sc = load_scenario(args.scenario)
        net = network_path(sc, args.cache)
        check_network(sc, net)
        trace = _ego_trace(args.ego_trace) if args.ego_trace else None
        duration = args.duration if args.duration is not None else _profile_duration(sc)
        snaps, summary = simulate(sc, net, duration_s=duration, seed=args.seed,
                                  ego_model="external" if trace is not None else args.ego_model, ego_trace=trace,
                                  outputs=args.outputs)
        rows = [_row(s) for s in snaps]
        np.savetxt(args.output, np.asarray(rows, dtype=float), delimiter=",", header=",".join(OUT_COLUMNS),
                   comments="", fmt="%.6g")
        Path(args.summary).write_text(json.dumps(summary, indent=2))
        if args.plot:
            from services.traffic.plots import plot_headway
            from services.traffic.world import snapshot_sample

            series = ego_series(x for x in (snapshot_sample(s) for s in snaps) if x is not None)
            plot_headway(series, series.metrics(), args.plot, title=f"{args.scenario} (seed {args.seed})")
        print(f"{args.scenario}: {summary['vehicles']} vehicles, {summary['duration_s']:.0f} s, mean HT "
              f"{summary['mean_headway_time_s']} s, collisions {summary['collisions']} → {args.output}")
        return 0

    return run_cli(prog, body)


def _profile_duration(sc: Any) -> float:
    from services.traffic.scenario import lead_speed_profile

    t, _ = lead_speed_profile(sc.profile, sc.step_s, 0)
    return float(t[-1]) if len(t) else 60.0


def _row(s: Any) -> list[float]:
    ego = s.egos[0] if s.egos else None
    me = next((v for v in s.vehicles if ego is not None and v.id == ego.vehicle_id), None)
    lead = next((v for v in s.vehicles if ego is not None and v.id == ego.leader_id), None)
    nan = math.nan
    return [s.t, me.x if me else nan, me.y if me else nan, me.speed if me else nan, me.accel if me else nan,
            ego.gap if ego and ego.gap is not None else nan,
            ego.time_headway if ego and ego.time_headway is not None else nan,
            ego.ttc if ego and ego.ttc is not None else nan, lead.speed if lead else nan, float(len(s.vehicles))]


def road_main(argv: Sequence[str] | None, prog: str) -> int:
    from services.traffic.convert import road_message
    from services.traffic.world import World

    p = Parser(prog=prog, description="Print the road geometry document of a scenario (lanes, widths, spawn).")
    p.add_argument("--scenario", default="platoon")
    p.add_argument("--json", action="store_true", help="JSON (the world/road queryable's document)")
    p.add_argument("--cache", default=None, metavar="DIR")
    args = parse(p, argv)

    def body() -> int:
        sc = load_scenario(args.scenario)
        net = network_path(sc, args.cache)
        check_network(sc, net)
        with World(sc, net) as world:
            doc: RoadGeometry = road_message(world.road(), args.scenario)
        if args.json:
            print(json.dumps(msgspec.to_builtins(doc), indent=1))
        else:
            print(f"{args.scenario}: {len(doc.lanes)} lanes; spawn on {doc.spawn_lane} at "
                  f"({doc.spawn_x:.1f}, {doc.spawn_y:.1f}), heading {math.degrees(doc.spawn_yaw):.0f}°")
        return 0

    return run_cli(prog, body)


def message_sample(msg: WorldTraffic, cabin: str) -> EgoSample | None:
    """``cabin``'s ego in a recorded ``world/traffic`` message (None when its ego is absent)."""
    ego = next((e for e in msg.egos if e.cabin == cabin), None)
    if ego is None:
        return None
    by_id = {v.id: v for v in msg.vehicles if v.id in (ego.vehicle_id, ego.leader_id)}
    me, lead = by_id.get(ego.vehicle_id), by_id.get(ego.leader_id) if ego.leader_id else None
    if me is None:
        return None
    if ego.gap is None or lead is None:
        return EgoSample(msg.t, me.speed, me.acceleration, math.nan, math.nan)
    return EgoSample(msg.t, me.speed, me.acceleration, ego.gap, lead.speed)


def recorded_series(path: Path, cabin: str) -> tuple[EgoSeries, int, int]:
    """``cabin``'s ego series from the ``world/traffic`` channel of a recording, the number of distinct vehicle
    ids seen and the number of undecodable messages (skipped)."""
    from services.common.record import read_messages

    dec = decoder(WorldTraffic)
    samples: list[EgoSample] = []
    ids: set[str] = set()
    bad = 0
    for r in read_messages(path):
        if r.topic != WORLD_TRAFFIC:
            continue
        try:
            msg = dec.decode(r.data)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError):
            bad += 1
            continue
        ids.update(v.id for v in msg.vehicles)
        sample = message_sample(msg, cabin)
        if sample is not None:
            samples.append(sample)
    return ego_series(samples), len(ids), bad


def metrics_main(argv: Sequence[str] | None, prog: str) -> int:
    p = Parser(prog=prog, description="Headway metrics (HT, distance headway, VARdec, TTC, collisions) of one "
                                      "cabin's ego from a recording's world/traffic channel.")
    p.add_argument("recording", metavar="RECORDING.mcap")
    p.add_argument("--cabin", default="cab0")
    p.add_argument("--summary", default=None, metavar="SUMMARY.json", help="write the figures as JSON")
    p.add_argument("--plot", default=None, metavar="PNG", help="draw gap, headway, speeds and TTC over time")
    args = parse(p, argv)

    def body() -> int:
        rec = Path(args.recording)
        if not rec.is_file():
            raise UsageError(f"{rec}: no such file")
        for f in [x for x in (args.summary, args.plot) if x]:
            if not Path(f).parent.is_dir():
                raise UsageError(f"cannot write {f}: its folder does not exist")
        series, vehicles, bad = recorded_series(rec, args.cabin)
        if series.t.size < 2:
            raise UsageError(f"{rec}: fewer than two {WORLD_TRAFFIC} samples with the ego of {args.cabin}")
        m = series.metrics()
        doc = {"cabin": args.cabin, "samples": int(series.t.size), "vehicles": vehicles,
               "duration_s": float(series.t[-1] - series.t[0]), "malformed": bad, **dataclasses.asdict(m)}
        text = json.dumps(doc, indent=2)
        if args.summary:
            Path(args.summary).write_text(text)
        else:
            print(text)
        if args.plot:
            from services.traffic.plots import plot_headway

            plot_headway(series, m, args.plot, title=f"{rec.name} ({args.cabin})")
        return 0

    return run_cli(prog, body)


SUBCOMMANDS = {"simulate": simulate_main, "road": road_main, "metrics": metrics_main}


def main(argv: Sequence[str] | None = None, prog: str = "minisim traffic") -> int:
    return dispatch(prog, SUBCOMMANDS, argv)
