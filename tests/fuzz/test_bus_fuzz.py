"""Every key a service subscribes to, fuzzed over real Zenoh on 127.0.0.1: ≥ 10 000 payloads per key (random bytes,
random JSON, valid messages and structurally near-valid ones, interleaved), into both receivers a service uses (the
newest-sample :class:`~services.common.bus.Mailbox` and the per-sample handler of ``Node.subscriber``).

Asserted: nothing raises, every payload the decoder refuses is counted as dropped — exactly, per sample received —
every valid one is taken (counted, handed to the handler in order, the newest one in the mailbox).
"""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Iterator
from typing import Any

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.common import messages
from services.common.bus import BusOptions, Node
from services.common.messages import GatewayCommand
from tests.conftest import free_port
from tests.fuzz.payloads import SUBSCRIBED, Putter, mutations, payload, valid

WAIT = 30.0
PER_KEY = 10_000
EXAMPLES = 60
RANDOM_PER_EXAMPLE = 20
MUTATIONS_PER_EXAMPLE = 230
FUTURE_S = 0.05


@pytest.fixture(scope="module")
def sink() -> Iterator[tuple[Node, str]]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    with Node("sink", BusOptions(listen=(ep,), connect=())) as node:
        yield node, ep


def _decoded(payload: bytes, cls: type[messages.Message]) -> messages.Message | None:
    """The message a receiver must take (None: one it must drop)."""
    try:
        return messages.decode(payload, cls)
    except messages.DecodeError:
        return None


@pytest.mark.parametrize("key", list(SUBSCRIBED), ids=[c.__name__ for c in SUBSCRIBED.values()])
def test_every_bad_payload_is_counted_and_every_valid_one_taken(sink: tuple[Node, str], key: str) -> None:
    node, ep = sink
    cls = SUBSCRIBED[key]
    wake = threading.Event()
    box = node.latest(key, cls, wake=wake, max_future_s=FUTURE_S)
    handled: list[Any] = []
    sub = node.subscriber(key, cls, handled.append)
    pub = Putter(key, ep)
    # routes first: a valid sample, repeated until it is seen (nothing below may be lost to route set-up)
    hello = msgspec.json.encode(cls(command="hold") if cls is GatewayCommand else cls())
    deadline = time.monotonic() + WAIT
    while (box.count == 0 or sub.count == 0) and time.monotonic() < deadline:
        pub.put(hello)
        pub.flush()
        wake.wait(0.05)
    assert box.count and sub.count, "no route to the sink"
    handled.clear()
    sent = {"ok": 0, "bad": 0}

    @settings(max_examples=EXAMPLES, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example,
                                     HealthCheck.function_scoped_fixture])
    @given(st.lists(payload(cls), min_size=RANDOM_PER_EXAMPLE, max_size=RANDOM_PER_EXAMPLE), valid(cls),
           st.randoms(use_true_random=False))
    def run(batch: list[bytes], msg: messages.Message, rnd: random.Random) -> None:
        near = mutations(msg)
        rnd.shuffle(near)
        mixed = batch + near[:MUTATIONS_PER_EXAMPLE]
        rnd.shuffle(mixed)
        sentinel = msgspec.structs.replace(msg, stamp_ns=0)
        mixed.append(msgspec.json.encode(sentinel))        # the last one is valid: it must be the newest
        b0 = (box.count, box.dropped, sub.count, sub.dropped)
        handled.clear()
        expected: list[messages.Message] = []
        box_ok = 0
        for p in mixed:
            pub.put(p)
            m = _decoded(p, cls)
            if m is not None:
                expected.append(m)
                box_ok += m.stamp_ns <= time.time_ns() + int(FUTURE_S * 1e9)   # the mailbox's own rule
        pub.flush()
        n = len(mixed)
        end = time.monotonic() + WAIT
        while (box.count + box.dropped - b0[0] - b0[1] < n or sub.count + sub.dropped - b0[2] - b0[3] < n) \
                and time.monotonic() < end:
            wake.wait(0.05)
            wake.clear()
        assert (box.count - b0[0], box.dropped - b0[1]) == (box_ok, n - box_ok)
        assert (sub.count - b0[2], sub.dropped - b0[3]) == (len(expected), n - len(expected))
        assert box.get() == sentinel
        assert handled == expected                          # every valid one, in order, and nothing else
        sent["ok"] += len(expected)
        sent["bad"] += n - len(expected)

    run()
    print(f"{key}: {sent['ok'] + sent['bad']} payloads, {sent['bad']} refused and counted, {sent['ok']} taken")
    assert sent["ok"] + sent["bad"] >= PER_KEY, sent
    assert sent["ok"] > 0.05 * PER_KEY and sent["bad"] > 0.5 * PER_KEY, sent   # both kinds really exercised
    pub.close()
    box.undeclare()
    sub.undeclare()
