"""Config values checked where they are defined: type and accepted range of each field.

A config dataclass declares its ranges with :func:`bounded` and calls :func:`check_fields`
from ``__post_init__``; a bad value raises :class:`~diacube.errors.ConfigError` naming the
field and the accepted range, and the TOML reader adds the file and section.
"""

import dataclasses
import math
from dataclasses import field
from typing import Any

from diacube.errors import ConfigError


def bounded(
    default: Any,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """A dataclass field with its accepted range ``[lo, hi]`` (``(`` / ``)`` when open)
    or its accepted ``choices``."""
    return field(
        default=default,
        metadata={"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "choices": choices},
    )


def describe_range(meta: dict, kind: type) -> str:
    """The accepted values of a field, for messages: ``a float in (0, inf)``."""
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    name = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}[kind]
    if kind not in (int, float):
        return name
    lo = "-inf" if meta.get("lo") is None else f"{meta['lo']:g}"
    hi = "inf" if meta.get("hi") is None else f"{meta['hi']:g}"
    left = "(" if meta.get("lo") is None or meta.get("lo_open") else "["
    right = ")" if meta.get("hi") is None or meta.get("hi_open") else "]"
    return f"{name} in {left}{lo}, {hi}{right}"


def _type_ok(value: Any, kind: type) -> bool:
    if kind is bool:
        return isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, kind)


def _in_range(value: float, meta: dict) -> bool:
    if not math.isfinite(value):
        return False
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        return False
    return not (hi is not None and (value > hi or (meta.get("hi_open") and value == hi)))


def check_fields(obj: Any) -> None:
    """Raise ConfigError for the first field of dataclass ``obj`` of the wrong type or out of
    its declared range (the message names the field and what it accepts)."""
    for f in dataclasses.fields(obj):
        kind = f.type if f.type in (int, float, bool, str) else None
        if kind is None:
            continue
        value = getattr(obj, f.name)
        meta = dict(f.metadata)
        if not _type_ok(value, kind):
            raise ConfigError(f"expected {describe_range(meta, kind)}, got {value!r}", field=f.name)
        if meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(f"expected {describe_range(meta, kind)}, got {value!r}", field=f.name)
        if kind in (int, float) and not _in_range(float(value), meta):
            raise ConfigError(f"expected {describe_range(meta, kind)}, got {value!r}", field=f.name)
