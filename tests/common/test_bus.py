"""Bus over real Zenoh on 127.0.0.1 (two sessions, multicast scouting off)."""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import msgspec
import pytest
import zenoh

from services.common import messages
from services.common.bus import (
    BusConfigError,
    BusOptions,
    Mailbox,
    Node,
    SourceLock,
    check_endpoint,
    make_config,
    open_router,
    publisher_matched,
    query_status,
    wait_for_peer,
)
from services.common.keys import CabinKeys
from services.common.messages import MESSAGE_TYPES
from tests.conftest import free_port

WAIT = 10.0  # generous upper bound for events on a loaded CI machine; tests wait on events, never sleep


def sample_of(cls: type[messages.Message]) -> messages.Message:
    """One non-trivial instance of every message type."""
    extra: dict[str, Any] = {
        "Status": dict(service="svc", cabin="cab0", keys=[messages.KeyStats(key="k", direction="pub", count=3)],
                       loop=messages.LoopStats(rate_hz=1000.0, ticks=5), extra={"rms": 0.25}),
        "DrivesState": dict(axes=[messages.AxisState(name="rail", node_id=1, position=0.1),
                                  messages.AxisState(name="seat", node_id=2, position=-0.05)], mode="running"),
        "WorldTraffic": dict(vehicles=[messages.TrafficVehicle(id="lead", x=10.0, speed=13.9)],
                             egos=[messages.EgoHeadway(cabin="cab0", vehicle_id="ego", leader_id="lead",
                                                       gap=20.0, time_headway=1.4, ttc=None)]),
        "DriverInput": dict(throttle=0.4, gear=2, steer=-0.1),
        "GatewayCommand": dict(command="reset", seq=7, reason="operator"),
        "VehicleState": dict(x=3.0, y=-1.0, speed=12.5, engine_rpm=2100.0, gear=3),
        "LogRecord": dict(service="svc", level=30, name="minisim.svc", message="late SYNC", line=7),
    }
    return cls(t=1.25, stamp_ns=time.time_ns(), **extra.get(cls.__name__, {}))


def key_for(cls: type[messages.Message], k: CabinKeys) -> str:
    return {
        "DriverInput": k.driver_input, "VehicleState": k.vehicle_state, "PlatformSetpoint": k.platform_setpoint,
        "SeatSetpoint": k.seat_setpoint, "HapticsTorque": k.haptics_torque, "DrivesState": k.drives_state,
        "EStop": k.estop, "GatewayCommand": k.gateway_command, "WorldTraffic": "minisim/world/traffic",
        "Status": k.status("svc"),
        "RoadGeometry": "minisim/world/road", "LogRecord": k.log("svc"),
    }[cls.__name__]


def test_two_sessions_exchange_every_message_type(listen_opts: BusOptions, connect_opts: BusOptions) -> None:
    with Node("sink", listen_opts) as sink, Node("source", connect_opts) as source:
        got: dict[str, list[messages.Message]] = {}
        done = threading.Event()

        def make_handler(name: str) -> Any:
            def handler(msg: messages.Message) -> None:
                got.setdefault(name, []).append(msg)
                if len(got) == len(MESSAGE_TYPES):
                    done.set()
            return handler

        sent = {}
        for name, cls in MESSAGE_TYPES.items():
            sink.subscriber(key_for(cls, sink.keys), cls, make_handler(name))
        for name, cls in MESSAGE_TYPES.items():
            pub = source.publisher(key_for(cls, source.keys), cls, block=True)
            assert pub.wait_for_subscribers(WAIT), f"no subscriber matched for {name}"
            sent[name] = sample_of(cls)
            pub.put(sent[name])
        assert done.wait(WAIT), f"missing: {set(MESSAGE_TYPES) - set(got)}"
        for name in MESSAGE_TYPES:
            assert got[name] == [sent[name]]


def test_subscriber_survives_malformed_payloads_and_delivers_every_valid_one(
    listen_opts: BusOptions, connect_opts: BusOptions
) -> None:
    n_valid = 1000
    with Node("sink", listen_opts) as sink:
        received: list[messages.PlatformSetpoint] = []
        done = threading.Event()

        def handler(msg: messages.PlatformSetpoint) -> None:
            received.append(msg)
            if len(received) == n_valid:
                done.set()

        sub = sink.subscriber(sink.keys.platform_setpoint, messages.PlatformSetpoint, handler)
        session = zenoh.open(make_config(connect_opts))
        try:
            pub = session.declare_publisher(sink.keys.platform_setpoint,
                                            congestion_control=zenoh.CongestionControl.BLOCK)
            matched = threading.Event()
            listener = pub.declare_matching_listener(lambda s: matched.set() if s.matching else None)
            assert publisher_matched(pub) or matched.wait(WAIT)
            listener.undeclare()
            garbage = [b"", b"\xff\x00binary", b"{", b"[]", b'{"position": "far"}', b'{"position": 1e999}',
                       b'{"velocity": null}', b"nan", b'{"t": [1]}', b'"just a string"']
            for i in range(n_valid):
                pub.put(garbage[i % len(garbage)])
                pub.put(messages.encode(messages.PlatformSetpoint(t=i * 1e-3, position=i * 1e-4)))
            assert done.wait(WAIT), f"delivered {len(received)} of {n_valid}"
            assert [m.t for m in received] == [i * 1e-3 for i in range(n_valid)]
            assert sub.count == n_valid
            assert sub.dropped == n_valid
            assert sub.last_error.startswith("invalid PlatformSetpoint")
            # the drops are visible through the node's status queryable
            replies = [r for r in query_status(session, sink.keys.status("sink"), timeout=WAIT)]
            status = next(r for r in replies if isinstance(r, messages.Status))
            stats = next(k for k in status.keys if k.key == sink.keys.platform_setpoint)
            assert (stats.count, stats.dropped, stats.direction) == (n_valid, n_valid, "sub")
        finally:
            session.close()


def test_handler_errors_are_counted_and_do_not_stop_the_subscriber(
    listen_opts: BusOptions, connect_opts: BusOptions
) -> None:
    with Node("sink", listen_opts) as sink, Node("source", connect_opts) as source:
        seen: list[float] = []
        done = threading.Event()

        def handler(msg: messages.HapticsTorque) -> None:
            seen.append(msg.torque)
            if len(seen) == 10:
                done.set()
            if msg.torque < 0:
                raise RuntimeError("negative torque not handled")

        sub = sink.subscriber(sink.keys.haptics_torque, messages.HapticsTorque, handler)
        pub = source.publisher(source.keys.haptics_torque, messages.HapticsTorque, block=True)
        assert pub.wait_for_subscribers(WAIT)
        for i in range(10):
            pub.put(messages.HapticsTorque(torque=-1.0 if i % 3 == 0 else float(i)))
        assert done.wait(WAIT)
        deadline = time.monotonic() + WAIT   # the 10th handler call is still finishing its bookkeeping
        while sub.dropped + sub.count < 10 and time.monotonic() < deadline:
            threading.Event().wait(0.001)
        assert sub.dropped == 4 and sub.count == 6
        assert "negative torque" in sub.last_error


def _wait_count(box: Mailbox[Any], wake: threading.Event, n: int) -> bool:
    """Wait (on the mailbox's wake event) until ``box`` has counted ``n`` samples, valid or dropped."""
    deadline = time.monotonic() + WAIT
    while box.count + box.dropped < n:
        if time.monotonic() > deadline:
            return False
        wake.wait(0.05)
        wake.clear()
    return True


def test_latest_mailbox_holds_the_newest_valid_message(listen_opts: BusOptions, connect_opts: BusOptions) -> None:
    with Node("sink", listen_opts) as sink, Node("source", connect_opts) as source:
        wake = threading.Event()
        box = sink.latest(sink.keys.vehicle_state, messages.VehicleState, wake=wake)
        assert box.get() is None and box.age_s() == float("inf")
        pub = source.publisher(source.keys.vehicle_state, messages.VehicleState, block=True)
        assert pub.wait_for_subscribers(WAIT)
        for i in range(100):
            pub.put(messages.VehicleState(t=float(i), x=float(i)))
        assert _wait_count(box, wake, 100)
        newest = box.get()
        assert newest is not None and newest.t == 99.0   # newest sample wins
        assert box.get() is newest                       # nothing new: the same message again
        assert box.age_s() < WAIT


def test_mailbox_counts_every_malformed_sample_received_not_only_the_newest(
        listen_opts: BusOptions, connect_opts: BusOptions) -> None:
    # a flood of 20 000 garbage samples in 0.19 s was once counted as 78 drops: the ring kept only the newest
    with Node("sink", listen_opts) as sink, Node("source", connect_opts) as source:
        wake = threading.Event()
        box = sink.latest(sink.keys.vehicle_state, messages.VehicleState, wake=wake)
        pub = source.session.declare_publisher(sink.keys.vehicle_state,
                                               congestion_control=zenoh.CongestionControl.BLOCK)
        good = messages.encode(messages.VehicleState(t=1.0, x=5.0))
        deadline = time.monotonic() + WAIT
        while box.count == 0 and time.monotonic() < deadline:   # routes first, so nothing below is lost
            pub.put(good)
            wake.wait(0.05)
        sent_bad = 0
        for i in range(3000):
            pub.put(b"\xff{garbage" if i % 3 else b'{"t": "soon"}')
            sent_bad += 1
        pub.put(messages.encode(messages.VehicleState(t=2.0, x=6.0)))
        first_good = box.count
        deadline = time.monotonic() + WAIT
        while (box.dropped < sent_bad or box.count <= first_good) and time.monotonic() < deadline:
            wake.wait(0.05)
            wake.clear()
        assert box.dropped == sent_bad
        newest = box.get()
        assert newest is not None and newest.t == 2.0 and newest.x == 6.0   # the valid one after the flood
        pub.undeclare()


def test_source_lock_takes_one_publisher_and_ignores_the_others(
        listen_opts: BusOptions, connect_opts: BusOptions) -> None:
    with Node("gateway_can", listen_opts) as gw, Node("cueing", connect_opts) as cue, \
            Node("cueing", connect_opts) as intruder:
        wake = threading.Event()
        lock = SourceLock("cueing", release_s=60.0)
        box = gw.latest(gw.keys.platform_setpoint, messages.PlatformSetpoint, wake=wake, lock=lock,
                        max_future_s=0.05)
        mine = cue.publisher(cue.keys.platform_setpoint, messages.PlatformSetpoint, block=True)
        other = intruder.publisher(cue.keys.platform_setpoint, messages.PlatformSetpoint, block=True)
        assert mine.wait_for_subscribers(WAIT) and other.wait_for_subscribers(WAIT)
        deadline = time.monotonic() + WAIT
        while box.count == 0 and time.monotonic() < deadline:
            mine.put(messages.PlatformSetpoint(t=0.0, position=-0.27))
            wake.wait(0.05)
        assert lock.locked == cue.source
        for i in range(50):           # the second instance stamps ahead and says it is cueing too
            other.put(messages.PlatformSetpoint(t=10.0 + i, position=0.54))
        # from the future (the locked source itself, its clock 1 s ahead): dropped, counted
        mine.put(messages.PlatformSetpoint(t=1.0, position=0.3, stamp_ns=time.time_ns() + 1_000_000_000))
        mine.put(messages.PlatformSetpoint(t=2.0, position=-0.25))
        n = box.count
        deadline = time.monotonic() + WAIT
        while (box.count < n + 1 or lock.ignored < 50 or box.future < 1) and time.monotonic() < deadline:
            wake.wait(0.05)
            wake.clear()
            if box.count < n + 1:
                n = box.count
        newest = box.get()
        assert newest is not None and (newest.t, newest.position) == (2.0, -0.25)
        assert lock.ignored == 50 and lock.locked == cue.source and box.future == 1


def test_source_lock_lets_a_silent_source_go_and_takes_its_successor() -> None:
    lock = SourceLock("cueing", release_s=1.0)
    assert lock.accept("cueing/aa", 0.0)
    assert not lock.accept("cueing/bb", 0.5) and not lock.accept("seat/cc", 0.55)
    assert not lock.accept("", 0.6)
    assert lock.accept("cueing/aa", 0.9)
    assert not lock.accept("cueing/bb", 1.8)          # 0.9 s since aa's last sample
    assert lock.accept("cueing/bb", 2.0)               # aa silent for 1.1 s: bb (a restarted cueing) is taken
    assert not lock.accept("cueing/aa", 2.1)
    assert not lock.accept("seat/cc", 10.0)            # bb silent, but another service's samples are never taken
    assert (lock.locked, lock.ignored, lock.changes) == ("cueing/bb", 6, 2)


def test_status_queryable_reports_rates_counts_and_extra(listen_opts: BusOptions, connect_opts: BusOptions) -> None:
    with Node("vehicle", listen_opts) as node, Node("probe", connect_opts) as probe:
        pub = node.publisher(node.keys.vehicle_state, messages.VehicleState)
        node.status_extra = lambda: {"rms_error": 0.5, "mode": "test"}
        for _ in range(7):
            pub.put(messages.VehicleState())
        node.ready()
        replies: list[messages.Status] = []
        deadline = time.monotonic() + WAIT
        while not replies and time.monotonic() < deadline:   # routes may need a moment after open
            replies = [r for r in query_status(probe.session, node.keys.all_status, timeout=1.0)
                       if isinstance(r, messages.Status) and r.service == "vehicle"]
        assert replies, "no status reply"
        s = replies[0]
        assert s.cabin == "cab0" and s.extra == {"rms_error": 0.5, "mode": "test"}
        k = next(k for k in s.keys if k.key == node.keys.vehicle_state)
        assert (k.direction, k.count, k.dropped) == ("pub", 7, 0)


def test_params_queryable_answers_the_effective_parameters_as_json(listen_opts: BusOptions,
                                                                   connect_opts: BusOptions) -> None:
    import numpy as np

    from services.cueing.base import MotionLimits

    with Node("cueing", listen_opts) as node, Node("probe", connect_opts) as probe:
        node.params.update(limits=MotionLimits(position_m=0.5), gains=np.array([0.6, 2.5]), nan=float("nan"))
        doc: dict[str, Any] = {}
        deadline = time.monotonic() + WAIT
        while not doc and time.monotonic() < deadline:   # routes may need a moment after open
            for reply in probe.session.get(node.keys.all_params, timeout=1.0):
                if reply.ok is not None and str(reply.ok.key_expr) == node.keys.params("cueing"):
                    doc = json.loads(reply.ok.payload.to_bytes())
        assert doc["service"] == "cueing" and doc["cabin"] == "cab0"
        p = doc["params"]
        assert p["limits"]["position_m"] == 0.5 and p["limits"]["velocity_mps"] == MotionLimits().velocity_mps
        assert p["gains"] == [0.6, 2.5] and p["nan"] == "nan"         # numpy as lists, JSON has no NaN


def test_liveliness_token_appears_and_disappears(listen_opts: BusOptions, connect_opts: BusOptions) -> None:
    with Node("watcher", listen_opts) as watcher:
        events: list[tuple[str, zenoh.SampleKind]] = []
        put, gone = threading.Event(), threading.Event()

        def on_token(sample: zenoh.Sample) -> None:
            events.append((str(sample.key_expr), sample.kind))
            (put if sample.kind == zenoh.SampleKind.PUT else gone).set()

        sub = watcher.session.liveliness().declare_subscriber(watcher.keys.all_alive, on_token, history=True)
        svc = Node("seat", connect_opts)
        svc.ready()
        assert put.wait(WAIT)
        svc.close()
        assert gone.wait(WAIT)
        sub.undeclare()
        assert events[0] == ("minisim/cab0/alive/seat", zenoh.SampleKind.PUT)
        assert events[-1] == ("minisim/cab0/alive/seat", zenoh.SampleKind.DELETE)


def test_peers_exchange_data_directly_through_gossip_after_the_router_stops() -> None:
    """DESIGN.md topology: peers discover each other through the router, then talk directly."""
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_router((router_ep,))
    a = Node("a", BusOptions(connect=(router_ep,)))
    b = Node("b", BusOptions(connect=(router_ep,)))
    try:
        got: list[float] = []
        first, second = threading.Event(), threading.Event()

        def handler(m: messages.SeatSetpoint) -> None:
            got.append(m.angle)
            (first if m.angle == 1.0 else second).set()

        b.subscriber(b.keys.seat_setpoint, messages.SeatSetpoint, handler)
        pub = a.publisher(a.keys.seat_setpoint, messages.SeatSetpoint, block=True)
        assert pub.wait_for_subscribers(WAIT)
        # the router told each about the other (gossip): they open a direct link
        assert wait_for_peer(a.session, str(b.session.zid()), WAIT), "no direct link between the peers"
        assert str(b.session.zid()) in {str(z) for z in a.session.info.peers_zid()}
        pub.put(messages.SeatSetpoint(angle=1.0))
        assert first.wait(WAIT)
        router.close()
        pub.put(messages.SeatSetpoint(angle=2.0))
        assert second.wait(WAIT), "data did not flow peer to peer once the router had gone"
        assert got == [1.0, 2.0]
    finally:
        a.close()
        b.close()
        if not router.is_closed():
            router.close()


@pytest.mark.parametrize("bad", ["127.0.0.1:7447", "tcp/", "tcp/localhost", "tcp/host:99999", "carrier/x:1",
                                 "tcp//1.2.3.4:1"])
def test_invalid_endpoints_are_refused(bad: str) -> None:
    with pytest.raises(BusConfigError, match="invalid endpoint"):
        check_endpoint(bad)


@pytest.mark.parametrize("good", ["tcp/127.0.0.1:7447", "tcp/[::1]:0", "tcp/zenoh:7447", "udp/10.0.0.2:7447",
                                  "tls/router.lab:7447", "tcp/0.0.0.0:0#iface=eth0"])
def test_valid_endpoints_are_accepted(good: str) -> None:
    assert check_endpoint(good) == good


def test_defaults_are_peer_with_multicast_off_gossip_on_and_the_local_router() -> None:
    cfg = make_config(BusOptions())
    assert msgspec.json.decode(cfg.get_json("mode")) == "peer"
    assert msgspec.json.decode(cfg.get_json("scouting/multicast/enabled")) is False
    assert msgspec.json.decode(cfg.get_json("scouting/gossip/enabled")) is True
    assert msgspec.json.decode(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert msgspec.json.decode(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]


def test_zenoh_config_file_is_read_and_options_override_it(tmp_path: Any) -> None:
    f = tmp_path / "z.json5"
    f.write_text("{ // comments are fine in json5\n mode: 'client', connect: { endpoints: ['tcp/10.1.1.1:7447'] } }")
    cfg = make_config(BusOptions(zenoh_config=str(f), mode="peer", connect=("tcp/127.0.0.1:9",)))
    assert msgspec.json.decode(cfg.get_json("mode")) == "peer"
    assert msgspec.json.decode(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]
    f.write_text("{ mode: ")
    with pytest.raises(BusConfigError, match="invalid json5"):
        make_config(BusOptions(zenoh_config=str(f)))
    with pytest.raises(BusConfigError, match="file not found"):
        make_config(BusOptions(zenoh_config=str(tmp_path / "missing.json5")))
    f.write_text("{ mode: 'peer', no_such_section: { x: 1 } }")
    with pytest.raises(BusConfigError):
        make_config(BusOptions(zenoh_config=str(f)))


def test_a_lone_publisher_has_no_subscribers(listen_opts: BusOptions) -> None:
    with Node("alone", listen_opts) as node:
        pub = node.publisher(node.keys.vehicle_state, messages.VehicleState)
        assert pub.has_subscribers() is False
        assert pub.wait_for_subscribers(0.2) is False
