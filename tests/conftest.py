"""Shared fixtures: free loopback ports and pairs of Zenoh sessions on 127.0.0.1 with scouting off."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from services.common.bus import BusOptions, Node

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def listen_opts(port: int) -> BusOptions:
    """Options of a peer that listens on a fixed loopback port and connects to nothing."""
    return BusOptions(listen=(f"tcp/127.0.0.1:{port}",), connect=())


@pytest.fixture
def connect_opts(port: int) -> BusOptions:
    """Options of a peer that connects to the ``listen_opts`` peer."""
    return BusOptions(connect=(f"tcp/127.0.0.1:{port}",), listen=("tcp/127.0.0.1:0",))


def minisim_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.launcher", *args]


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("RUST_LOG", "error")
    return env


class Proc:
    """A child process that is always ended (by its own pid) when the test finishes."""

    def __init__(self, argv: list[str], **kw: object) -> None:
        self.p = subprocess.Popen(argv, env=child_env(), cwd=ROOT, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, **kw)  # type: ignore[call-overload]

    def end(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(10)


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in started:
        p.end()


def collect(node: Node, key: str, cls: type[Any], n: int) -> tuple[list[Any], threading.Event]:
    """Subscribe ``node`` to ``key``: the messages received, and an event set once ``n`` have arrived."""
    got: list[Any] = []
    done = threading.Event()

    def on_msg(m: Any) -> None:
        got.append(m)
        if len(got) >= n:
            done.set()

    node.subscriber(key, cls, on_msg)
    return got, done
