"""Hypothesis strategies built from msgspec type information (every message type, every constraint)."""

from __future__ import annotations

from typing import Any

import msgspec
import msgspec.inspect as mi
from hypothesis import strategies as st

INT64 = (-(2**63), 2**63 - 1)


def for_type(t: mi.Type) -> st.SearchStrategy[Any]:
    if isinstance(t, mi.FloatType):
        lo = t.ge if t.ge is not None else t.gt
        hi = t.le if t.le is not None else t.lt
        return st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_infinity=False,
                         exclude_min=t.gt is not None, exclude_max=t.lt is not None, width=64)
    if isinstance(t, mi.IntType):
        lo = t.ge if t.ge is not None else (t.gt + 1 if t.gt is not None else INT64[0])
        hi = t.le if t.le is not None else (t.lt - 1 if t.lt is not None else INT64[1])
        return st.integers(min_value=lo, max_value=hi)
    if isinstance(t, mi.BoolType):
        return st.booleans()
    if isinstance(t, mi.StrType):
        return st.text(max_size=20)
    if isinstance(t, mi.NoneType):
        return st.none()
    if isinstance(t, mi.ListType):
        return st.lists(for_type(t.item_type), max_size=4)
    if isinstance(t, mi.DictType):
        return st.dictionaries(for_type(t.key_type), for_type(t.value_type), max_size=3)
    if isinstance(t, mi.UnionType):
        return st.one_of(*[for_type(u) for u in t.types])
    if isinstance(t, mi.StructType):
        return for_struct(t.cls)
    if isinstance(t, mi.LiteralType):
        return st.sampled_from(t.values)
    raise NotImplementedError(f"no strategy for {t!r}")


def for_struct(cls: type[msgspec.Struct]) -> st.SearchStrategy[Any]:
    info = mi.type_info(cls)
    assert isinstance(info, mi.StructType)
    return st.builds(cls, **{f.name: for_type(f.type) for f in info.fields})
