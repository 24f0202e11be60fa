"""Traffic scenarios (issue 5): TOML schema as frozen dataclasses, network build/cache, lead speed profile.

A scenario file (``config/scenarios/<name>.toml``) has the tables below; every field has a unit suffix and
unknown keys, wrong types, negative durations/speeds/rates raise :class:`ConfigError` naming the field::

    name = "platoon"
    [network]              # either a netgenerate recipe ...
    generator = "grid"     #   netgenerate mode: "grid" | "spider" | "rand"
    [network.options]      #   further netgenerate options, passed as --key=value
    "grid.x-number" = 2
    # file = "my.net.xml"  # ... or a user network (relative paths: from the scenario file's folder)
    [ego]                  # lane id, front-bumper position along the lane, initial speed, optional route edges
    [platoon]              # count, spacing (bumper-to-bumper gap), vehicle type with car-following model
    [platoon.vtype]
    [platoon.vtype.cf_params]   # free SUMO vType attributes of the model, e.g. tau = 1.0
    [profile]              # the first lead's target speed: kind = "phases" (list [[profile.phases]]) or "random"
    [[flows]]              # background traffic

Platoon layout: ``count`` vehicles on the ego's lane ahead of it, ``lead_0`` the head of the platoon (the one
following :attr:`Scenario.profile`), ``lead_{count-1}`` directly ahead of the ego; consecutive vehicles are
``spacing_m`` apart bumper to bumper, so ``lead_k``'s front bumper is at
``ego.position_m + (count − k)·(spacing_m + vtype.length_m)`` along the lane (:func:`platoon_positions`).

Speed-profile phases (the paper's platooning manoeuvres): ``accelerate`` to ``to_mps`` at ``rate_mps2``;
``cruise`` for ``duration_s``; ``decelerate`` to ``to_mps`` at ``rate_mps2``; ``brake`` at ``rate_mps2`` to
standstill. Each phase starts from the speed the previous one ended at (``profile.initial_speed_mps`` first);
the target speed is piecewise linear in time (:func:`lead_speed_profile`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import subprocess
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from services.common.params import CONFIG_DIR, ConfigError, from_mapping, load_toml

FloatArray = npt.NDArray[np.float64]
SCENARIO_DIR = CONFIG_DIR / "scenarios"
GENERATORS = ("grid", "spider", "rand")
PHASE_KINDS = ("accelerate", "cruise", "decelerate", "brake")
_OPTION_NAME = re.compile(r"^[a-z][a-z0-9]*([.\-][a-z0-9]+)*$")
_RESERVED_OPTIONS = frozenset({"output-file", "o", "c", "configuration-file", "grid", "spider", "rand"})


def _check_nonneg(obj: object, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {v!r}")


def _check_pos(obj: object, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0, got {v!r}")


OptionValue = str | int | float | bool


@dataclass(frozen=True, slots=True)
class NetworkSpec:
    """A netgenerate recipe (``generator`` + ``options``) or a user ``file``; exactly one of the two."""

    generator: str = ""  # netgenerate mode: grid | spider | rand
    options: tuple[tuple[str, OptionValue], ...] = ()  # further netgenerate options, sorted by name
    file: str = ""  # user .net.xml (e.g. an OpenStreetMap import via netconvert)

    def __post_init__(self) -> None:
        if bool(self.generator) == bool(self.file):
            raise ValueError("give exactly one of generator and file")
        if self.generator and self.generator not in GENERATORS:
            raise ValueError(f"generator must be one of {', '.join(GENERATORS)}, got {self.generator!r}")
        if self.file and self.options:
            raise ValueError("options apply to a generator, not to a file")
        for key, value in self.options:
            if not _OPTION_NAME.match(key) or key in _RESERVED_OPTIONS:
                raise ValueError(f"options.{key}: not an allowed netgenerate option name")
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"options.{key}: must be finite, got {value!r}")

    def netgenerate_args(self) -> list[str]:
        """Command-line options (without program and output file), e.g. ``['--grid', '--grid.x-number=2']``."""
        args = [f"--{self.generator}"]
        for key, value in self.options:
            text = ("true" if value else "false") if isinstance(value, bool) else str(value)
            args.append(f"--{key}={text}")
        return args


@dataclass(frozen=True, slots=True)
class EgoSpec:
    """Where the ego (one per cabin) enters SUMO."""

    lane: str = ""  # SUMO lane id, e.g. "A0B0_1"
    position_m: float = 0.0  # [m] front bumper along the lane from its start
    speed_mps: float = 0.0  # [m/s] initial speed
    route: tuple[str, ...] = ()  # edge ids the ego route follows; empty = the lane's edge only

    def __post_init__(self) -> None:
        if not self.lane:
            raise ValueError("lane must be given")
        _check_nonneg(self, "position_m", "speed_mps")


@dataclass(frozen=True, slots=True)
class VehicleTypeSpec:
    """A SUMO vType: dimensions, limits and the car-following model with its parameters."""

    id: str = "car"
    length_m: float = 4.5  # [m]
    width_m: float = 1.8  # [m]
    max_speed_mps: float = 50.0  # [m/s]
    accel_mps2: float = 2.6  # [m/s²] SUMO default (Krauss)
    decel_mps2: float = 4.5  # [m/s²] comfortable deceleration, SUMO default
    emergency_decel_mps2: float = 9.0  # [m/s²] SUMO default
    car_following_model: str = "IDM"  # SUMO carFollowModel: IDM, Krauss, ACC, CACC, ...
    cf_params: tuple[tuple[str, float], ...] = ()  # further vType attributes of the model, e.g. tau, minGap

    def __post_init__(self) -> None:
        if not self.id:
            raise ValueError("id must be given")
        _check_pos(self, "length_m", "width_m", "max_speed_mps", "accel_mps2", "decel_mps2", "emergency_decel_mps2")
        if self.emergency_decel_mps2 < self.decel_mps2:
            raise ValueError("emergency_decel_mps2 must be >= decel_mps2")
        if not re.match(r"^[A-Za-z][A-Za-z0-9_]*$", self.car_following_model):
            raise ValueError(f"car_following_model: not a model name: {self.car_following_model!r}")
        for key, value in self.cf_params:
            if not re.match(r"^[A-Za-z][A-Za-z0-9_]*$", key):
                raise ValueError(f"cf_params.{key}: not an attribute name")
            if not math.isfinite(value):
                raise ValueError(f"cf_params.{key}: must be finite, got {value!r}")


@dataclass(frozen=True, slots=True)
class PlatoonSpec:
    """``count`` lead vehicles ahead of the ego on its lane (layout: module docstring)."""

    count: int = 1
    spacing_m: float = 30.0  # [m] bumper-to-bumper gap between consecutive vehicles (ego included)
    speed_mps: float = 0.0  # [m/s] initial speed of the followers (lead_0 starts at profile.initial_speed_mps)
    vtype: VehicleTypeSpec = field(default_factory=VehicleTypeSpec)

    def __post_init__(self) -> None:
        if self.count < 0:
            raise ValueError(f"count must be >= 0, got {self.count!r}")
        _check_pos(self, "spacing_m")
        _check_nonneg(self, "speed_mps")


@dataclass(frozen=True, slots=True)
class Phase:
    """One manoeuvre of the first lead (kinds: module docstring)."""

    kind: str = "cruise"  # accelerate | cruise | decelerate | brake
    to_mps: float = 0.0  # [m/s] target speed (accelerate, decelerate)
    rate_mps2: float = 0.0  # [m/s²] magnitude of the acceleration (accelerate) or deceleration (decelerate, brake)
    duration_s: float = 0.0  # [s] (cruise)

    def __post_init__(self) -> None:
        if self.kind not in PHASE_KINDS:
            raise ValueError(f"kind must be one of {', '.join(PHASE_KINDS)}, got {self.kind!r}")
        _check_nonneg(self, "to_mps", "rate_mps2", "duration_s")
        if self.kind != "cruise" and self.rate_mps2 <= 0:
            raise ValueError(f"rate_mps2 must be > 0 for {self.kind}, got {self.rate_mps2!r}")
        if self.kind == "brake" and self.to_mps != 0:
            raise ValueError("to_mps: brake always ends at standstill (use decelerate)")


@dataclass(frozen=True, slots=True)
class RandomProfileSpec:
    """Seeded random profile: alternating speed changes and cruises, drawn uniformly until ``duration_s``."""

    duration_s: float = 120.0  # [s]
    min_speed_mps: float = 5.0  # [m/s]
    max_speed_mps: float = 30.0  # [m/s]
    min_rate_mps2: float = 0.5  # [m/s²] of each speed change
    max_rate_mps2: float = 3.0  # [m/s²]
    min_cruise_s: float = 3.0  # [s]
    max_cruise_s: float = 15.0  # [s]

    def __post_init__(self) -> None:
        _check_nonneg(self, "duration_s", "min_speed_mps", "max_speed_mps", "min_cruise_s", "max_cruise_s")
        _check_pos(self, "min_rate_mps2", "max_rate_mps2")
        for lo, hi in (("min_speed_mps", "max_speed_mps"), ("min_rate_mps2", "max_rate_mps2"),
                       ("min_cruise_s", "max_cruise_s")):
            if getattr(self, lo) > getattr(self, hi):
                raise ValueError(f"{lo} must be <= {hi}")


@dataclass(frozen=True, slots=True)
class SpeedProfileSpec:
    """The first lead's target speed: scripted ``phases`` or a seeded ``random`` profile."""

    kind: str = "phases"  # phases | random
    initial_speed_mps: float = 0.0  # [m/s]
    phases: tuple[Phase, ...] = ()
    random: RandomProfileSpec = field(default_factory=RandomProfileSpec)

    def __post_init__(self) -> None:
        if self.kind not in ("phases", "random"):
            raise ValueError(f"kind must be phases or random, got {self.kind!r}")
        _check_nonneg(self, "initial_speed_mps")
        v = self.initial_speed_mps
        for i, ph in enumerate(self.phases):
            if ph.kind == "accelerate" and ph.to_mps < v:
                raise ValueError(f"phases[{i}].to_mps: accelerate to {ph.to_mps} below the current {v} m/s")
            if ph.kind == "decelerate" and ph.to_mps > v:
                raise ValueError(f"phases[{i}].to_mps: decelerate to {ph.to_mps} above the current {v} m/s")
            v = 0.0 if ph.kind == "brake" else (v if ph.kind == "cruise" else ph.to_mps)


@dataclass(frozen=True, slots=True)
class FlowSpec:
    """Background traffic: a SUMO flow from one edge to another."""

    id: str = "flow"
    from_edge: str = ""
    to_edge: str = ""
    vehs_per_hour: float = 600.0  # [veh/h]
    begin_s: float = 0.0  # [s]
    end_s: float = 3600.0  # [s]
    depart_lane: str = "best"  # SUMO departLane: best | random | free | <index>
    depart_speed: str = "max"  # SUMO departSpeed: max | desired | <m/s>
    vtype: VehicleTypeSpec = field(default_factory=VehicleTypeSpec)

    def __post_init__(self) -> None:
        if not self.id or not self.from_edge or not self.to_edge:
            raise ValueError("id, from_edge and to_edge must be given")
        _check_pos(self, "vehs_per_hour")
        _check_nonneg(self, "begin_s", "end_s")
        if self.end_s < self.begin_s:
            raise ValueError("end_s must be >= begin_s")


@dataclass(frozen=True, slots=True)
class Scenario:
    """A whole scenario file."""

    name: str = ""
    description: str = ""
    step_s: float = 0.01  # [s] SUMO step length
    network: NetworkSpec = field(default_factory=lambda: NetworkSpec(generator="grid"))
    ego: EgoSpec = field(default_factory=lambda: EgoSpec(lane="A0B0_0"))
    platoon: PlatoonSpec = field(default_factory=PlatoonSpec)
    profile: SpeedProfileSpec = field(default_factory=SpeedProfileSpec)
    flows: tuple[FlowSpec, ...] = ()
    base_dir: str = ""  # folder of the scenario file (set by load_scenario; resolves network.file)
    source: str = ""  # the scenario file itself (set by load_scenario; copied into a run's outputs)

    def __post_init__(self) -> None:
        _check_pos(self, "step_s")
        ids = [f.id for f in self.flows]
        if len(set(ids)) != len(ids):
            raise ValueError("flows: duplicate id")


def _pairs(value: Any, where: str, kinds: tuple[type, ...]) -> tuple[tuple[str, Any], ...]:
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: expected a table, got {value!r}")
    out = []
    for k, v in sorted(value.items()):
        if (isinstance(v, bool) and bool not in kinds) or not isinstance(v, kinds):
            raise ConfigError(f"{where}.{k}: expected {' or '.join(t.__name__ for t in kinds)}, got {v!r}")
        out.append((k, float(v) if kinds == (int, float) and isinstance(v, int | float) else v))
    return tuple(out)


def _prepare_vtype(doc: dict[str, Any], where: str) -> None:
    vt = doc.get("vtype")
    if isinstance(vt, dict) and "cf_params" in vt:
        vt["cf_params"] = _pairs(vt["cf_params"], f"{where}.vtype.cf_params", (int, float))


def scenario_from_mapping(doc: dict[str, Any], where: str, base_dir: str = "") -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML document; errors name ``where: table.field``."""
    doc = json.loads(json.dumps(doc))  # deep copy (TOML values are JSON-compatible)
    net = doc.get("network")
    if isinstance(net, dict) and "options" in net:
        net["options"] = _pairs(net["options"], f"{where}:network.options", (str, int, float, bool))
    if isinstance(doc.get("platoon"), dict):
        _prepare_vtype(doc["platoon"], f"{where}:platoon")
    flows = doc.get("flows")
    if isinstance(flows, list):
        for i, fl in enumerate(flows):
            if isinstance(fl, dict):
                _prepare_vtype(fl, f"{where}:flows[{i}]")
    for key in ("base_dir", "source"):
        if key in doc:
            raise ConfigError(f"{where}:{key}: unknown parameter (set from the file's location)")
    sc = from_mapping(Scenario, doc, f"{where}:" if where else "")
    return replace(sc, base_dir=base_dir)


def scenario_path(name_or_path: str | Path) -> Path:
    """A scenario name (``platoon``) → ``config/scenarios/platoon.toml``; a path is returned as is."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.parent != Path("."):
        return p
    return SCENARIO_DIR / f"{p}.toml"


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario by name or path (:class:`ConfigError` names the file and field)."""
    path = scenario_path(name_or_path)
    sc = scenario_from_mapping(load_toml(path), str(path), str(path.resolve().parent))
    return replace(sc, source=str(path.resolve()))


def scenario_option(value: str) -> str:
    """``--scenario`` as a CLI option (argparse ``type``): a name or path that loads, else the reason in one line."""
    import argparse

    try:
        load_scenario(value)
    except (OSError, ValueError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


def platoon_positions(sc: Scenario) -> list[float]:
    """Front-bumper lane positions [m] of ``lead_0`` (head) … ``lead_{count-1}`` (just ahead of the ego)."""
    p = sc.platoon
    step = p.spacing_m + p.vtype.length_m
    return [sc.ego.position_m + (p.count - k) * step for k in range(p.count)]


# ----------------------------------------------------------------------------------------------- network


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/minisim/networks`` (``~/.cache/minisim/networks`` by default)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "minisim" / "networks"


def sumo_home() -> Path:
    """SUMO_HOME of the installed ``eclipse-sumo`` package."""
    import sumo  # type: ignore[import-untyped]  # the eclipse-sumo wheel

    return Path(str(sumo.SUMO_HOME))


def network_key(spec: NetworkSpec) -> str:
    """Cache key: SHA-256 (16 hex digits) of the netgenerate arguments and the SUMO version folder."""
    payload = json.dumps({"args": spec.netgenerate_args(), "sumo": str(sumo_home())}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def network_path(sc: Scenario, cache_dir: str | Path | None = None, *, timeout_s: float = 120.0) -> Path:
    """The scenario's ``.net.xml``: the user file (checked readable) or the netgenerate result, built once.

    Generated networks are cached as ``<cache_dir>/<network_key>.net.xml``; the file is written under a
    temporary name and renamed, so concurrent builders never see a partial network. netgenerate errors
    raise :class:`ConfigError` naming ``network.options`` with netgenerate's message.
    """
    spec = sc.network
    if spec.file:
        p = Path(spec.file)
        if not p.is_absolute() and sc.base_dir:
            p = Path(sc.base_dir) / p
        if not p.is_file() or not os.access(p, os.R_OK):
            raise ConfigError(f"network.file: cannot read {p}")
        return p
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    out = cache / f"{network_key(spec)}.net.xml"
    if out.is_file():
        return out
    home = sumo_home()
    fd, tmp_name = tempfile.mkstemp(suffix=".net.xml", dir=cache)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        cmd = [str(home / "bin" / "netgenerate"), *spec.netgenerate_args(), f"--output-file={tmp}"]
        env = {**os.environ, "SUMO_HOME": str(home)}
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env, check=False)
        if res.returncode != 0:
            msg = " ".join(line.strip() for line in res.stderr.splitlines() if line.startswith("Error"))
            raise ConfigError(f"network.options: netgenerate failed: {msg or res.stderr.strip()}")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def check_network(sc: Scenario, net_file: str | Path) -> None:
    """Check the scenario against its network: lanes, edges and positions exist (ConfigError naming the field)."""
    import sumolib  # type: ignore[import-untyped]

    try:
        net = sumolib.net.readNet(str(net_file))
    except Exception as exc:  # sumolib raises parser errors of several kinds
        raise ConfigError(f"network: cannot read {net_file}: {exc}") from None
    try:
        lane = net.getLane(sc.ego.lane)
    except (KeyError, IndexError, ValueError):  # unknown edge, lane index out of range, no "_<index>" suffix
        raise ConfigError(f"ego.lane: no lane {sc.ego.lane!r} in {net_file}") from None
    length = float(lane.getLength())
    if sc.ego.position_m > length:
        raise ConfigError(f"ego.position_m: {sc.ego.position_m} beyond the lane length {length:.1f} m")
    pos = platoon_positions(sc)
    if pos and pos[0] > length:
        raise ConfigError(f"platoon.spacing_m: the platoon head at {pos[0]:.1f} m does not fit on "
                          f"{sc.ego.lane} ({length:.1f} m)")
    for i, e in enumerate(sc.ego.route):
        if not net.hasEdge(e):
            raise ConfigError(f"ego.route[{i}]: no edge {e!r}")
    for i, fl in enumerate(sc.flows):
        for name in ("from_edge", "to_edge"):
            if not net.hasEdge(getattr(fl, name)):
                raise ConfigError(f"flows[{i}].{name}: no edge {getattr(fl, name)!r}")


# ------------------------------------------------------------------------------------------ speed profile


def random_phases(spec: RandomProfileSpec, initial_speed_mps: float, seed: int) -> tuple[Phase, ...]:
    """Draw alternating speed changes (uniform target speed and rate) and cruises until ``duration_s``."""
    rng = np.random.default_rng(seed)
    phases: list[Phase] = []
    v, t = initial_speed_mps, 0.0
    while t < spec.duration_s:
        target = float(rng.uniform(spec.min_speed_mps, spec.max_speed_mps))
        rate = float(rng.uniform(spec.min_rate_mps2, spec.max_rate_mps2))
        phases.append(Phase(kind="accelerate" if target >= v else "decelerate", to_mps=target, rate_mps2=rate))
        t += abs(target - v) / rate
        v = target
        cruise = float(rng.uniform(spec.min_cruise_s, spec.max_cruise_s))
        phases.append(Phase(kind="cruise", duration_s=cruise))
        t += cruise
    return tuple(phases)


def profile_breakpoints(phases: tuple[Phase, ...], initial_speed_mps: float) -> tuple[FloatArray, FloatArray]:
    """Corner points ``(t_i, v_i)`` of the piecewise-linear target speed."""
    ts, vs = [0.0], [initial_speed_mps]
    for ph in phases:
        v = vs[-1]
        if ph.kind == "cruise":
            dur, v_end = ph.duration_s, v
        else:
            v_end = 0.0 if ph.kind == "brake" else ph.to_mps
            if (ph.kind == "accelerate") != (v_end >= v) and v_end != v:
                raise ValueError(f"{ph.kind} to {v_end} m/s from {v} m/s")
            dur = abs(v_end - v) / ph.rate_mps2
        ts.append(ts[-1] + dur)
        vs.append(v_end)
    return np.asarray(ts), np.asarray(vs)


def lead_speed_profile(profile: SpeedProfileSpec, dt: float, seed: int = 0) -> tuple[FloatArray, FloatArray]:
    """The first lead's target speed sampled every ``dt`` [s] from 0 to the end of the last phase.

    Returns ``(t, v)`` with ``t[k] = k·dt`` and ``v`` the piecewise-linear speed (:func:`profile_breakpoints`)
    at those instants, so inside a phase ``Δv/dt`` equals the scripted rate exactly. ``seed`` drives the
    ``random`` profile (:func:`random_phases`) and is ignored for scripted phases.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    if profile.kind == "random":
        phases = random_phases(profile.random, profile.initial_speed_mps, seed)
    else:
        phases = profile.phases
    bt, bv = profile_breakpoints(phases, profile.initial_speed_mps)
    n = math.floor(bt[-1] / dt + 1e-9) + 1
    t = np.arange(n, dtype=np.float64) * dt
    return t, np.interp(t, bt, bv)
