"""A small TOML writer for the files a sweep writes (rig files of its draws, configs of its points).

Enough TOML for what ``tomllib`` reads back from the repository's own files: tables, arrays of
tables, inline tables inside arrays, strings, booleans, integers and floats (``repr`` keeps every
bit, so a written draw flies exactly the rig that was drawn).  No dates.
"""
from __future__ import annotations

import json
import math
import re
from typing import Any

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k, ensure_ascii=False)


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
        r = repr(v)
        return r if any(c in r for c in ".en") else r + ".0"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)   # JSON's escapes are TOML's (no surrogates: not ASCII-only)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")


def _is_aot(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _table(d: dict, path: list[str], out: list[str]) -> None:
    scalars = [(k, v) for k, v in d.items() if not isinstance(v, dict) and not _is_aot(v)]
    tables = [(k, v) for k, v in d.items() if isinstance(v, dict)]
    arrays = [(k, v) for k, v in d.items() if _is_aot(v)]
    if path and (scalars or not (tables or arrays)):
        out.append(f"\n[{'.'.join(_key(p) for p in path)}]")
    for k, v in scalars:
        out.append(f"{_key(k)} = {_value(v)}")
    for k, v in tables:
        _table(v, path + [k], out)
    for k, items in arrays:
        for item in items:
            out.append(f"\n[[{'.'.join(_key(p) for p in path + [k])}]]")
            sub: list[str] = []
            _table(item, path + [k], sub)
            # the item's own scalars follow its [[header]]; its sub-tables keep their headers
            out.extend(line for line in sub if line != f"\n[{'.'.join(_key(p) for p in path + [k])}]")


def dumps(doc: dict, header: str = "") -> str:
    """``doc`` as TOML text; ``header`` (lines of text) goes first, each line as a comment."""
    out = [f"# {line}".rstrip() for line in header.splitlines()]
    _table(doc, [], out)
    return "\n".join(out).lstrip("\n") + "\n"
