"""SUMO's own outputs of a run: ``World(..., outputs=DIR)``, ``minisim-traffic --outputs DIR``.

SUMO writes them itself (its command-line options, :func:`sumo_output_args`) and completes them when the world
closes (``libsumo.close()``: open encounters and unfinished trips are written, every file gets its closing tag)::

    DIR/fcd.xml          every vehicle's position, angle, speed, acceleration, lane every FCD_PERIOD_S
    DIR/tripinfo.xml     one <tripinfo> per vehicle, also those still driving when the world closes
    DIR/ssm.xml          conflicts of every vehicle (egos included) with TTC, DRAC and PET (SUMO's SSM device)
    DIR/scenario/        what made the run (write_scenario_copy):
        <name>.toml      the scenario file as loaded (scenario.json instead for a scenario built in memory)
        <name>.net.xml   the network SUMO loaded, under its own name (for a generated network that is its cache
                         key, so ``--cache DIR/scenario`` finds it instead of building it again)
        types.add.xml    the additional file SUMO loaded: vehicle types and background flows (the platoon and the
                         egos are added through libsumo calls; world.json holds what places them)
        world.json       seed, step, cabins, ego model and geometry, SUMO version and command line

A crash or SIGKILL leaves the XML files cut off (SUMO buffers them); a normal stop (SIGTERM/SIGINT of the
service, the end of ``with World``) completes them.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

from services.traffic.coupling import EgoGeometry
from services.traffic.scenario import Scenario

FCD_FILE, TRIPINFO_FILE, SSM_FILE = "fcd.xml", "tripinfo.xml", "ssm.xml"
SCENARIO_SUBDIR = "scenario"
ADDITIONAL_FILE = "types.add.xml"
MANIFEST_FILE = "world.json"
# 10 Hz is plenty for trajectories and keeps fcd.xml ~10x smaller than at the 100 Hz step (SSM still sees every step)
FCD_PERIOD_S = 0.1
SSM_MEASURES = ("TTC", "DRAC", "PET")
# SUMO's default thresholds, stated so the run folder says what was logged: TTC < 3 s, DRAC > 3 m/s², PET < 2 s
SSM_THRESHOLDS = (3.0, 3.0, 2.0)


def check_outputs_dir(path: str | Path) -> Path:
    """``path`` as an outputs folder: an existing folder, or a new one whose parent exists (ValueError otherwise)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{p} exists and is not a folder")
    if not p.exists() and not p.parent.is_dir():
        raise ValueError(f"cannot create {p}: its parent folder {p.parent} does not exist")
    where = p if p.exists() else p.parent
    if not os.access(where, os.W_OK | os.X_OK):
        raise ValueError(f"cannot write into {where}")
    return p


def fcd_period_s(step_s: float) -> float:
    """[s] FCD period: the whole number of steps nearest to :data:`FCD_PERIOD_S`, at least one step."""
    return step_s * max(1, round(FCD_PERIOD_S / step_s))


def sumo_output_args(out: Path, step_s: float) -> list[str]:
    """SUMO options that write fcd.xml, tripinfo.xml and ssm.xml into ``out`` (equipping every vehicle with SSM)."""
    return ["--fcd-output", str(out / FCD_FILE), "--device.fcd.period", repr(fcd_period_s(step_s)),
            "--fcd-output.acceleration", "true",
            "--tripinfo-output", str(out / TRIPINFO_FILE), "--tripinfo-output.write-unfinished", "true",
            "--device.ssm.probability", "1", "--device.ssm.measures", " ".join(SSM_MEASURES),
            "--device.ssm.thresholds", " ".join(repr(v) for v in SSM_THRESHOLDS),
            "--device.ssm.file", str(out / SSM_FILE)]


def _copy(src: Path, dst: Path) -> None:
    """Copy ``src`` to ``dst`` unless they are the same file (a run replayed from its own folder)."""
    if dst.exists() and os.path.samefile(src, dst):
        return
    shutil.copyfile(src, dst)


def scenario_dir(out: Path) -> Path:
    """``out/scenario``, created (with ``out``) if missing."""
    d = out / SCENARIO_SUBDIR
    d.mkdir(parents=True, exist_ok=True)
    return d


def write_scenario_copy(out: Path, sc: Scenario, net_file: Path) -> Path:
    """Copy the scenario file and the network into ``out/scenario``; returns that folder."""
    d = scenario_dir(out)
    if sc.source:
        _copy(Path(sc.source), d / Path(sc.source).name)
    else:  # built in memory (tests, tools): its fields as a record; load_scenario does not read this back
        (d / "scenario.json").write_text(json.dumps(dataclasses.asdict(sc), indent=1) + "\n", encoding="utf-8")
    _copy(net_file, d / net_file.name)
    return d


def write_manifest(out: Path, *, seed: int, step_s: float, cabins: Sequence[str], ego_model: str,
                   geometry: EgoGeometry, net_file: Path, sumo_args: Sequence[str]) -> None:
    """``out/scenario/world.json``: the World's arguments and SUMO's command line (what the TOML does not hold)."""
    doc = {"seed": seed, "step_s": step_s, "cabins": list(cabins), "ego_model": ego_model,
           "ego_geometry": dataclasses.asdict(geometry), "network": str(net_file),
           "sumo_version": importlib.metadata.version("eclipse-sumo"), "sumo_args": list(sumo_args)}
    (scenario_dir(out) / MANIFEST_FILE).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
