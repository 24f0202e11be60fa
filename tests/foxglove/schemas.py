"""Foxglove's well-known JSON Schemas as npm publishes them, for the tests of the derived ``viz/…`` channels.

The schemas come from ``@foxglove/schemas`` (a devDependency of ``services/audio_visual/web``, installed by
``npm ci`` there, which ``make web`` runs). The package ships no ``.json`` files: its ``jsonschema`` entry point
(``require("@foxglove/schemas/jsonschema")``, ``dist/jsonschema/index.js``) exports one object per schema, keyed
by the short name (``FrameTransform``, ``SceneUpdate``, ``Log``, …; ``Time`` is an alias of ``Timestamp``). So
``node`` is run once, prints all of them as JSON, and the result is cached for the session.

Without node or the package, :func:`foxglove_schema` raises :class:`FoxgloveSchemasUnavailable` with what to
install; :func:`require_foxglove_schemas` turns that into a skip with the reason, or a failure when ``CI`` is set
(as the page's browser tests do with Chromium).

:func:`validate` checks a message against its schema with the ``jsonschema`` package of the venv. That is
jsonschema 2.6 (wltp pins ``jsonschema<3``): Draft 4 only, which ignores ``const`` — the keyword Foxglove's enums
(``Log.level``, ``LinePrimitive.type``…) are made of — so ``const`` is added to its Draft 4 validator here, and a
schema using any other keyword the validator does not check is refused rather than half-validated.
"""

from __future__ import annotations

import copy
import functools
import importlib
import json
import math
import os
import shutil
import subprocess
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
WEB_DIR = ROOT / "services" / "audio_visual" / "web"
PACKAGE = "@foxglove/schemas"
PACKAGE_DIR = WEB_DIR / "node_modules" / "@foxglove" / "schemas"

_DUMP = (
    "const m = require(require.resolve('@foxglove/schemas/jsonschema', {paths: [process.argv[1]]}));"
    "process.stdout.write(JSON.stringify(m));"
)

# Keywords that only annotate (nothing to check); every other keyword of a schema must be one the validator knows.
_ANNOTATIONS = frozenset({"title", "description", "$comment", "$schema", "default", "examples", "contentEncoding"})


class FoxgloveSchemasUnavailable(RuntimeError):
    """``@foxglove/schemas`` cannot be loaded: node or the npm package is missing (the text says what to run)."""


class FoxgloveValidationError(ValueError):
    """A message that its Foxglove schema rejects; the text names the schema, the field path and the reason."""


def _locked_version() -> str | None:
    """The version of the package that ``package-lock.json`` pins (``npm ci`` installs exactly this)."""
    try:
        lock = json.loads((WEB_DIR / "package-lock.json").read_text())
    except (OSError, ValueError):
        return None
    entry = lock.get("packages", {}).get(f"node_modules/{PACKAGE}", {})
    version = entry.get("version")
    return version if isinstance(version, str) else None


def installed_version() -> str | None:
    """The version of ``@foxglove/schemas`` in ``node_modules``, ``None`` when it is not installed."""
    try:
        version = json.loads((PACKAGE_DIR / "package.json").read_text()).get("version")
    except (OSError, ValueError):
        return None
    return version if isinstance(version, str) else None


def unavailable_reason() -> str:
    """Why the schemas cannot be loaded here, or ``""`` when they can (does not run node)."""
    fix = f"npm ci in {WEB_DIR.relative_to(ROOT)} (make web)"
    installed = installed_version()
    if installed is None or not (PACKAGE_DIR / "jsonschema.js").is_file():
        return f"{PACKAGE} is not installed in {PACKAGE_DIR.parent.parent.relative_to(ROOT)}: {fix}"
    locked = _locked_version()
    if locked is not None and installed != locked:
        return f"{PACKAGE} {installed} is installed but package-lock.json pins {locked}: {fix}"
    if shutil.which("node") is None:
        return "node is missing (apt-get install nodejs npm)"
    return ""


@functools.cache
def _all_schemas() -> dict[str, dict[str, Any]]:
    reason = unavailable_reason()
    if reason:
        raise FoxgloveSchemasUnavailable(reason)
    node = shutil.which("node")
    assert node is not None
    try:
        out = subprocess.run([node, "-e", _DUMP, str(WEB_DIR)], cwd=WEB_DIR, capture_output=True, text=True,
                             timeout=60, check=True).stdout
    except subprocess.CalledProcessError as exc:
        raise FoxgloveSchemasUnavailable(f"node could not load {PACKAGE}/jsonschema: {exc.stderr.strip()}") from None
    except subprocess.TimeoutExpired:
        raise FoxgloveSchemasUnavailable(f"node did not print {PACKAGE}/jsonschema within 60 s") from None
    schemas = json.loads(out)
    if not isinstance(schemas, dict) or not schemas:
        raise FoxgloveSchemasUnavailable(f"{PACKAGE}/jsonschema exported no schemas")
    return {str(name): schema for name, schema in schemas.items() if isinstance(schema, dict)}


def schema_names() -> list[str]:
    """Every schema name the installed package exports (``FrameTransform``, ``Log``, …)."""
    return sorted(_all_schemas())


def foxglove_schema(name: str) -> dict[str, Any]:
    """The published JSON Schema of ``foxglove.<name>`` (``"FrameTransform"``; ``"foxglove.FrameTransform"`` works
    too), a fresh copy. :class:`FoxgloveSchemasUnavailable` without node or the package, ``KeyError`` naming the
    known schemas for a name the package does not export."""
    short = name.removeprefix("foxglove.")
    schemas = _all_schemas()
    if short not in schemas:
        raise KeyError(f"{PACKAGE} {installed_version()} has no schema {name!r}; it has {', '.join(sorted(schemas))}")
    return copy.deepcopy(schemas[short])


def require_foxglove_schemas() -> None:
    """Skip the calling test (or module, at module level) with the reason when the schemas cannot be loaded;
    raise instead when ``CI`` is set, where a missing ``npm ci`` must fail the run."""
    import pytest

    reason = unavailable_reason()
    if not reason:
        return
    if os.environ.get("CI"):
        raise RuntimeError(f"the Foxglove schema tests cannot run in CI: {reason}")
    pytest.skip(reason, allow_module_level=True)


# --- validation ---------------------------------------------------------------------------------------------------


def _const(validator: Any, const: Any, instance: Any, schema: Any) -> Iterator[Any]:
    """The Draft 6 ``const`` keyword for jsonschema's Draft 4 validator: equal as JSON values (``1`` is not
    ``true``, ``1`` is ``1.0``)."""
    if not _json_equal(instance, const):
        yield _jsonschema().ValidationError(f"{instance!r} is not {const!r}")


def _json_equal(a: Any, b: Any) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_json_equal(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_json_equal(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def _jsonschema() -> Any:
    # The venv's jsonschema (2.6, through wltp) has neither inline types nor stubs: used as a dynamic module.
    return importlib.import_module("jsonschema")


@functools.cache
def _validator_class() -> Any:
    js = _jsonschema()
    base = js.Draft4Validator
    if "const" in base.VALIDATORS:
        return base
    return js.validators.extend(base, {"const": _const})


def _keywords(node: Any, inside_properties: bool = False) -> Iterator[str]:
    if isinstance(node, list):
        for item in node:
            yield from _keywords(item)
    elif isinstance(node, dict):
        for key, value in node.items():
            if not inside_properties:
                yield key
            yield from _keywords(value, inside_properties=key in ("properties", "patternProperties"))


@functools.cache
def _validator(name: str) -> Any:
    schema = foxglove_schema(name)
    cls = _validator_class()
    unchecked = sorted(set(_keywords(schema)) - set(cls.VALIDATORS) - _ANNOTATIONS)
    if unchecked:
        raise RuntimeError(f"foxglove.{name} uses {', '.join(unchecked)}, which jsonschema "
                           f"{_jsonschema().__version__} does not check: a newer jsonschema is needed")
    cls.check_schema(schema)
    return cls(schema)


def _finite(value: Any, where: str) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise FoxgloveValidationError(f"{where}: {value!r} is not a JSON number")
    if isinstance(value, Mapping):
        for k, v in value.items():
            _finite(v, f"{where}.{k}")
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _finite(v, f"{where}[{i}]")


def validate(name: str, message: Mapping[str, Any]) -> None:
    """Raise :class:`FoxgloveValidationError` unless ``message`` (the JSON object as a dict) is a valid
    ``foxglove.<name>``. NaN and infinities are refused too: JSON has no such numbers."""
    short = name.removeprefix("foxglove.")
    _finite(message, short)
    errors = sorted(_validator(short).iter_errors(message), key=lambda e: list(e.absolute_path))
    if errors:
        lines = [f"{'.'.join(str(p) for p in e.absolute_path) or '<root>'}: {e.message}" for e in errors[:10]]
        more = f" (and {len(errors) - 10} more)" if len(errors) > 10 else ""
        raise FoxgloveValidationError(f"invalid foxglove.{short}: " + "; ".join(lines) + more)
