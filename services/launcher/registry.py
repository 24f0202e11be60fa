"""The services ``minisim up`` knows, in start order. Each issue that builds a service makes it exist.

A service *exists* when its module can be run with ``python -m`` (its ``__main__`` is importable). ``up``
starts the ones that exist and names the ones that do not, so a partial install never pretends.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ServiceSpec:
    name: str
    """Liveliness / status name (``minisim/<cabin>/alive/<name>``)."""
    module: str
    """Run as ``python -m <module>``."""
    script: str
    """Console script of the same CLI."""
    purpose: str

    def exists(self) -> bool:
        try:
            spec = importlib.util.find_spec(self.module)
            if spec is None:
                return False
            if spec.submodule_search_locations is not None:  # a package: needs __main__
                return importlib.util.find_spec(f"{self.module}.__main__") is not None
            return True
        except (ImportError, ValueError):
            return False


SERVICES: tuple[ServiceSpec, ...] = (
    ServiceSpec("drives", "services.drives", "minisim-drives", "CiA 402 drive emulator"),
    ServiceSpec("gateway_can", "services.gateway_can", "minisim-gateway-can", "CANopen master + safety envelope"),
    ServiceSpec("traffic", "services.traffic", "minisim-traffic", "SUMO traffic world"),
    ServiceSpec("vehicle", "services.vehicle", "minisim-vehicle", "vehicle dynamics, 1 kHz steps, the master clock"),
    ServiceSpec("driver", "services.driver", "minisim-driver", "automatic driver model"),
    ServiceSpec("cueing", "services.cueing", "minisim-cueing", "motion cueing (rail)"),
    ServiceSpec("seat", "services.seat", "minisim-seat", "seat tilt cueing"),
    ServiceSpec("haptics", "services.haptics", "minisim-haptics", "force-feedback steering wheel"),
    ServiceSpec("audio_visual", "services.audio_visual", "minisim-av", "web page: 3D view, dashboard, sound"),
)

RECORDER = ServiceSpec("recorder", "services.launcher.record", "minisim record", "MCAP recorder")


def by_name(name: str) -> ServiceSpec | None:
    return next((s for s in SERVICES if s.name == name), None)
