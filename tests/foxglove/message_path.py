"""Foxglove / Lichtblick message paths: a parser of the subset minisim's layouts use, and a resolver that checks a
path against the fields of a message type.

The syntax follows Lichtblick's grammar (``packages/message-path/src/grammar.ne`` in lichtblick-suite/lichtblick,
read at 66adecb9; Foxglove's app shares its origin and documents the same syntax in "Message path syntax"):

* the topic comes first: a run of ``[A-Za-z0-9_/-]`` — a leading ``/`` is *not* required
  (``minisim/cab0/vehicle/state`` is a topic as it stands) — or a double-quoted string with ``\\"`` and ``\\\\``
  escapes for any other name (``quoteTopicNameIfNeeded`` in ``parseMessagePath.ts`` quotes exactly those);
* then elements: ``.name`` (an id ``[A-Za-z0-9_-]+`` or a double-quoted string), optionally followed by one slice
  ``[i]`` / ``[a:b]`` / ``[:]`` (integers, may be negative); and filters ``{a.b==value}`` with ``== != >= <= > <``
  and a value that is an integer, a ``'…'`` or ``"…"`` string (no escapes) or ``true`` / ``false``;
* a filter tests the value it follows: after ``[:]`` each element (``.axes[:]{name=='rail'}.position``), after
  the topic the whole message (``simpleGetMessagePathDataItems.ts`` in ``packages/suite-base``).

Not supported here (the layouts do not use them): ``$variables`` and ``.@modifiers``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import msgspec

# --- syntax -------------------------------------------------------------------------------------------------------


class MessagePathError(ValueError):
    """A path that does not parse, or that names something the message type does not have."""


@dataclass(frozen=True)
class Name:
    name: str


@dataclass(frozen=True)
class Slice:
    start: int
    end: int | None  # None: to the end (``[:]``, ``[2:]``)

    @property
    def single(self) -> bool:
        return self.end == self.start

    def __str__(self) -> str:
        if self.single:
            return f"[{self.start}]"
        return f"[{self.start or ''}:{'' if self.end is None else self.end}]"


@dataclass(frozen=True)
class Filter:
    path: tuple[str, ...]
    op: str
    value: int | str | bool


Part = Name | Slice | Filter


@dataclass(frozen=True)
class MessagePath:
    topic: str
    parts: tuple[Part, ...]


_TOPIC = re.compile(r"[A-Za-z0-9_/-]+")
_ID = re.compile(r"[A-Za-z0-9_-]+")
_INT = re.compile(r"-?[0-9]+")
_OPS = ("==", "!=", ">=", "<=", ">", "<")


class _Reader:
    def __init__(self, text: str) -> None:
        self.text = text
        self.pos = 0

    def fail(self, what: str) -> MessagePathError:
        return MessagePathError(f"{self.text!r}: {what} at column {self.pos + 1}")

    def peek(self, s: str) -> bool:
        return self.text.startswith(s, self.pos)

    def take(self, s: str) -> bool:
        if self.peek(s):
            self.pos += len(s)
            return True
        return False

    def expect(self, s: str) -> None:
        if not self.take(s):
            raise self.fail(f"expected {s!r}")

    def match(self, pattern: re.Pattern[str]) -> str | None:
        m = pattern.match(self.text, self.pos)
        if m is None:
            return None
        self.pos = m.end()
        return m.group()

    def quoted_name(self) -> str:
        """``"…"`` with ``\\"`` and ``\\\\`` escapes (grammar.ne ``quotedString``)."""
        self.expect('"')
        out: list[str] = []
        while self.pos < len(self.text):
            c = self.text[self.pos]
            if c == '"':
                self.pos += 1
                return "".join(out)
            if c == "\\":
                nxt = self.text[self.pos + 1: self.pos + 2]
                if nxt not in ('"', "\\"):
                    raise self.fail("only \\\" and \\\\ may be escaped")
                out.append(nxt)
                self.pos += 2
                continue
            out.append(c)
            self.pos += 1
        raise self.fail("unterminated quoted name")

    def name(self) -> str:
        if self.peek('"'):
            return self.quoted_name()
        ident = self.match(_ID)
        if ident is None:
            raise self.fail("expected a field name")
        return ident

    def integer(self) -> int | None:
        if self.peek("$"):
            raise self.fail("variables ($name) are not supported by this checker")
        s = self.match(_INT)
        return None if s is None else int(s)

    def slice(self) -> Slice:
        self.expect("[")
        start = self.integer()
        if self.take("]"):
            if start is None:
                raise self.fail("expected an index")
            return Slice(start, start)
        self.expect(":")
        end = self.integer()
        self.expect("]")
        return Slice(0 if start is None else start, end)

    def value(self) -> int | str | bool:
        for quote in ("'", '"'):
            if self.take(quote):
                end = self.text.find(quote, self.pos)
                if end < 0:
                    raise self.fail("unterminated string")
                s = self.text[self.pos: end]
                self.pos = end + 1
                return s
        if self.take("true"):
            return True
        if self.take("false"):
            return False
        n = self.integer()
        if n is None:
            raise self.fail("expected an integer, a quoted string, true or false")
        return n

    def filter(self) -> Filter:
        self.expect("{")
        path: list[str] = []
        while not path or self.take("."):
            ident = self.match(_ID)
            if ident is None:
                raise self.fail("expected a field name in the filter")
            path.append(ident)
        op = next((o for o in _OPS if self.take(o)), None)
        if op is None:
            raise self.fail("expected a comparison (== != >= <= > <)")
        value = self.value()
        self.expect("}")
        return Filter(tuple(path), op, value)


def parse(text: str) -> MessagePath:
    """Parse ``topic.field[i]{f==v}.…``; :class:`MessagePathError` says where it stops making sense."""
    r = _Reader(text)
    topic = r.quoted_name() if r.peek('"') else r.match(_TOPIC)
    if not topic:
        raise r.fail("expected a topic name")
    parts: list[Part] = []
    while r.pos < len(text):
        if r.peek(".@"):
            raise r.fail("modifiers (.@name) are not supported by this checker")
        if r.take("."):
            parts.append(Name(r.name()))
            if r.peek("["):
                parts.append(r.slice())
        elif r.peek("{"):
            parts.append(r.filter())
        else:
            raise r.fail("expected '.field' or '{filter}'")
    return MessagePath(topic, tuple(parts))


# --- shapes: what a path can walk -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Leaf:
    """A primitive: ``kind`` is 'float', 'integer', 'bool', 'string' or 'other' (a dict, a union…)."""

    kind: str
    values: frozenset[Any] | None = None  # the only values it can take (an enum), when known


@dataclass(frozen=True)
class ListOf:
    item: Shape


@dataclass(frozen=True)
class Record:
    name: str
    fields: Mapping[str, Shape] = field(default_factory=dict)
    optional: frozenset[str] = frozenset()  # fields that may be absent from a message


Shape = Leaf | ListOf | Record


def _leaf_kind(info: msgspec.inspect.Type) -> str | None:
    if isinstance(info, msgspec.inspect.BoolType):
        return "bool"
    if isinstance(info, msgspec.inspect.IntType):
        return "integer"
    if isinstance(info, msgspec.inspect.FloatType):
        return "float"
    if isinstance(info, msgspec.inspect.StrType):
        return "string"
    return None


def _from_msgspec(info: msgspec.inspect.Type) -> tuple[Shape, bool]:
    """(shape, may be None) of a msgspec type."""
    if isinstance(info, msgspec.inspect.UnionType):
        others = [t for t in info.types if not isinstance(t, msgspec.inspect.NoneType)]
        if len(others) == 1:
            return _from_msgspec(others[0])[0], True
        return Leaf("other"), False
    kind = _leaf_kind(info)
    if kind is not None:
        return Leaf(kind), False
    if isinstance(info, msgspec.inspect.LiteralType):
        values = frozenset(info.values)
        kinds = {"string" if isinstance(v, str) else "bool" if isinstance(v, bool) else "integer" for v in values}
        return Leaf(kinds.pop() if len(kinds) == 1 else "other", values), False
    if isinstance(info, msgspec.inspect.ListType | msgspec.inspect.VarTupleType | msgspec.inspect.SetType):
        return ListOf(_from_msgspec(info.item_type)[0]), False
    if isinstance(info, msgspec.inspect.StructType):
        fields: dict[str, Shape] = {}
        optional: set[str] = set()
        for f in info.fields:
            shape, nullable = _from_msgspec(f.type)
            fields[f.encode_name] = shape
            if nullable:
                optional.add(f.encode_name)
        return Record(info.cls.__name__, fields, frozenset(optional)), False
    return Leaf("other"), False


def struct_shape(cls: type[msgspec.Struct]) -> Record:
    """The shape of a minisim message type, from its msgspec Struct (JSON field names)."""
    shape, _ = _from_msgspec(msgspec.inspect.type_info(cls))
    assert isinstance(shape, Record)
    return shape


def json_schema_shape(schema: Mapping[str, Any], name: str = "") -> Shape:
    """The shape of a JSON Schema as Foxglove's well-known schemas write them (no ``$ref``): objects, arrays,
    primitives, and ``oneOf`` numeric ``const`` enums."""
    alts = schema.get("oneOf")
    if isinstance(alts, list):
        return Leaf("integer", frozenset(a.get("const") for a in alts))
    t = schema.get("type")
    if t == "object":
        props = schema.get("properties") or {}
        required = set(schema.get("required") or ())
        return Record(str(schema.get("title", name)), {k: json_schema_shape(v, k) for k, v in props.items()},
                      frozenset(set(props) - required))
    if t == "array":
        return ListOf(json_schema_shape(schema.get("items") or {}, name))
    if t == "string" and schema.get("contentEncoding") == "base64":
        return ListOf(Leaf("integer"))  # bytes: the viewers decode them into a uint8 array
    return Leaf({"number": "float", "integer": "integer", "boolean": "bool", "string": "string"}.get(str(t), "other"))


# --- resolution -----------------------------------------------------------------------------------------------------


FilterDomains = Mapping[tuple[str, str], frozenset[Any]]
"""(record name, field) → the values a filter may compare that field with (e.g. the axis names)."""


@dataclass(frozen=True)
class Resolved:
    shape: Shape
    many: bool  # the path went through a range slice: it may yield several values per message

    @property
    def kind(self) -> str:
        if isinstance(self.shape, Leaf):
            return self.shape.kind
        return "list" if isinstance(self.shape, ListOf) else "record"


def _describe(shape: Shape) -> str:
    if isinstance(shape, Record):
        return f"a {shape.name} (fields: {', '.join(shape.fields)})"
    if isinstance(shape, ListOf):
        return "a list"
    return f"a {shape.kind}"


def _check_filter(f: Filter, shape: Shape, where: str, domains: FilterDomains) -> None:
    if not isinstance(shape, Record):
        hint = " (slice the list first: [:]{…})" if isinstance(shape, ListOf) else ""
        raise MessagePathError(f"{where}: a filter needs a record, this is {_describe(shape)}{hint}")
    target: Shape = shape
    owner = shape
    for name in f.path:
        if not isinstance(target, Record) or name not in target.fields:
            raise MessagePathError(f"{where}: filter field {'.'.join(f.path)!r} not in {_describe(target)}")
        owner = target
        target = target.fields[name]
    if not isinstance(target, Leaf) or target.kind not in ("float", "integer", "bool", "string"):
        raise MessagePathError(f"{where}: filter field {'.'.join(f.path)!r} is {_describe(target)}, not a primitive")
    value_kind = "bool" if isinstance(f.value, bool) else "number" if isinstance(f.value, int) else "string"
    if value_kind != {"float": "number", "integer": "number"}.get(target.kind, target.kind):
        raise MessagePathError(f"{where}: filter compares the {target.kind} {'.'.join(f.path)!r} "
                               f"with the {value_kind} {f.value!r}")
    if f.op not in ("==", "!=") and value_kind != "number":
        raise MessagePathError(f"{where}: {f.op} on the {target.kind} {'.'.join(f.path)!r}")
    allowed = target.values if target.values is not None else domains.get((owner.name, f.path[-1]))
    if allowed is not None and f.value not in allowed:
        raise MessagePathError(f"{where}: {'.'.join(f.path)} is never {f.value!r} "
                               f"(it is one of {', '.join(sorted(map(repr, allowed)))})")


def resolve(path: MessagePath, root: Record, domains: FilterDomains | None = None) -> Resolved:
    """Walk ``path`` through ``root`` (the topic's message shape); :class:`MessagePathError` names the first part
    that does not exist there (a misspelled field, an index into a non-list, a filter on an unknown field or with a
    value the field never takes)."""
    shape: Shape = root
    many = False
    done = path.topic
    for part in path.parts:
        if isinstance(part, Name):
            where = f"{done}.{part.name}"
            if not isinstance(shape, Record):
                hint = " (index or slice it first: [0] or [:])" if isinstance(shape, ListOf) else ""
                raise MessagePathError(f"{where}: {done} is {_describe(shape)}, it has no field {part.name!r}{hint}")
            if part.name not in shape.fields:
                raise MessagePathError(f"{where}: {shape.name} has no field {part.name!r} "
                                       f"(it has {', '.join(shape.fields)})")
            shape = shape.fields[part.name]
            done = where
        elif isinstance(part, Slice):
            where = f"{done}{part}"
            if not isinstance(shape, ListOf):
                raise MessagePathError(f"{where}: {done} is {_describe(shape)}, not a list")
            shape = shape.item
            many = many or not part.single
            done = where
        else:
            where = f"{done}{{{'.'.join(part.path)}{part.op}{part.value!r}}}"
            _check_filter(part, shape, where, domains or {})
            done = where
    return Resolved(shape, many)

