"""``minisim cueing replay | compare | tune | optimize | artifacts`` — offline tools on the same cores the node runs."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import Progress

from services.common.cli import Parser, UsageError, dispatch, finite_float, parse, positive_float, rate_hz, run_cli
from services.cueing import algorithms
from services.cueing.base import MotionLimits, condition
from services.cueing.lti import FloatArray
from services.cueing.traces import OUTPUT_COLUMNS, Trace, read_trace, write_table


def _limits(name: str | None) -> MotionLimits:
    if name is None:
        return MotionLimits()
    return condition(name).limits


def _cabin_figures(trace: Trace, cues: FloatArray, cond: str | None, part: str) -> dict[str, Any]:
    """The tilt as this cabin renders it: the rail has no pitch axis, the seat does (issue 14). The seat (``part``,
    in ``cond``) runs its bust restitution plus the algorithm's tilt channel, and the whole cabin is judged:
    ``cabin_rms_perceived_error_mps2`` beside the no-motion figure, the seat's largest angle and rate."""
    from services.cueing.cabin import render_seat

    sp, seat, ev = render_seat(trace.ax, cues, cond, part, trace.dt, pitch_rate_vehicle=trace.pitch_rate)
    err = ev.perceived_vehicle - ev.perceived_sim
    return {"cabin_part": part, "cabin_seat_on": sp.active,
            "cabin_rms_perceived_error_mps2": float(np.sqrt(np.mean(err * err))),
            "cabin_max_abs_seat_angle_deg": float(np.degrees(np.max(np.abs(seat[:, 0])))),
            "cabin_max_abs_seat_rate_dps": float(np.degrees(np.max(np.abs(seat[:, 1]))))}


def _run_one(alg_name: str, trace: Trace, *, tilt: bool, limits: MotionLimits, params_file: str | None,
             preview: bool = False, cond: str | None = None, part: str = "seat"
             ) -> tuple[FloatArray, dict[str, Any], Any]:
    from services.cueing import evaluate
    from services.cueing.cabin import seat_model

    alg = algorithms.get(alg_name)
    # with tilt the seat renders it: an algorithm that models the seat (mpc) plans its whole motion
    seat = seat_model(cond, part, trace.dt, tilt)
    p = algorithms.make_params(alg, limits=limits, dt=trace.dt, tilt=tilt, params_file=params_file, seat=seat)
    cues, state = alg.run(trace.ax, p, None, preview=preview)
    ev = evaluate.evaluate(trace.ax, cues, trace.dt, pitch_rate_vehicle=trace.pitch_rate)
    summary = evaluate.summary(alg_name, tilt, trace.dt, trace.ax, cues, ev, limits)
    summary.update(algorithms.state_figures(state))
    if tilt:
        summary.update(_cabin_figures(trace, cues, cond, part))
    if trace.dropped_rows:
        summary["input_rows_dropped"] = trace.dropped_rows
    table = np.column_stack([trace.t, trace.ax, cues, ev.f_vehicle, ev.f_sim, ev.perceived_vehicle,
                             ev.perceived_sim])
    return table, summary, ev


# --- replay ----------------------------------------------------------------------------------------


def _add_common(p: Parser) -> None:
    p.add_argument("--condition", default=None, help="experimental condition of config/conditions.toml "
                   "(W-Off, L-Off, S-Off, W-On, L-On, S-On, full); default: the full rail")
    p.add_argument("--rate", type=rate_hz, default=100.0, metavar="HZ", help="resample the trace at HZ (100)")
    p.add_argument("--params", default=None, metavar="FILE.toml", help="algorithm parameters ([<algorithm>] table)")
    p.add_argument("--part", choices=("seat", "back"), default="seat",
                   help="with tilt: the seat part that renders it (the rail has no pitch axis); cabin_* figures")


def replay_main(argv: Sequence[str] | None, prog: str) -> int:
    p = Parser(prog=prog, description="Run one cueing algorithm over a vehicle trace CSV (columns t, ax "
               "[, pitch_rate]) and evaluate it through the vestibular model.")
    p.add_argument("input", metavar="INPUT.csv")
    p.add_argument("--algorithm", required=True, choices=algorithms.ALGORITHMS)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--tilt", dest="tilt", action="store_true", default=False, help="tilt coordination on")
    g.add_argument("--no-tilt", dest="tilt", action="store_false", help="tilt coordination off (default)")
    p.add_argument("--preview", action="store_true", help="MPC only: use the future of the trace (preview mode)")
    _add_common(p)
    p.add_argument("--output", required=True, metavar="OUT.csv")
    p.add_argument("--summary", required=True, metavar="SUMMARY.json")
    args = parse(p, argv)

    def body() -> int:
        limits = _limits(args.condition)
        trace = read_trace(args.input, args.rate)
        for out in (args.output, args.summary):
            if not Path(out).parent.is_dir():
                raise UsageError(f"cannot write {out}: its folder does not exist")
        table, summary, _ = _run_one(args.algorithm, trace, tilt=args.tilt, limits=limits,
                                     params_file=args.params, preview=args.preview, cond=args.condition,
                                     part=args.part)
        if args.condition:
            summary["condition"] = args.condition
        write_table(args.output, OUTPUT_COLUMNS, table)
        Path(args.summary).write_text(json.dumps(summary, indent=2))
        print(f"{args.algorithm}{' (tilt)' if args.tilt else ''}: max |x| {summary['max_abs_position_m']:.3f} m, "
              f"RMS perceived error {summary['rms_perceived_error_mps2']:.3f} m/s², "
              f"false cues {summary['false_cue_s']:.2f} s"
              + (f"; the cabin with the {args.part} rendering the tilt {summary['cabin_rms_perceived_error_mps2']:.3f}"
                 f" m/s²" if args.tilt else "")
              + f" (no motion {summary['no_motion_rms_perceived_error_mps2']:.3f}) → {args.output}, {args.summary}")
        return 0

    return run_cli(prog, body)


# --- compare ---------------------------------------------------------------------------------------


def compare_main(argv: Sequence[str] | None, prog: str) -> int:
    p = Parser(prog=prog, description="Every algorithm, with and without tilt, on one trace: figures like the "
               "paper's Figs. 10–22, summary.json and summary.md.")
    p.add_argument("input", metavar="INPUT.csv")
    p.add_argument("--report", required=True, metavar="DIR")
    p.add_argument("--algorithms", default=",".join(algorithms.MOVING), metavar="A,B",
                   help="subset to compare (default: all that move; the no-motion baseline, none, is always run)")
    _add_common(p)
    args = parse(p, argv)

    def body() -> int:
        names = [n.strip() for n in args.algorithms.split(",") if n.strip()]
        for n in names:
            if n not in algorithms.ALGORITHMS:
                raise UsageError(f"unknown algorithm {n!r} (known: {', '.join(algorithms.ALGORITHMS)})")
        limits = _limits(args.condition)
        trace = read_trace(args.input, args.rate)
        out = Path(args.report)
        out.mkdir(parents=True, exist_ok=True)
        results: dict[tuple[str, bool], tuple[FloatArray, dict[str, Any], Any]] = {}
        names = [n for n in names if n != "none"]
        runs = [("none", False)] + [(n, tilt) for tilt in (False, True) for n in names]
        with Progress(transient=True) as progress:
            task = progress.add_task("cueing", total=len(runs))
            for n, tilt in runs:
                progress.update(task, description=f"{n}{' + tilt' if tilt else ''}")
                results[(n, tilt)] = _run_one(n, trace, tilt=tilt, limits=limits, params_file=args.params,
                                              cond=args.condition, part=args.part)
                progress.advance(task)
        summaries = [results[r][1] for r in runs]
        for s in summaries:
            if args.condition:
                s["condition"] = args.condition
        (out / "summary.json").write_text(json.dumps(summaries, indent=2))
        (out / "summary.md").write_text(summary_markdown(summaries, args.input, args.condition))
        figures = plot_comparison(trace, results, names, out)
        print(f"compared {len(runs)} runs on {args.input}: {out / 'summary.md'}, {len(figures)} figures")
        return 0

    return run_cli(prog, body)


def summary_markdown(summaries: list[dict[str, Any]], source: str, cond: str | None) -> str:
    cols = [("algorithm", "algorithm", "{}"), ("tilt", "tilt", "{}"),
            ("max |x| [m]", "max_abs_position_m", "{:.3f}"), ("max |v| [m/s]", "max_abs_velocity_mps", "{:.3f}"),
            ("max |a| [m/s²]", "max_abs_acceleration_mps2", "{:.2f}"), ("max |tilt| [°]", "max_abs_tilt_deg", "{:.2f}"),
            ("RMS f error [m/s²]", "rms_specific_force_error_mps2", "{:.3f}"),
            ("RMS perceived error [m/s²]", "rms_perceived_error_mps2", "{:.4f}"),
            ("no motion [m/s²]", "no_motion_rms_perceived_error_mps2", "{:.4f}"),
            ("onset error [m/s²]", "onset_rms_perceived_error_mps2", "{:.4f}"),
            ("onset, no motion [m/s²]", "no_motion_onset_rms_perceived_error_mps2", "{:.4f}"),
            ("washout median/max [s]", "washout_s", "{}"),
            ("cabin (seat renders tilt) [m/s²]", "cabin", "{}"),
            ("perceived corr.", "perceived_correlation", "{:.3f}"), ("false cues [s]", "false_cue_s", "{:.2f}")]
    lines = [f"# Motion cueing comparison — {source}", "",
             f"Condition: {cond or 'full rail'}; limits: {json.dumps(summaries[0]['limits']) if summaries else ''}",
             "", "With tilt, 'RMS perceived error' assumes a platform that pitches; this cabin's rail does not, its "
             "seat renders the tilt: 'cabin' is that whole cabin (rail, seat angle and the head's swing), with the "
             "seat's largest rate. mpc models the seat: it plans the seat's whole motion and sends it less the bust "
             "restitution the seat adds itself, so for mpc only 'cabin' compares.",
             "", "| " + " | ".join(c[0] for c in cols) + " |", "|" + "---|" * len(cols)]
    for s in summaries:
        cabin = s.get("cabin_rms_perceived_error_mps2")
        row = dict(s, washout_s=f"{s['washout_s_median']:.1f}/{s['washout_s_max']:.1f}",
                   cabin="—" if cabin is None else f"{cabin:.4f} ({s['cabin_max_abs_seat_rate_dps']:.1f} °/s)")
        lines.append("| " + " | ".join(f.format(row[k]) for _, k, f in cols) + " |")
    return "\n".join(lines) + "\n"


def plot_comparison(trace: Trace, results: dict[tuple[str, bool], tuple[FloatArray, dict[str, Any], Any]],
                    names: list[str], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[Path] = []
    t = trace.t
    for tilt in (False, True):
        tag = "tilt" if tilt else "no_tilt"
        title = "with tilt coordination" if tilt else "longitudinal motion only"
        panels = [  # (file, label, simulator series, vehicle series, scale to the plotted unit)
            ("specific_force", "specific force [m/s²]", "f_sim", "f_vehicle", 1.0),
            ("otolith", "otolith response [m/s²]", "perceived_sim", "perceived_vehicle", 1.0),
            ("canal", "canal response (pitch) [deg/s]", "canal_sim", "canal_vehicle", 180 / np.pi),
        ]
        for fname, ylabel, sim_attr, veh_attr, scale in panels:
            fig, ax = plt.subplots(figsize=(9, 3.6))
            first = results[("none", False)][2]
            ax.plot(t, getattr(first, veh_attr) * scale, color="black", lw=1.4, label="vehicle")
            for n in names:
                ax.plot(t, getattr(results[(n, tilt)][2], sim_attr) * scale, lw=1.0, label=n)
            ax.set_xlabel("t [s]")
            ax.set_ylabel(ylabel)
            ax.set_title(f"{ylabel.split(' [')[0]} — {title}")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
            fig.tight_layout()
            path = out / f"{fname}_{tag}.png"
            fig.savefig(path, dpi=90)
            plt.close(fig)
            written.append(path)
        fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
        for n in names:
            table = results[(n, tilt)][0]
            axes[0].plot(t, table[:, 2], lw=1.0, label=n)
            axes[1].plot(t, np.degrees(table[:, 5]), lw=1.0, label=n)
        lim = results[("none", False)][1]["limits"]
        for sgn in (-1, 1):
            axes[0].axhline(sgn * lim["position_m"], color="red", lw=0.8, ls="--")
        axes[0].set_ylabel("rail position [m]")
        axes[1].set_ylabel("tilt [deg]")
        axes[1].set_xlabel("t [s]")
        axes[0].set_title(f"platform position — {title}")
        for a in axes:
            a.grid(True, alpha=0.3)
            a.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"position_{tag}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written


# --- tune / optimize -------------------------------------------------------------------------------


def tune_main(argv: Sequence[str] | None, prog: str) -> int:
    from services.cueing import tuning
    from services.platform.params import load_platform

    p = Parser(prog=prog, description="Admissible (ζ, ωn, K) of the 2nd-order washout K/(s²+2ζωn s+ωn²) for an "
               "acceleration pulse (paper eq. 23–30, Fig. 8; the printed peak formulas corrected): the onset "
               "perceived, the return not, the platform back in time; every admissible point simulated.")
    p.add_argument("--pmax", type=positive_float, required=True, metavar="M", help="largest platform displacement [m]")
    p.add_argument("--accel", type=finite_float, required=True, metavar="A", help="design pulse amplitude [m/s²]")
    p.add_argument("--duration", type=positive_float, required=True, metavar="T", help="design pulse length [s]")
    p.add_argument("--v-threshold", type=finite_float, default=tuning.V_THRESHOLD, metavar="V",
                   help=f"velocity threshold of the return motion [m/s] ({tuning.V_THRESHOLD:.3f})")
    p.add_argument("--a-threshold", type=finite_float, default=tuning.A_THRESHOLD, metavar="A2",
                   help=f"acceleration threshold of the return motion [m/s²] ({tuning.A_THRESHOLD})")
    p.add_argument("--friction", type=finite_float, default=None, metavar="F0",
                   help="actuator bound f0 of eq. (30): 2ζωn < f0 [1/s] (default: from config/platform.toml's rail, "
                        f"{tuning.FRICTION_F0:.0f} with the appendix's values)")
    p.add_argument("--return-time", type=positive_float, default=tuning.RETURN_TIME_S, metavar="S",
                   help=f"the platform is back within {100 * tuning.RETURN_FRACTION:.0f} %% of its peak this long "
                        f"after the pulse [s] ({tuning.RETURN_TIME_S:g}: the platoon trace's shortest quiet phase)")
    p.add_argument("--json", required=True, metavar="OUT.json")
    p.add_argument("--plot", default=None, metavar="OUT.png")
    args = parse(p, argv)

    def body() -> int:
        friction = args.friction if args.friction is not None else tuning.friction_f0(load_platform()[0])
        for name, v in (("pmax", args.pmax), ("accel", args.accel), ("duration", args.duration),
                        ("v-threshold", args.v_threshold), ("a-threshold", args.a_threshold), ("friction", friction)):
            if not (math.isfinite(v) and v > 0):
                raise UsageError(f"--{name} must be a positive number, got {v}")
        for out in (args.json, args.plot):
            if out is not None and not Path(out).parent.is_dir():
                raise UsageError(f"cannot write {out}: its folder does not exist")
        design = {"pmax": args.pmax, "accel": args.accel, "duration": args.duration,
                  "v_threshold": args.v_threshold, "a_threshold": args.a_threshold}
        region = tuning.admissible_region(friction=friction, return_time_s=args.return_time, **design)
        failed = [r for r in region if not tuning.verify(r, r.k, return_time_s=args.return_time, **design).ok]
        doc: dict[str, Any] = {
            "inputs": {"pmax_m": args.pmax, "accel_mps2": args.accel, "duration_s": args.duration,
                       "v_threshold_mps": args.v_threshold, "a_threshold_mps2": args.a_threshold,
                       "friction_per_s": friction, "return_time_s": args.return_time,
                       "grid_points": len(tuning.DEFAULT_ZETAS) * len(tuning.DEFAULT_OMEGAS)},
            "admissible": [[r.zeta, r.omega_n, r.k_min, r.k_max, r.return_s] for r in region],
            "verified": {"points": len(region), "failed": [[r.zeta, r.omega_n] for r in failed]},
            "chosen": None,
        }
        c = None
        if region:
            c = tuning.choose(region, return_time_s=args.return_time, friction=friction)
            doc["chosen"] = {"zeta": c.zeta, "omega_n": c.omega_n, "k": c.k, "k_min": c.k_min, "k_max": c.k_max,
                             "return_s": c.return_s, "on_grid_edge": tuning.on_grid_edge(c)}
        Path(args.json).write_text(json.dumps(doc, indent=1))
        if args.plot:
            _plot_region(region, c, friction, Path(args.plot))
        if c is None:
            print(f"{prog}: no admissible parameters: relax --pmax, the thresholds, --return-time or --friction",
                  file=sys.stderr)
            return 1
        if failed:
            print(f"{prog}: {len(failed)} admissible point(s) failed the simulation check (first: ζ={failed[0].zeta},"
                  f" ωn={failed[0].omega_n}) → {args.json}", file=sys.stderr)
            return 1
        print(f"{len(region)} admissible points of {doc['inputs']['grid_points']}, each checked in simulation; "
              f"chosen ζ={c.zeta:.2f}, ωn={c.omega_n:.2f} rad/s, K={c.k:.3f} (band {c.k_min:.3f}–{c.k_max:.3f}), "
              f"back in {c.return_s:.1f} s{' — on the grid edge' if doc['chosen']['on_grid_edge'] else ''}"
              f" → {args.json}")
        return 0

    return run_cli(prog, body)


def _plot_region(region: list[Any], chosen: Any, friction: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from services.cueing import tuning

    fig, ax = plt.subplots(figsize=(7, 5))
    if region:
        arr = np.asarray([[r.omega_n, r.zeta, r.band] for r in region])
        sc = ax.scatter(arr[:, 0], arr[:, 1], c=arr[:, 2], s=10, cmap="viridis")
        fig.colorbar(sc, ax=ax, label="gain band K_max / K_min (onset perceived, return not)")
    w = np.linspace(0.05, max(tuning.DEFAULT_OMEGAS), 200)
    zb = friction / (2 * w)
    shown = zb <= max(tuning.DEFAULT_ZETAS)
    if shown.any():
        ax.plot(w[shown], zb[shown], "r--", lw=1, label="friction bound 2ζωn = f0 (eq. 30)")
    if chosen is not None:
        ax.plot(chosen.omega_n, chosen.zeta, "k*", ms=14, label=f"chosen (K = {chosen.k:.2f})")
    ax.set_xlim(0, max(tuning.DEFAULT_OMEGAS))
    ax.set_ylim(1, max(tuning.DEFAULT_ZETAS))
    ax.set_xlabel("ωn [rad/s]")
    ax.set_ylabel("ζ [-]")
    ax.set_title("admissible washout parameters (cf. paper Fig. 8)")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def optimize_main(argv: Sequence[str] | None, prog: str) -> int:
    from services.cueing import optimize

    p = Parser(prog=prog, description="Find the classical or adaptive parameters that minimise the RMS perceived "
               "error on a trace, within the limits in force.")
    p.add_argument("input", metavar="INPUT.csv")
    p.add_argument("--algorithm", required=True, choices=tuple(optimize.TUNABLE))
    p.add_argument("--json", required=True, metavar="OUT.json")
    p.add_argument("--max-evaluations", type=int, default=200, metavar="N")
    _add_common(p)
    args = parse(p, argv)

    def body() -> int:
        if not Path(args.json).parent.is_dir():
            raise UsageError(f"cannot write {args.json}: its folder does not exist")
        limits = _limits(args.condition)
        trace = read_trace(args.input, args.rate)
        alg = algorithms.get(args.algorithm)
        base = algorithms.make_params(alg, limits=limits, dt=trace.dt, tilt=False, params_file=args.params)
        res = optimize.optimize(args.algorithm, trace.ax, base, max_evaluations=args.max_evaluations)
        toml = f"[{args.algorithm}]\n" + "".join(f"{k} = {v:.6g}\n" for k, v in res.optimized.items())
        doc = {"algorithm": res.algorithm, "condition": args.condition, "limits": limits.as_summary(),
               "initial": res.initial, "optimized": res.optimized,
               "rms_perceived_error_before_mps2": res.rms_perceived_error_before_mps2,
               "rms_perceived_error_after_mps2": res.rms_perceived_error_after_mps2,
               "envelope_limited_before": res.envelope_limited_before,
               "envelope_limited_after": res.envelope_limited_after,
               "max_abs_position_m": res.max_abs_position_m, "evaluations": res.evaluations,
               "success": res.success, "message": res.message, "params_toml": toml}
        Path(args.json).write_text(json.dumps(doc, indent=2))
        print(f"{args.algorithm}: RMS perceived error {res.rms_perceived_error_before_mps2:.4f} → "
              f"{res.rms_perceived_error_after_mps2:.4f} m/s² in {res.evaluations} evaluations → {args.json}")
        return 0

    return run_cli(prog, body)


# --- synthetic traces ------------------------------------------------------------------------------


def synth_main(argv: Sequence[str] | None, prog: str) -> int:
    p = Parser(prog=prog, description="Write a vehicle trace CSV (t, ax): the paper's square pulse, a platooning "
               "drive, or a real drive cycle (wltc3b: WLTC class 3b, UN GTR 15, 1800 s).")
    p.add_argument("--profile", choices=("platoon", "pulse", "wltc3b"), default="platoon")
    p.add_argument("--rate", type=rate_hz, default=100.0, metavar="HZ")
    p.add_argument("--amplitude", type=finite_float, default=2.0, metavar="A", help="pulse amplitude [m/s²] (2)")
    p.add_argument("--length", type=positive_float, default=4.0, metavar="S", help="pulse length [s] (4)")
    p.add_argument("--output", required=True, metavar="OUT.csv")
    args = parse(p, argv)

    def body() -> int:
        from services.cueing import maneuvers

        if not args.rate > 0:
            raise UsageError(f"--rate must be positive, got {args.rate}")
        dt = 1.0 / args.rate
        if args.profile == "pulse":
            t, ax = maneuvers.square_pulse(dt, amplitude=args.amplitude, length=args.length)
        elif args.profile == "wltc3b":
            from services.cueing import drive_cycles

            t, ax, _ = drive_cycles.wltc_class3b(dt)
        else:
            t, ax = maneuvers.platoon(dt)
        write_table(args.output, ("t", "ax"), np.column_stack([t, ax]))
        print(f"{args.profile}: {t.size} samples, {t[-1] + dt:.1f} s → {args.output}")
        return 0

    return run_cli(prog, body)


# --- dispatch --------------------------------------------------------------------------------------

# --- omct ------------------------------------------------------------------------------------------


def omct_main(argv: Sequence[str] | None, prog: str) -> int:
    p = Parser(prog=prog, description="Objective Motion Cueing Test, surge: gain and phase from the vehicle's "
               "specific force to the cabin's at the OMCT's twelve frequencies (0.1-15.85 rad/s), by sines through "
               "the algorithm with its limits, kept linear.")
    p.add_argument("--algorithm", required=True, choices=algorithms.ALGORITHMS)
    p.add_argument("--condition", default=None, help="experimental condition (default: the full rail)")
    p.add_argument("--tilt", action="store_true", help="tilt coordination on (its g·sin θ counts)")
    p.add_argument("--rate", type=rate_hz, default=100.0, metavar="HZ", help="algorithm rate (100)")
    p.add_argument("--json", default=None, metavar="OUT.json", help="write the points as JSON")
    p.add_argument("--plot", default=None, metavar="OUT.png", help="draw gain and phase against frequency")
    args = parse(p, argv)

    def body() -> int:
        from services.cueing import omct

        for out in [x for x in (args.json, args.plot) if x]:
            if not Path(out).parent.is_dir():
                raise UsageError(f"cannot write {out}: its folder does not exist")
        limits = _limits(args.condition)
        with Progress(transient=True) as progress:
            task = progress.add_task(f"OMCT {args.algorithm}", total=len(omct.OMCT_FREQUENCIES_RADPS))
            pts = []
            for w in omct.OMCT_FREQUENCIES_RADPS:
                pts.append(omct.point(args.algorithm, w, limits, 1.0 / args.rate, args.tilt))
                progress.advance(task)
        print(f"OMCT surge, {args.algorithm}{' + tilt' if args.tilt else ''}, {args.condition or 'full rail'}")
        print(f"{'ω [rad/s]':>10} {'A [m/s²]':>9} {'gain':>8} {'phase [°]':>10} {'limited':>8}")
        for q in pts:
            print(f"{q.omega_radps:10.3f} {q.amplitude_mps2:9.3f} {q.gain:8.4f} {q.phase_deg:10.2f} {q.limited:8d}")
        if args.json:
            Path(args.json).write_text(json.dumps({"algorithm": args.algorithm, "tilt": args.tilt,
                                                   "condition": args.condition, "rate_hz": args.rate,
                                                   "points": [q.as_dict() for q in pts]}, indent=2))
        if args.plot:
            _plot_omct(pts, args.plot, f"{args.algorithm}{' + tilt' if args.tilt else ''}")
        return 0

    return run_cli(prog, body)


def _plot_omct(pts: list[Any], path: str, label: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = [q.omega_radps for q in pts]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    a1.semilogx(w, [q.gain for q in pts], "o-", label=label)
    a1.set_ylabel("gain [-]")
    a1.set_title("OMCT surge: cabin / vehicle specific force")
    a2.semilogx(w, [q.phase_deg for q in pts], "o-")
    a2.set_ylabel("phase [deg]")
    a2.set_xlabel("ω [rad/s]")
    for a in (a1, a2):
        a.grid(True, which="both", alpha=0.3)
    a1.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# --- artifacts -------------------------------------------------------------------------------------


def artifacts_main(argv: Sequence[str] | None, prog: str) -> int:
    p = Parser(prog=prog, description="The paper's artifacts (§IV.A: anti-backlash, pedal threshold detection) off "
               "and on: the classical washout on a braking manoeuvre with its pedal, per condition — the onset figure "
               "beside no motion's, the rebound against the preceding cue and the time it is felt, the first cue.")
    p.add_argument("--conditions", default="L-Off,S-Off,L-On,S-On", metavar="A,B",
                   help="conditions of config/conditions.toml (default: the four that move the rail)")
    p.add_argument("--brake", type=finite_float, default=0.2, metavar="TRAVEL",
                   help="brake pedal travel of the manoeuvre, 0..1 (0.2: ≈ 2.8 m/s², a firm platoon brake)")
    p.add_argument("--rate", type=rate_hz, default=100.0, metavar="HZ", help="algorithm rate (100)")
    p.add_argument("--json", default=None, metavar="FILE.json", help="also write the summaries")
    args = parse(p, argv)

    def body() -> int:
        from services.cueing.cabin import artifact_effect

        if not 0 < args.brake <= 1:
            raise UsageError(f"--brake must be within (0, 1], got {args.brake}")
        conds = [c.strip() for c in args.conditions.split(",") if c.strip()]
        for c in conds:
            condition(c)   # a clear error for an unknown name
        rows = [s for c in conds for s in artifact_effect(c, 1.0 / args.rate, part="back" if c == "S-On" else "seat",
                                                         brake=args.brake)]
        print(artifacts_markdown(rows))
        if args.json:
            Path(args.json).write_text(json.dumps(rows, indent=2))
        return 0

    return run_cli(prog, body)


def artifacts_markdown(rows: list[dict[str, Any]]) -> str:
    """One line per run of services.cueing.cabin.artifact_effect."""
    lines = ["| condition | artifacts | onset error [m/s²] | onset, no motion [m/s²] | rebound [m/s²] | "
             "rebound felt [s] | first cue [s] | max |x| [m] |", "|" + "---|" * 8]
    for s in rows:
        lines.append(f"| {s['condition']} | {' + '.join(s['artifacts']) or 'off'} | "
                     f"{s['onset_rms_perceived_error_mps2']:.4f} | "
                     f"{s['no_motion_onset_rms_perceived_error_mps2']:.4f} | "
                     f"{s['rebound_mps2']:.3f} | {s['rebound_above_threshold_s']:.2f} | {s['first_cue_s']:.2f} | "
                     f"{s['max_abs_position_m']:.3f} |")
    return "\n".join(lines)


SUBCOMMANDS = {"replay": replay_main, "compare": compare_main, "tune": tune_main, "optimize": optimize_main,
               "synth": synth_main, "omct": omct_main, "artifacts": artifacts_main}


def main(argv: Sequence[str] | None = None, prog: str = "minisim cueing") -> int:
    return dispatch(prog, SUBCOMMANDS, argv)
