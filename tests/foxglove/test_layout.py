"""config/foxglove/layout.json: a layout Foxglove and Lichtblick import ("Import layout…"), whose panels all exist
in its tree and whose every message path names a topic minisim records (or one of the derived ``viz/…`` channels)
and fields its message type has.

The layout format is Lichtblick's ``LayoutData`` (``configById``, ``globalVariables``, ``userNodes``,
``playbackConfig``, ``layout``: a react-mosaic tree of panel ids ``<Type>!<id>``), checked on import by
``validateLayoutData`` in ``packages/suite-base/src/util/layout.ts``; the panel types are those of
``packages/suite-base/src/panels/index.ts`` (lichtblick-suite/lichtblick at 66adecb9).
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from services.common import foxglove as fx
from services.common.keys import WORLD_ROAD, WORLD_TRAFFIC, CabinKeys, message_type_name
from services.common.messages import MESSAGE_TYPES, Message
from services.drives.objects import AXES
from tests.foxglove.message_path import (
    MessagePath,
    MessagePathError,
    Record,
    Resolved,
    json_schema_shape,
    parse,
    resolve,
    struct_shape,
)
from tests.foxglove.schemas import foxglove_schema, require_foxglove_schemas

ROOT = Path(__file__).resolve().parents[2]
LAYOUT = ROOT / "config" / "foxglove" / "layout.json"

CABIN = "cab0"
KEYS = CabinKeys(CABIN)

DERIVED: dict[str, str] = {
    fx.tf_topic(CABIN): "FrameTransform",
    fx.SCENE_TOPIC: "SceneUpdate",
    fx.LOG_TOPIC: "Log",
}
"""The channels derived from the bus for the viewers: topic → Foxglove schema (``foxglove.<name>``)."""

TF_FRAMES = (fx.WORLD_FRAME, *fx.frames(CABIN))
"""The frames of ``viz/cab0/tf``, root first."""

FILTER_DOMAINS = {
    ("AxisState", "name"): frozenset(AXES),
    ("EgoHeadway", "cabin"): frozenset({CABIN}),
}
"""What a filter can meaningfully compare these fields with: a misspelled axis name would plot nothing."""

PANEL_TYPES = frozenset({
    "3D", "DiagnosticStatusPanel", "DiagnosticSummary", "Image", "Indicator", "Gauge", "Teleop", "map", "Parameters",
    "Plot", "PieChart", "Publish", "CallService", "RawMessages", "RawMessagesVirtual", "RosOut", "StateTransitions",
    "Table", "TopicGraph", "SourceInfo", "GlobalVariableSliderPanel", "NodePlayground", "Tab", "PlaybackPerformance",
})
"""Lichtblick's built-in panel types (the part of a panel id before ``!``)."""

VS, PS, SS, DS = KEYS.vehicle_state, KEYS.platform_setpoint, KEYS.seat_setpoint, KEYS.drives_state

REQUIRED_PLOTS: dict[str, list[str]] = {
    "longitudinal specific force vs platform acceleration": [
        f"{VS}.head_specific_force[0]", f"{VS}.ax", f"{PS}.acceleration",
    ],
    "rail position: setpoint vs actual": [
        f"{PS}.position", f"{DS}.axes[:]{{name=='rail'}}.position", f"{DS}.axes[:]{{name=='rail'}}.raw_position",
    ],
    "seat angle: setpoint vs actual": [f"{SS}.angle", f"{DS}.axes[:]{{name=='seat'}}.position"],
    "speed and gap": [
        f"{VS}.speed", f"{WORLD_TRAFFIC}.egos[:]{{cabin=='{CABIN}'}}.gap",
        f"{WORLD_TRAFFIC}.egos[:]{{cabin=='{CABIN}'}}.time_headway",
    ],
}
"""Each group must be plotted together in one Plot panel (compared parsed: quoting style does not matter)."""


def load_layout() -> dict[str, Any]:
    data = json.loads(LAYOUT.read_text())
    assert isinstance(data, dict)
    return data


def recorded_topics() -> dict[str, type[Message]]:
    """Topic → message type of every channel the recorder writes for cabin ``CABIN`` and the world: the keys of
    ``CabinKeys``' properties (the wildcard ones excluded) and the world keys, typed by ``message_type_name``."""
    keys = [getattr(KEYS, name) for name, attr in vars(CabinKeys).items() if isinstance(attr, property)]
    out: dict[str, type[Message]] = {}
    for key in [*keys, WORLD_TRAFFIC, WORLD_ROAD]:
        type_name = message_type_name(key)
        if type_name is not None and "*" not in key:
            out[key] = MESSAGE_TYPES[type_name]
    return out


def panel_type(panel_id: str) -> str:
    return panel_id.split("!", 1)[0]


def tree_leaves(node: Any, configs: dict[str, Any], where: str = "layout") -> Iterator[str]:
    """Panel ids of a mosaic tree (and of the tabs of any Tab panel in it); AssertionError on a malformed node."""
    if isinstance(node, str):
        yield node
        if panel_type(node) == "Tab":
            for i, tab in enumerate(configs.get(node, {}).get("tabs", [])):
                if tab.get("layout") is not None:
                    yield from tree_leaves(tab["layout"], configs, f"{node}.tabs[{i}]")
        return
    assert isinstance(node, dict), f"{where}: a node is a panel id or a split, not {node!r}"
    assert node.get("direction") in ("row", "column"), f"{where}: direction {node.get('direction')!r}"
    split = node.get("splitPercentage", 50)
    assert isinstance(split, int | float) and 0 < split < 100, f"{where}: splitPercentage {split!r}"
    for side in ("first", "second"):
        assert side in node, f"{where}: no {side!r}"
        yield from tree_leaves(node[side], configs, f"{where}.{side}")


# --- the message paths of a layout ----------------------------------------------------------------------------------

LEAF_KINDS: dict[str, set[str] | None] = {
    "plot": {"float", "integer", "bool"},          # booleans plot as 0/1 (getChartValue, Plot/utils/datum.ts)
    "state": {"integer", "bool", "string"},        # TRANSITIONABLE_ROS_TYPES of StateTransitions/constants.ts
    "raw": None,                                    # anything, whole messages included
    "topic": None,                                  # a topic alone (3D topics, the log panel)
}


def layout_paths(layout: dict[str, Any]) -> Iterator[tuple[str, str, str]]:
    """(panel id, role, message path) of every path the panels name. A panel type that names topics but is not
    known here is an error, so that no path escapes the checks."""
    for panel_id, config in layout["configById"].items():
        kind = panel_type(panel_id)
        if kind == "Plot":
            for series in config.get("paths", []):
                if not _is_reference_line(series["value"]):
                    yield panel_id, "plot", series["value"]
            if config.get("xAxisVal") in ("custom", "currentCustom") and config.get("xAxisPath"):
                yield panel_id, "plot", config["xAxisPath"]["value"]
        elif kind == "StateTransitions":
            for series in config.get("paths", []):
                yield panel_id, "state", series["value"]
        elif kind in ("RawMessages", "RawMessagesVirtual"):
            yield panel_id, "raw", config["topicPath"]
            if config.get("diffEnabled") and config.get("diffMethod") == "custom":
                yield panel_id, "raw", config["diffTopicPath"]
        elif kind == "RosOut":
            yield panel_id, "topic", config["topicToRender"]
        elif kind == "3D":
            for topic in config.get("topics", {}):
                yield panel_id, "topic", topic
        elif kind != "Tab":
            raise AssertionError(f"{panel_id}: this test does not know where a {kind} panel names topics")


def _is_reference_line(value: str) -> bool:
    """Plot's ``isReferenceLinePlotPathType``: a number is a horizontal line, not a path."""
    try:
        float(value)
    except ValueError:
        return False
    return True


def topic_shape(topic: str) -> Record:
    """The shape of a topic's messages: the minisim Struct of a recorded key, or the Foxglove schema of a derived
    channel (which needs node and ``@foxglove/schemas``: skipped locally, a failure in CI)."""
    recorded = recorded_topics()
    if topic in recorded:
        return struct_shape(recorded[topic])
    if topic in DERIVED:
        require_foxglove_schemas()
        shape = json_schema_shape(foxglove_schema(DERIVED[topic]))
        assert isinstance(shape, Record)
        return shape
    raise MessagePathError(f"{topic!r} is neither a key the recorder writes nor one of {', '.join(sorted(DERIVED))}")


def check_path(role: str, text: str) -> Resolved | None:
    """Parse and resolve one path of the given role; :class:`MessagePathError` on the first problem."""
    path = parse(text)
    if role == "topic":
        if path.parts:
            raise MessagePathError(f"{text!r}: a topic is expected here, not a message path")
        if path.topic not in recorded_topics() and path.topic not in DERIVED:
            raise MessagePathError(f"{path.topic!r} is neither a key the recorder writes "
                                   f"nor one of {', '.join(sorted(DERIVED))}")
        return None
    if not path.parts and path.topic in DERIVED:
        return None      # a whole derived message: no need to load its schema
    resolved = resolve(path, topic_shape(path.topic), FILTER_DOMAINS)
    allowed = LEAF_KINDS[role]
    if allowed is not None and resolved.kind not in allowed:
        raise MessagePathError(f"{text!r} ends on a {resolved.kind}, a {role} panel needs one of "
                               f"{', '.join(sorted(allowed))}")
    return resolved


def layout_errors(layout: dict[str, Any]) -> list[str]:
    """Every problem of the layout's message paths, one line each (empty: all good)."""
    errors: list[str] = []
    for panel_id, role, text in layout_paths(layout):
        try:
            check_path(role, text)
        except MessagePathError as exc:
            errors.append(f"{panel_id}: {exc}")
    return errors


def _parsed(paths: list[str]) -> list[MessagePath]:
    return [parse(p) for p in paths]


def _configs_of(layout: dict[str, Any], kind: str) -> list[dict[str, Any]]:
    return [c for pid, c in layout["configById"].items() if panel_type(pid) == kind]


def structure_errors(layout: dict[str, Any]) -> list[str]:
    """Problems of the panel tree: a malformed split, a panel id twice, an id that is not ``<PanelType>!<id>``, a
    panel without config, a config of no panel."""
    configs = layout["configById"]
    try:
        leaves = list(tree_leaves(layout["layout"], configs))
    except AssertionError as exc:
        return [str(exc)]
    errors = [f"{p} appears twice in the tree" for p in sorted({p for p in leaves if leaves.count(p) > 1})]
    for panel_id in leaves:
        kind, _, suffix = panel_id.partition("!")
        if kind not in PANEL_TYPES or not suffix:
            errors.append(f"{panel_id!r} is not <PanelType>!<id> of a known panel type")
        if not isinstance(configs.get(panel_id), dict):
            errors.append(f"{panel_id} is in the tree but has no config")
    errors += [f"{p} has a config but is not in the tree" for p in sorted(set(configs) - set(leaves))]
    return errors


def missing_panels(layout: dict[str, Any]) -> list[str]:
    """The required panels the layout lacks, one line each."""
    missing: list[str] = []
    if not any(
        c.get("followTf") == f"{CABIN}/ego"
        and all(c.get("topics", {}).get(t, {}).get("visible") for t in ("viz/world/scene", f"viz/{CABIN}/tf"))
        for c in _configs_of(layout, "3D")
    ):
        missing.append(f"a 3D panel following {CABIN}/ego with viz/world/scene and viz/{CABIN}/tf visible")
    plots = [_parsed([p["value"] for p in c.get("paths", []) if p.get("enabled", True)])
             for c in _configs_of(layout, "Plot")]
    for what, required in REQUIRED_PLOTS.items():
        if not any(all(p in plot for p in _parsed(required)) for plot in plots):
            missing.append(f"a Plot panel of {what}: {', '.join(required)}")
    states = [_parsed([p["value"] for p in c.get("paths", [])]) for c in _configs_of(layout, "StateTransitions")]
    if not any(parse(f"{DS}.mode") in s for s in states):
        missing.append(f"a State Transitions panel of {DS}.mode")
    if not any(c.get("topicToRender") == "viz/log" for c in _configs_of(layout, "RosOut")):
        missing.append("a Log panel on viz/log")
    if not any(c.get("topicPath") == DS for c in _configs_of(layout, "RawMessages")):
        missing.append(f"a Raw Messages panel on {DS}")
    return missing


# --- tests ------------------------------------------------------------------------------------------------------------


def test_the_recorded_topics_are_the_keys_of_the_bus() -> None:
    topics = recorded_topics()
    assert topics[KEYS.vehicle_state].__name__ == "VehicleState"
    assert topics[KEYS.drives_state].__name__ == "DrivesState"
    assert topics[WORLD_TRAFFIC].__name__ == "WorldTraffic"
    assert not any("*" in t for t in topics)
    assert not set(topics) & set(DERIVED)


def test_it_is_a_layout_the_viewers_import() -> None:
    layout = load_layout()
    # validateLayoutData (Lichtblick's import): objects configById / globalVariables / userNodes, a numeric
    # playbackConfig.speed, a layout tree that is a panel id or an object.
    for key in ("configById", "globalVariables", "userNodes"):
        assert isinstance(layout.get(key), dict), key
    assert isinstance(layout["playbackConfig"].get("speed"), int | float)
    assert isinstance(layout["layout"], dict | str)
    assert "version" not in layout or isinstance(layout["version"], int | float)


def test_every_panel_of_the_tree_has_a_config_and_every_config_a_panel() -> None:
    assert structure_errors(load_layout()) == []


def test_the_required_panels_are_there() -> None:
    assert missing_panels(load_layout()) == []


def test_the_3d_panel_names_the_frames_of_the_tf() -> None:
    for config in _configs_of(load_layout(), "3D"):
        assert config.get("followTf") in TF_FRAMES
        assert config.get("followMode") in ("follow-pose", "follow-position", "follow-none")
        for key in config.get("transforms", {}):
            assert key.startswith("frame:") and key.removeprefix("frame:") in TF_FRAMES, key
        for layer in config.get("layers", {}).values():
            assert layer.get("frameId") is None or layer["frameId"] in TF_FRAMES, layer


def test_every_message_path_names_a_recorded_topic_and_real_fields() -> None:
    layout = load_layout()
    paths = list(layout_paths(layout))
    assert len(paths) >= 14          # the four plots, the state transitions, the log, the raw messages, the 3D
    assert layout_errors(layout) == []


# --- the checks can fail --------------------------------------------------------------------------------------------


def _mutated(old: str, new: str) -> dict[str, Any]:
    text = LAYOUT.read_text()
    assert old in text, old
    data = json.loads(text.replace(old, new, 1))
    assert isinstance(data, dict)
    return data


@pytest.mark.parametrize(("old", "new", "error"), [
    ("state.head_specific_force[0]", "state.head_specfic_force[0]", "VehicleState has no field 'head_specfic_force'"),
    ("{name=='rail'}.position", "{name=='rial'}.position", "name is never 'rial'"),
    ("{name=='rail'}.position", "{nmae=='rail'}.position", "filter field 'nmae'"),
    ("axes[:]{name=='rail'}.raw_position", "axes{name=='rail'}.raw_position", "slice the list first"),
    ("{name=='seat'}.position", "{name=='seat'}", "ends on a record"),
    ("{cabin=='cab0'}.gap", "{cabin=='cab1'}.gap", "cabin is never 'cab1'"),
    ("egos[:]{cabin=='cab0'}.time_headway", "egos.time_headway", "index or slice it first"),
    ("state.ax\"", "state.ax[0]\"", "not a list"),
    ("drives/state.mode", "drives/state.modes", "DrivesState has no field 'modes'"),
    ("drives/state.mode", "drives/state.axes", "ends on a list"),
    ("\"minisim/cab0/seat/setpoint.angle", "\"minisim/cab0/seat/setpoints.angle", "neither a key the recorder writes"),
    ("\"topicToRender\": \"viz/log\"", "\"topicToRender\": \"viz/logs\"", "'viz/logs' is neither"),
    ("\"viz/world/scene\": {", "\"viz/world/scenes\": {", "'viz/world/scenes' is neither"),
    ("\"topicPath\": \"minisim/cab0/drives/state\"", "\"topicPath\": \"minisim/cab0/drives/state.axes[0].nmae\"",
     "AxisState has no field 'nmae'"),
    ("state.head_specific_force[0]", "state.head_specific_force[0", "expected ':'"),
])
def test_a_wrong_path_is_reported(old: str, new: str, error: str) -> None:
    errors = layout_errors(_mutated(old, new))
    assert len(errors) == 1 and error in errors[0], errors


def test_a_broken_tree_is_reported() -> None:
    layout = load_layout()
    broken = copy.deepcopy(layout)
    del broken["configById"]["Plot!rail"]
    assert structure_errors(broken) == ["Plot!rail is in the tree but has no config"]
    broken = copy.deepcopy(layout)
    broken["configById"]["Plot!spare"] = {}
    assert structure_errors(broken) == ["Plot!spare has a config but is not in the tree"]
    broken = copy.deepcopy(layout)
    broken["layout"]["second"]["first"] = "Plots!rail"
    broken["configById"]["Plots!rail"] = broken["configById"].pop("Plot!longitudinal")
    assert structure_errors(broken) == ["'Plots!rail' is not <PanelType>!<id> of a known panel type"]
    broken = copy.deepcopy(layout)
    broken["layout"]["direction"] = "diagonal"
    assert len(structure_errors(broken)) == 1 and "direction" in structure_errors(broken)[0]
    with pytest.raises(AssertionError, match="does not know"):
        list(layout_paths({"configById": {"Gauge!x": {"path": f"{VS}.speed"}}}))


def test_a_missing_panel_is_reported() -> None:
    layout = load_layout()
    broken = copy.deepcopy(layout)
    broken["configById"]["Plot!seat"]["paths"].pop()
    assert missing_panels(broken) == [f"a Plot panel of seat angle: setpoint vs actual: {SS}.angle, "
                                      f"{DS}.axes[:]{{name=='seat'}}.position"]
    broken = copy.deepcopy(layout)
    broken["configById"]["3D!scene"]["followTf"] = "world"
    broken["configById"]["RosOut!log"]["topicToRender"] = "minisim/cab0/vehicle/state"
    assert len(missing_panels(broken)) == 2


def test_paths_on_the_derived_channels_resolve_on_the_foxglove_schemas() -> None:
    assert check_path("state", "viz/log.level") is not None
    assert check_path("plot", f"viz/{CABIN}/tf.translation.x") is not None
    assert check_path("plot", "viz/world/scene.entities[:]{frame_id=='world'}.cubes[:].size.x") is not None
    with pytest.raises(MessagePathError, match="no field 'levle'"):
        check_path("state", "viz/log.levle")
    with pytest.raises(MessagePathError, match="no field 'cube'"):
        check_path("plot", "viz/world/scene.entities[:].cube[:].size.x")
