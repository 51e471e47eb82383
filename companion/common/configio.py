"""Validated TOML loading shared by scenario files and the companion config.

A schema is a dict of ``Field`` (leaf) or nested dicts (tables). ``validate`` walks the parsed TOML
against it once, rejects unknown keys and out-of-range values with a ``ConfigError`` naming the
file, the dotted key and what was expected, fills defaults, and returns plain Python values that the
caller turns into frozen dataclasses.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Union

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class ConfigError(ValueError):
    """A config/scenario file is malformed: ``file``, ``key`` and ``expected`` say where and why."""

    def __init__(self, file: str, key: str, expected: str, got: Any = None) -> None:
        self.file, self.key, self.expected, self.got = file, key, expected, got
        msg = f"{file}: key '{key}': expected {expected}"
        if got is not None:
            msg += f", got {got!r}"
        super().__init__(msg)

    def __reduce__(self) -> tuple[type[ConfigError], tuple[str, str, str, Any]]:
        # across process pools (campaigns) the error arrives whole, not as a broken pool
        return (ConfigError, (self.file, self.key, self.expected, self.got))


_REQUIRED = object()


@dataclass(frozen=True)
class Field:
    """One leaf of a schema.

    kind: "float", "int", "bool", "str", "vec3" (3 floats), "vec2", "floats" (any length).
    lo/hi: inclusive bounds for numbers (each element for vectors). choices: allowed strings.
    unit: documentation only (appears in error messages).
    """

    kind: str
    default: Any = _REQUIRED
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    unit: str = ""
    doc: str = ""

    def describe(self) -> str:
        parts = {"float": "a number", "int": "an integer", "bool": "true or false", "str": "a string",
                 "vec3": "an array of 3 numbers", "vec2": "an array of 2 numbers",
                 "floats": "an array of numbers"}[self.kind]
        if self.choices:
            parts = "one of " + " | ".join(self.choices)
        if self.lo is not None or self.hi is not None:
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            parts += f" in [{lo}, {hi}]"
        if self.unit:
            parts += f" {self.unit}"
        return parts


Schema = Mapping[str, Union[Field, "Schema"]]


def _num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(float(x))


def _check_leaf(file: str, key: str, f: Field, v: Any) -> Any:
    def bad() -> ConfigError:
        return ConfigError(file, key, f.describe(), v)

    def in_range(x: float) -> bool:
        return (f.lo is None or x >= f.lo) and (f.hi is None or x <= f.hi)

    if f.kind == "bool":
        if not isinstance(v, bool):
            raise bad()
        return v
    if f.kind == "str":
        if not isinstance(v, str) or (f.choices and v not in f.choices):
            raise bad()
        return v
    if f.kind == "int":
        if isinstance(v, bool) or not isinstance(v, int) or not in_range(v):
            raise bad()
        return int(v)
    if f.kind == "float":
        if not _num(v) or not in_range(float(v)):
            raise bad()
        return float(v)
    n = {"vec3": 3, "vec2": 2, "floats": None}[f.kind]
    if not isinstance(v, Sequence) or isinstance(v, str) or (n is not None and len(v) != n):
        raise bad()
    if not all(_num(x) and in_range(float(x)) for x in v):
        raise bad()
    return tuple(float(x) for x in v)


def validate(data: Mapping[str, Any], schema: Schema, file: str, prefix: str = "") -> dict[str, Any]:
    """Check ``data`` against ``schema``; returns a dict with defaults filled in."""
    out: dict[str, Any] = {}
    for k in data:
        if k not in schema:
            known = ", ".join(sorted(schema))
            raise ConfigError(file, prefix + k, f"a known key (one of: {known})", "unknown key")
    for k, sub in schema.items():
        key = prefix + k
        if isinstance(sub, Field):
            if k in data:
                out[k] = _check_leaf(file, key, sub, data[k])
            elif sub.default is _REQUIRED:
                raise ConfigError(file, key, sub.describe() + " (required)", None)
            else:
                out[k] = sub.default
        else:
            v = data.get(k, {})
            if not isinstance(v, Mapping):
                raise ConfigError(file, key, "a table", v)
            out[k] = validate(v, sub, file, key + ".")
    return out


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; syntax errors become ConfigError naming the file."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(str(p), "(file)", "an existing TOML file", "no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(p), "(syntax)", "valid TOML", str(e)) from None
    except UnicodeDecodeError as e:      # binary garbage: tomllib decodes UTF-8 and raises this
        raise ConfigError(str(p), "(syntax)", "a UTF-8 TOML file", f"undecodable byte at {e.start}") from None
    except RecursionError:               # tomllib is recursive: "x = [[[[..." thousands deep
        raise ConfigError(str(p), "(syntax)", "valid TOML", "nesting too deep") from None
    except IsADirectoryError:
        raise ConfigError(str(p), "(file)", "a TOML file", "a directory") from None
    except PermissionError:
        raise ConfigError(str(p), "(file)", "a readable TOML file", "permission denied") from None
