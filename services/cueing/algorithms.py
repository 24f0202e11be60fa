"""The cueing algorithms by name, with one way to build their parameters and run them.

Every algorithm module (none, classical, adaptive, optimal, mpc) follows the API of DESIGN.md: a frozen
``…Params`` dataclass with ``dt``, ``tilt`` and ``limits`` fields, ``initial_state``, ``step`` and ``run``.
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from services.common.params import ConfigError, from_mapping, load_toml
from services.cueing.base import MotionLimits
from services.cueing.lti import FloatArray

ALGORITHMS = ("none", "classical", "adaptive", "optimal", "mpc")
"""``none``: no motion (the W-Off cabin), the baseline; then the four washout algorithms of the paper."""
MOVING = ALGORITHMS[1:]
"""The algorithms that move the platform (what ``compare`` runs beside the ``none`` baseline)."""


@dataclass(frozen=True)
class Algorithm:
    name: str
    module: ModuleType
    params_cls: type

    def initial_state(self, p: Any) -> Any:
        return self.module.initial_state(p)

    def step(self, s: Any, ax: float, p: Any) -> Any:
        return self.module.step(s, ax, p)

    def run(self, ax: FloatArray, p: Any, s: Any = None, *, preview: bool = False) -> tuple[FloatArray, Any]:
        if preview and self.name == "mpc":
            return self.module.run(ax, p, s, preview=True)  # type: ignore[no-any-return]
        return self.module.run(ax, p, s)  # type: ignore[no-any-return]


def get(name: str) -> Algorithm:
    if name not in ALGORITHMS:
        raise ConfigError(f"unknown algorithm {name!r} (known: {', '.join(ALGORITHMS)})")
    mod = importlib.import_module(f"services.cueing.{name}")
    candidates = [
        obj for obj in vars(mod).values()
        if isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__name__.endswith("Params")
        and obj.__module__ == mod.__name__
        and {"dt", "tilt", "limits"} <= {f.name for f in dataclasses.fields(obj)}
    ]
    if len(candidates) != 1:
        raise RuntimeError(f"services.cueing.{name} must define exactly one …Params dataclass with dt, tilt, limits")
    return Algorithm(name, mod, candidates[0])


def make_params(alg: Algorithm, *, limits: MotionLimits, dt: float, tilt: bool,
                params_file: str | Path | None = None, seat: Any = None) -> Any:
    """Defaults of ``alg`` (the module's ``params_for`` when it has one), overridden by ``[<name>]`` of a TOML file.

    ``dt``, ``tilt`` and ``limits`` always come from the arguments (the CLI's ``--rate``, ``--tilt``,
    ``--condition``), not from the file. ``seat``: the seat that renders the tilt (services.seat.cueing's
    SeatCueingParams), given to the algorithms whose parameters model it (a ``seat`` field: mpc) when the tilt is on.
    """
    factory = getattr(alg.module, "params_for", None)
    base = factory(limits, dt, tilt) if callable(factory) else alg.params_cls(dt=dt, tilt=tilt, limits=limits)
    if seat is not None and tilt and "seat" in {f.name for f in dataclasses.fields(alg.params_cls)}:
        base = dataclasses.replace(base, seat=seat)
    if params_file is None:
        return base
    doc = load_toml(params_file)
    table = doc.get(alg.name, doc if not any(k in doc for k in ALGORITHMS) else {})
    if not isinstance(table, dict):
        raise ConfigError(f"{params_file}: [{alg.name}] must be a table")
    for reserved in ("dt", "tilt", "limits", "seat"):
        if reserved in table:
            raise ConfigError(f"{params_file}:{alg.name}.{reserved}: set by --rate/--tilt/--condition/--part, "
                              "not the file")
    overrides: Any = from_mapping(alg.params_cls, table, f"{params_file}:{alg.name}")
    changed = {f.name: getattr(overrides, f.name) for f in dataclasses.fields(alg.params_cls)
               if f.name in table}
    return dataclasses.replace(base, **changed)


def state_figures(state: Any) -> dict[str, int]:
    """Counters kept in an algorithm's state: held non-finite inputs, envelope interventions, MPC fallbacks."""
    out: dict[str, int] = {}
    for name in ("nonfinite", "fallbacks", "solves"):
        v = getattr(state, name, None)
        if isinstance(v, int):
            out[name] = v
    env = getattr(state, "env", None)
    if env is not None and isinstance(getattr(env, "limited", None), int):
        out["envelope_limited"] = env.limited
    return out
