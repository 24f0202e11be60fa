"""The compose deployment, checked statically (no Docker engine on these machines)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import json5
import pytest
import yaml

from services.launcher.registry import SERVICES
from tests.conftest import ROOT, child_env

DOCKER = ROOT / "docker"


def compose() -> dict[str, Any]:
    doc = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    assert isinstance(doc, dict)
    return doc


def service_commands() -> list[tuple[str, list[str]]]:
    return [(name, svc["command"]) for name, svc in compose()["services"].items() if name != "zenoh"]


def help_argv(command: list[str]) -> list[str]:
    """The command's program (and sub-command for the umbrella ``minisim``) followed by --help."""
    return [command[0], command[1], "--help"] if command[0] == "minisim" else [command[0], "--help"]


def test_router_is_the_eclipse_zenoh_image_with_multicast_off() -> None:
    router = compose()["services"]["zenoh"]
    assert router["image"].startswith("eclipse/zenoh:")
    mount = next(v for v in router["volumes"] if "zenoh-router.json5" in v)
    host, container, *_ = mount.split(":")
    assert (DOCKER / host).resolve() == DOCKER / "zenoh-router.json5"
    assert router["command"] == ["--config", container]
    cfg = json5.loads((DOCKER / "zenoh-router.json5").read_text())
    assert cfg["mode"] == "router"
    assert cfg["scouting"]["multicast"]["enabled"] is False
    assert cfg["scouting"]["gossip"]["enabled"] is True
    assert "tcp/0.0.0.0:7447" in cfg["listen"]["endpoints"]
    # published on this machine's loopback only: an open tcp router on the lab network lets anyone move the platform
    assert router["ports"] == ["127.0.0.1:7447:7447"]


@pytest.mark.parametrize(("name", "command"), service_commands())
def test_every_service_connects_to_the_router_by_explicit_endpoint(name: str, command: list[str]) -> None:
    svc = compose()["services"][name]
    assert "zenoh" in svc["depends_on"]
    i = command.index("--connect")
    assert command[i + 1] == "tcp/zenoh:7447"
    assert svc["build"]["dockerfile"] == "docker/Dockerfile"


@pytest.mark.parametrize(("name", "command"), service_commands())
def test_every_service_command_is_an_installed_console_script(name: str, command: list[str]) -> None:
    exe = shutil.which(command[0], path=str(Path(sys.executable).parent))
    assert exe is not None, f"{name}: {command[0]} is not an installed console script"
    res = subprocess.run([exe, *help_argv(command)[1:]], capture_output=True, text=True, timeout=60,
                         env=child_env())
    assert res.returncode == 0, f"{name}: {' '.join(help_argv(command))} failed: {res.stderr}"
    assert "--connect" in res.stdout


def test_every_existing_service_has_a_container() -> None:
    """A service that exists (minisim up starts it) must also be deployable with compose."""
    scripts = {c[0] for _, c in service_commands()}
    missing = [s.script for s in SERVICES if s.exists() and s.script not in scripts]
    assert missing == []
    assert any(c[:2] == ["minisim", "record"] for _, c in service_commands())


def test_dockerfile_installs_the_project() -> None:
    text = (DOCKER / "Dockerfile").read_text()
    assert "pip install ." in text
    for path in ("pyproject.toml", "services", "config"):
        assert path in text
    assert (ROOT / "services").is_dir() and (ROOT / "config").is_dir()
