"""Reading TOML tables strictly: every key known, every value of its type and range.

One small helper for the run configuration and the scenario files so that
every mistake produces the same kind of message: ``<file>: [table] key: what is wrong``.
"""
from __future__ import annotations

import math
from typing import Any, Iterable, Mapping


class ConfigError(ValueError):
    """A configuration mistake; ``str()`` is the one line the user sees."""


class Table:
    """A TOML table read key by key; ``done()`` rejects whatever was not read."""

    def __init__(self, data: Any, where: str) -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
        self.data = dict(data)
        self.where = where
        self._seen: set[str] = set()

    def _key(self, key: str) -> str:
        return f"{self.where} {key}"

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = None) -> Any:
        self._seen.add(key)
        return self.data.get(key, default)

    def number(self, key: str, default: float | None = None, *, min: float | None = None,
               max: float | None = None, exclusive_min: bool = False) -> float:
        self._seen.add(key)
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self._key(key)}: missing (a number is required)")
            return float(default)
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(f"{self._key(key)}: expected a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise ConfigError(f"{self._key(key)}: {v!r} is not finite")
        if min is not None and (v <= min if exclusive_min else v < min):
            raise ConfigError(f"{self._key(key)}: must be {'>' if exclusive_min else '>='} {min:g}, got {v:g}")
        if max is not None and v > max:
            raise ConfigError(f"{self._key(key)}: must be <= {max:g}, got {v:g}")
        return v

    def integer(self, key: str, default: int | None = None, *, min: int | None = None,
                max: int | None = None) -> int:
        self._seen.add(key)
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self._key(key)}: missing (a whole number is required)")
            return int(default)
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{self._key(key)}: expected a whole number, got {v!r}")
        if min is not None and v < min:
            raise ConfigError(f"{self._key(key)}: must be >= {min}, got {v}")
        if max is not None and v > max:
            raise ConfigError(f"{self._key(key)}: must be <= {max}, got {v}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        self._seen.add(key)
        v = self.data.get(key, default)
        if not isinstance(v, bool):
            raise ConfigError(f"{self._key(key)}: expected true or false, got {v!r}")
        return v

    def string(self, key: str, default: str | None = None, *, choices: Iterable[str] | None = None) -> str:
        self._seen.add(key)
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self._key(key)}: missing (a string is required)")
            return default
        v = self.data[key]
        if not isinstance(v, str):
            raise ConfigError(f"{self._key(key)}: expected a string, got {v!r}")
        if choices is not None:
            choices = tuple(choices)
            if v not in choices:
                raise ConfigError(f"{self._key(key)}: {v!r} is not one of {', '.join(choices)}")
        return v

    def table(self, key: str) -> "Table":
        self._seen.add(key)
        return Table(self.data.get(key, {}), f"{self.where.rstrip(']')}.{key}]" if self.where.endswith("]")
                     else f"{self.where} [{key}]")

    def tables(self, key: str) -> list[dict]:
        """An array of tables (``[[key]]``), as plain dicts."""
        self._seen.add(key)
        v = self.data.get(key, [])
        if not isinstance(v, list) or not all(isinstance(x, Mapping) for x in v):
            raise ConfigError(f"{self._key(key)}: expected an array of tables ([[{key}]])")
        return [dict(x) for x in v]

    def done(self) -> None:
        """Reject every key that nobody read: a typo must not be silently ignored."""
        unknown = sorted(set(self.data) - self._seen)
        if unknown:
            raise ConfigError(f"{self._key(unknown[0])}: unknown key")
