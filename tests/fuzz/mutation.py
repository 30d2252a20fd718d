"""Strategies of the fuzz tests: arbitrary TOML/JSON values, leaf mutation of a valid document, a TOML writer.

The writer exists because the standard library reads TOML but cannot write it: every
document is written as top-level ``"key" = <inline value>`` lines, which is valid TOML for any
nesting of tables and arrays (string keys quoted, so empty or odd keys round-trip).
"""
from __future__ import annotations

import copy
import math
from collections.abc import Iterator
from typing import Any

from hypothesis import strategies as st

__all__ = ["scalars", "toml_values", "json_values", "leaf_paths", "set_path", "to_toml",
           "mutated_document", "path_text"]

#: Scalars a TOML document can hold (NaN and infinities included: TOML has them).
scalars = st.one_of(
    st.none().map(lambda _: ""),  # TOML has no null: an empty string in its place
    st.booleans(),
    st.integers(min_value=-(2 ** 63), max_value=2 ** 63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
)
#: Any TOML value: scalars, arrays and tables nested a few levels.
toml_values = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=12,
)
#: Any JSON value (no NaN: the ROM metadata is strict JSON).
json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False, allow_infinity=False),
              st.text(max_size=20)),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=12,
)


def leaf_paths(obj: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """Every path (keys and list indices) to a scalar, list or table of ``obj``, outermost first."""
    if prefix:
        yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from leaf_paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from leaf_paths(v, (*prefix, i))


def set_path(obj: Any, path: tuple[Any, ...], value: Any) -> Any:
    """A deep copy of ``obj`` with the node at ``path`` replaced by ``value`` (``...``: deleted)."""
    out = copy.deepcopy(obj)
    node = out
    for p in path[:-1]:
        node = node[p]
    if value is Ellipsis:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


def path_text(path: tuple[Any, ...]) -> str:
    """``("segments", 1, "target_c")`` -> ``segments[1].target_c``."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _string(text: str) -> str:
    """A TOML basic string: quotes and backslashes escaped, control characters as \\uXXXX."""
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_string(str(k))} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def to_toml(doc: dict[str, Any]) -> str:
    """TOML text of ``doc`` (one ``"key" = inline value`` line per top-level key)."""
    return "".join(f"{_string(str(k))} = {_value(v)}\n" for k, v in doc.items())


@st.composite
def mutated_document(draw: st.DrawFn, doc: dict[str, Any], values: st.SearchStrategy[Any] = toml_values
                     ) -> tuple[dict[str, Any], tuple[Any, ...]]:
    """``doc`` with one node (chosen among all of them) replaced by an arbitrary value or deleted."""
    paths = list(leaf_paths(doc))
    path = draw(st.sampled_from(paths))
    value = draw(st.one_of(values, st.just(Ellipsis)))
    return set_path(doc, path, value), path
