"""A small TOML writer for rig files (the standard library only reads TOML).

Handles what rig files hold: tables of strings, booleans, integers, floats,
dates and times, and (nested) lists and inline tables of those — everything
``tomllib`` can return, so extra keys survive a round trip. Floats are
written with ``repr`` so they round-trip exactly.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import re
from typing import Any, Mapping

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")  # TOML 1.0 bare keys are ASCII only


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
        return _str(v)
    if isinstance(v, (_dt.date, _dt.time)):  # datetime is a date
        return v.isoformat()
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(e) for e in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {_value(e)}" for k, e in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _str(s: str) -> str:
    """TOML basic string. JSON's escapes are TOML's, except that TOML also forbids a raw DEL."""
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def _key(k: str) -> str:
    return k if _BARE_KEY.fullmatch(k) else _str(k)


def dumps_toml(doc: Mapping[str, Any]) -> str:
    """Serialise a two-level document (top-level scalars, then tables)."""
    lines: list[str] = []
    for k, v in doc.items():
        if not isinstance(v, Mapping):
            lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in doc.items():
        if isinstance(v, Mapping):
            if lines:
                lines.append("")
            lines.append(f"[{_key(k)}]")
            for kk, vv in v.items():
                lines.append(f"{_key(kk)} = {_value(vv)}")
    return "\n".join(lines) + "\n"
