"""A fast, conservative check that a flat message satisfies its own field constraints (DESIGN §4).

:func:`protocol.codec.encode` must never write a message that :func:`protocol.codec.decode` would
refuse. It used to prove that by decoding its own output (≈ 3 µs of a 5 µs encode of a UavState,
the largest share of an agent host's publishing; docs/capacity.md "Agent hosts"). For a *flat*
message — every field a bool, an int, a float, a str or a ``Literal``, each optionally ``| None``,
with the bounds, lengths and patterns of its ``Annotated`` ``Meta``, and no ``__post_init__`` —
:func:`checker_for` compiles once, from the type's own annotations (``msgspec.inspect``), a
function that tests each field's Python value directly: its exact type (a ``bool`` is not an
``int``, an ``int`` may stand for a float as JSON allows), its bounds, finiteness (every float,
optional ones too: NaN must not travel as ``null``), length and pattern.

The check is *conservative*: ``True`` only for what decode accepts; ``False`` says "not proven",
and the caller falls back to the decoding check, which decides and explains (so the error messages
stay decode's). A type with any other kind of field gets no checker (``None``).
``tests/unit/protocol/test_protocol_constraints.py`` holds it to decode on generated messages.

**Deferred patterns.** A field annotated with :func:`deferred_pattern` carries its pattern in
``Meta.extra`` (and in its JSON schema) instead of ``Meta.pattern``: msgspec's decoder checks only
its length, and :func:`deferred_check_for` checks the pattern after decoding against a bounded set
of strings already proven to match. msgspec runs a pattern's ``re.search`` for every string it
decodes (≈ 0.55 µs an id, more than half of a UavState's decode, 2026-12-18), while a fleet sends
the same few ids all day: :func:`protocol.codec.decode` (and the station's relay reader) apply
the deferred check to every message they return, so no path that decodes a message skips it.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any, Final

import msgspec
from msgspec import inspect as mi

__all__ = ["DEFERRED_PATTERN", "checker_for", "deferred_check_for", "deferred_pattern"]

DEFERRED_PATTERN: Final = "deferred_pattern"
"""The ``Meta.extra`` key of a field's pattern checked after decoding (module docstring)."""


def deferred_pattern(pattern: str, *, min_length: int, max_length: int) -> msgspec.Meta:
    """The ``Meta`` of a str field whose ``pattern`` is checked after decoding (module docstring);
    its length bounds stay with msgspec, and its JSON schema shows the pattern."""
    return msgspec.Meta(
        min_length=min_length,
        max_length=max_length,
        extra_json_schema={"pattern": pattern},
        extra={DEFERRED_PATTERN: pattern},
    )


_INT_MIN: Final = -(2**63)
_INT_MAX: Final = 2**64 - 1
"""Unbounded ints are proven only within what every JSON decoder here reads as an integer."""
_PROVEN_MAX: Final = 4096
"""Strings remembered per pattern as proven to match it (then forgotten all at once)."""
_DEFERRED_PROVEN_MAX: Final = 65_536
"""The same for a deferred pattern, per field of a type (a fleet of tens of thousands of UAVs)."""


def _bounds(t: mi.FloatType | mi.IntType, x: str) -> list[str]:
    """The bounds of ``t`` as comparisons of ``x`` (msgspec allows only finite bounds)."""
    lo = f"{t.ge!r} <= " if t.ge is not None else f"{t.gt!r} < " if t.gt is not None else ""
    hi = f" <= {t.le!r}" if t.le is not None else f" < {t.lt!r}" if t.lt is not None else ""
    if t.ge is not None and t.gt is not None:
        lo = f"{t.gt!r} < {x} and {lo}"
    if t.le is not None and t.lt is not None:
        hi = f"{hi} and {x} < {t.lt!r}"
    return [f"{lo}{x}{hi}"] if lo or hi else []


def _matcher(pattern: str, limit: int = _PROVEN_MAX) -> tuple[set[str], Callable[[str], bool]]:
    """The strings proven to match ``pattern`` (bounded) and the test that adds to them: a host
    sends the same few ids all the time, and a set lookup is ten times cheaper than the search."""
    search = re.compile(pattern).search  # msgspec's pattern semantics: search
    proven: set[str] = set()

    def matches(x: str) -> bool:
        if search(x) is None:
            return False
        if len(proven) >= limit:
            proven.clear()
        proven.add(x)
        return True

    return proven, matches


def _test(t: mi.Type, x: str, consts: dict[str, Any]) -> str | None:
    """A Python expression true only if the value named ``x`` is valid for ``t``; None: unsupported."""
    if isinstance(t, mi.Metadata):
        if set(t.extra or {}) - {DEFERRED_PATTERN} or not isinstance(t.type, mi.StrType):
            return None
        test = _test(t.type, x, consts)
        pattern = _deferred_pattern_of(t)
        if test is None or pattern is None:
            return test
        n = len(consts)
        consts[f"_s{n}"], consts[f"_m{n}"] = _matcher(pattern)
        return f"{test} and ({x} in _s{n} or _m{n}({x}))"
    if isinstance(t, mi.BoolType):
        return f"type({x}) is bool"
    if isinstance(t, mi.IntType):
        if t.multiple_of is not None:
            return None
        bounds = _bounds(t, x)
        lo = [] if (t.ge is not None or t.gt is not None) else [f"{_INT_MIN} <= {x}"]
        hi = [] if (t.le is not None or t.lt is not None) else [f"{x} <= {_INT_MAX}"]
        return " and ".join([f"type({x}) is int", *bounds, *lo, *hi])
    if isinstance(t, mi.FloatType):
        if t.multiple_of is not None:
            return None
        bounds = _bounds(t, x)
        # NaN fails every comparison; an infinity fails a finite bound, and x - x == 0 otherwise
        finite = (
            []
            if (t.ge is not None or t.gt is not None) and (t.le is not None or t.lt is not None)
            else [f"{x} - {x} == 0"]
        )
        return " and ".join([f"type({x}) in _NUMBER", *bounds, *finite])
    if isinstance(t, mi.StrType):
        parts = [f"type({x}) is str"]
        if t.min_length is not None:
            parts.append(f"len({x}) >= {t.min_length}")
        if t.max_length is not None:
            parts.append(f"len({x}) <= {t.max_length}")
        if t.pattern is not None:
            n = len(consts)
            consts[f"_s{n}"], consts[f"_m{n}"] = _matcher(t.pattern)
            parts.append(f"({x} in _s{n} or _m{n}({x}))")
        return " and ".join(parts)
    if isinstance(t, mi.LiteralType):
        kinds = {type(v) for v in t.values}
        if len(kinds) != 1 or not kinds <= {str, int}:
            return None
        name = f"_l{len(consts)}"
        consts[name] = frozenset(t.values)
        return f"type({x}) is {kinds.pop().__name__} and {x} in {name}"
    return None


def checker_for(message_type: type[msgspec.Struct]) -> Callable[[Any], bool] | None:
    """The compiled field check of ``message_type`` (module docstring), or None if it has a field
    of a kind the check does not cover (nested structs, lists, dicts, unions of several types...)."""
    info = mi.type_info(message_type)
    if not isinstance(info, mi.StructType) or hasattr(message_type, "__post_init__"):
        return None  # decode also runs __post_init__'s own rules: left to the decoding check
    consts: dict[str, Any] = {}
    lines = ["def check(m):"]
    for f in info.fields:
        t = f.type
        optional = False
        if isinstance(t, mi.UnionType):
            others = [u for u in t.types if not isinstance(u, mi.NoneType)]
            if len(others) != 1 or len(t.types) != 2:
                return None
            t, optional = others[0], True
        test = _test(t, "x", consts)
        if test is None:
            return None
        cond = f"x is not None and not ({test})" if optional else f"not ({test})"
        lines += [f"    x = m.{f.name}", f"    if {cond}:", "        return False"]
    lines.append("    return True")
    namespace: dict[str, Any] = {**consts, "_NUMBER": (float, int)}
    exec(
        compile("\n".join(lines), f"<checker of {message_type.__name__}>", "exec"), namespace
    )  # the source is built here from the type's own annotations
    check: Callable[[Any], bool] = namespace["check"]
    check.__doc__ = f"Whether a {message_type.__name__} surely satisfies its field constraints (protocol.constraints)."
    return check


def _deferred_pattern_of(t: mi.Type) -> str | None:
    """The deferred pattern of a field type (itself or its one non-None union member), or None."""
    if isinstance(t, mi.UnionType):
        others = [u for u in t.types if not isinstance(u, mi.NoneType)]
        t = others[0] if len(others) == 1 else t
    if isinstance(t, mi.Metadata) and t.extra and DEFERRED_PATTERN in t.extra:
        return str(t.extra[DEFERRED_PATTERN])
    return None


def deferred_check_for(message_type: type[msgspec.Struct]) -> Callable[[Any], str | None] | None:
    """The check of ``message_type``'s deferred patterns (module docstring): a function that takes a
    decoded message and returns None, or the reason its first failing field fails, in msgspec's
    words (``Expected `str` matching regex '...' - at `$.uav_id```). None: the type has none."""
    info = mi.type_info(message_type)
    if not isinstance(info, mi.StructType):
        return None
    consts: dict[str, Any] = {}
    lines = ["def check(m):"]
    for f in info.fields:
        pattern = _deferred_pattern_of(f.type)
        if pattern is None:
            continue
        n = len(consts)
        consts[f"_s{n}"], consts[f"_m{n}"] = _matcher(pattern, _DEFERRED_PROVEN_MAX)
        consts[f"_r{n}"] = f"Expected `str` matching regex {pattern!r} - at `$.{f.name}`"
        # msgspec has checked the field's type and length: a str, or None where it is optional
        lines += [f"    x = m.{f.name}", f"    if x is not None and x not in _s{n} and not _m{n}(x):",
                  f"        return _r{n}"]  # fmt: skip
    if len(lines) == 1:
        return None
    lines.append("    return None")
    namespace: dict[str, Any] = dict(consts)
    exec(compile("\n".join(lines), f"<deferred check of {message_type.__name__}>", "exec"), namespace)
    check: Callable[[Any], str | None] = namespace["check"]
    check.__doc__ = f"The reason the first deferred-pattern field of a {message_type.__name__} fails, or None."
    return check
