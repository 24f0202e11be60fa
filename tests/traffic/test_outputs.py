"""SUMO's own outputs of a run (services/traffic/outputs.py): ``World(..., outputs=DIR)``, ``--outputs DIR``.

libsumo is one instance per process: every World here is opened in a ``with`` block and closed before the next."""

from __future__ import annotations

import itertools
import json
import signal
import sys
import threading
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest

from services.common.bus import BusOptions, Node, open_router
from services.common.keys import WORLD_TRAFFIC
from services.common.messages import WorldTraffic
from services.traffic.coupling import Pose
from services.traffic.outputs import FCD_PERIOD_S, fcd_period_s
from services.traffic.scenario import Scenario, load_scenario, network_path, scenario_from_mapping
from services.traffic.world import Snapshot, World
from tests.conftest import Proc, free_port

libsumo: Any = pytest.importorskip("libsumo", reason="libsumo is a dependency of the traffic service")

STEP_S = 0.01  # [s] the World's default step (the service's 100 Hz)
WAIT = 60.0  # [s] upper bound on waits for the service (never a synchronisation)


@pytest.fixture(scope="module")
def net(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return network_path(load_scenario("platoon"), tmp_path_factory.mktemp("nets"))


def _run(sc: Scenario, net: Path, seconds: float, outputs: Path | None = None) -> list[Snapshot]:
    with World(sc, net, outputs=outputs) as w:
        return [w.step() for _ in range(round(seconds / STEP_S))]


def _fcd(path: Path) -> tuple[list[float], set[str]]:
    """The timestep times and the vehicle ids of an fcd.xml."""
    root = ET.parse(path).getroot()
    assert root.tag == "fcd-export"
    steps = root.findall("timestep")
    return [float(s.attrib["time"]) for s in steps], {v.attrib["id"] for s in steps for v in s.findall("vehicle")}


def test_a_world_run_writes_fcd_tripinfo_ssm_and_the_scenario_copy(net: Path, tmp_path: Path) -> None:
    sc = load_scenario("platoon")
    out = tmp_path / "run"
    snaps = _run(sc, net, 3.0, out)
    seen = {v.id for s in snaps for v in s.vehicles}
    assert {"lead_0", "lead_1", "lead_2", "ego_cab0"} <= seen

    times, ids = _fcd(out / "fcd.xml")
    assert times[0] <= STEP_S and times[-1] >= snaps[-1].t - FCD_PERIOD_S - STEP_S  # the whole run
    assert all(abs(b - a - FCD_PERIOD_S) < 1e-6 for a, b in itertools.pairwise(times))
    assert ids == seen

    trips = ET.parse(out / "tripinfo.xml").getroot()
    assert trips.tag == "tripinfos"
    devices = {t.attrib["id"]: t.attrib["devices"].split() for t in trips.findall("tripinfo")}
    assert set(devices) == seen  # unfinished trips are written too
    assert all(f"ssm_{vid}" in d for vid, d in devices.items())  # every vehicle carries SSM, the ego included
    assert ET.parse(out / "ssm.xml").getroot().tag == "SSMLog"

    copy = out / "scenario"
    assert (copy / "platoon.toml").read_bytes() == Path(sc.source).read_bytes()
    assert ET.parse(copy / net.name).getroot().tag == "net"
    assert ET.parse(copy / "types.add.xml").getroot().tag == "additional"
    manifest = json.loads((copy / "world.json").read_text())
    assert manifest["seed"] == 0 and manifest["step_s"] == STEP_S and manifest["cabins"] == ["cab0"]
    # the folder reproduces the run without the cache: the copied network is found under its cache key
    again = load_scenario(copy / "platoon.toml")
    assert again.network == sc.network and network_path(again, copy) == copy / net.name


def test_outputs_do_not_change_the_run(net: Path, tmp_path: Path) -> None:
    sc = load_scenario("platoon")
    assert _run(sc, net, 2.0) == _run(sc, net, 2.0, tmp_path / "run")


def test_the_ssm_device_logs_the_ego_closing_in_on_a_standing_lead(net: Path, tmp_path: Path) -> None:
    doc = {"name": "closing", "network": {
               "generator": "grid", "options": {"grid.x-number": 2, "grid.y-number": 1, "grid.x-length": 3000.0,
                                                "default.lanenumber": 3, "default.speed": 36.11,
                                                "no-turnarounds": True}},
           "ego": {"lane": "A0B0_1", "position_m": 100.0, "speed_mps": 10.0, "route": ["A0B0"]},
           "platoon": {"count": 1, "spacing_m": 40.0}, "profile": {"kind": "phases", "initial_speed_mps": 0.0}}
    sc = scenario_from_mapping(doc, "closing")
    out = tmp_path / "run"
    with World(sc, net, outputs=out) as w:  # the external ego drives at 10 m/s towards lead_0 standing 40 m ahead
        p = w.spawn_pose("cab0")
        for k in range(250):
            w.set_ego("cab0", Pose(p.x + 10.0 * STEP_S * (k + 1), p.y, p.yaw), 10.0)
            w.step()
    conflicts = ET.parse(out / "ssm.xml").getroot().findall("conflict")
    mine = [c for c in conflicts if (c.attrib["ego"], c.attrib["foe"]) == ("ego_cab0", "lead_0")]
    assert mine, [c.attrib for c in conflicts]
    min_ttc = mine[0].find("minTTC")
    assert min_ttc is not None and 0.0 < float(min_ttc.attrib["value"]) < 3.0  # below the TTC threshold
    assert json.loads((out / "scenario" / "scenario.json").read_text())["name"] == "closing"  # no file: a record


def test_the_fcd_period_is_a_whole_number_of_steps() -> None:
    assert fcd_period_s(0.01) == pytest.approx(0.1)
    assert fcd_period_s(1 / 30) == pytest.approx(0.1)
    assert fcd_period_s(0.004) == pytest.approx(0.1)
    assert fcd_period_s(0.5) == 0.5  # never shorter than one step


@pytest.mark.parametrize("cmd", [["traffic"], ["traffic-simulate"]])
@pytest.mark.parametrize("case", ["file", "no-parent"])
def test_the_cli_refuses_a_bad_outputs_folder(cmd: list[str], case: str, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    from services.traffic.__main__ import main
    from services.traffic.cli import simulate_main

    bad = tmp_path / "a_file"
    bad.write_text("x")
    if case == "no-parent":
        bad = tmp_path / "missing" / "run"
    with pytest.raises(SystemExit) as exc:
        if cmd == ["traffic"]:
            main(["--outputs", str(bad)])
        else:
            simulate_main(["--output", str(tmp_path / "o.csv"), "--summary", str(tmp_path / "s.json"),
                           "--outputs", str(bad)], "minisim traffic simulate")
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--outputs" in err[0] and str(bad) in err[0], err
    assert not bad.exists() or bad.is_file()


def test_the_service_completes_its_outputs_on_sigterm(procs: list[Proc], tmp_path: Path) -> None:
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_router((router_ep,))
    out = tmp_path / "run"
    try:
        svc = Proc([sys.executable, "-m", "services.traffic", "--cache", str(tmp_path / "nets"), "--outputs",
                    str(out), "--connect", router_ep])
        procs.append(svc)
        with Node("test", BusOptions(connect=(router_ep,))) as node:
            ran = threading.Event()
            last: list[float] = []

            def on_world(m: WorldTraffic) -> None:
                last.append(m.t)
                if m.t > 1.0:
                    ran.set()

            node.subscriber(WORLD_TRAFFIC, WorldTraffic, on_world)
            assert ran.wait(WAIT), "no world/traffic past 1 s"
            svc.p.send_signal(signal.SIGTERM)
            assert svc.p.wait(WAIT) == 0, svc.p.stderr.read().decode() if svc.p.stderr else ""
    finally:
        router.close()
    times, ids = _fcd(out / "fcd.xml")
    assert times[-1] >= 1.0 and {"lead_0", "ego_cab0"} <= ids
    assert {t.attrib["id"] for t in ET.parse(out / "tripinfo.xml").getroot()} >= {"lead_0", "ego_cab0"}
    assert ET.parse(out / "ssm.xml").getroot().tag == "SSMLog"
    assert (out / "scenario" / "platoon.toml").is_file()
