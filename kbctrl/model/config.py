"""Reading YAML files at the edge, and checking their values once.

Every file kbctrl reads (the vessel, controller settings, courses, campaign specs)
goes through these helpers, so that each mistake is reported the same way: one
line naming the file, the entry, the value and what was expected.
"""
from __future__ import annotations

import math
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml

from kbctrl.errors import ConfigError
from kbctrl.io import read_user_text


class _Loader(yaml.SafeLoader):
    """YAML 1.1's safe loader, with YAML 1.2's floats: ``2.0e4`` and ``1e-6`` are numbers, not strings."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Load a YAML file whose top level is a mapping."""
    path = Path(path)
    text = read_user_text(path, "a YAML file", ConfigError)
    try:
        data = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ConfigError(f"{path}: invalid YAML{where}: {problem}") from None
    if data is None:
        raise ConfigError(f"{path}: the file is empty, expected a mapping of keys")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of keys at the top level, got {type(data).__name__}")
    return data


def check_keys(mapping: dict, where: str, required: Iterable[str], optional: Iterable[str] = ()) -> None:
    """Raise for a missing or an unknown key in ``mapping``."""
    required = list(required)
    allowed = set(required) | set(optional)
    for key in required:
        if key not in mapping:
            raise ConfigError(f"{where}: missing key '{key}'")
    for key in mapping:
        if key not in allowed:
            raise ConfigError(f"{where}: unknown key '{key}' (expected one of: {', '.join(sorted(allowed))})")


def number(value: Any, where: str, *, positive: bool = False, nonneg: bool = False,
           integer: bool = False, lo: float | None = None, hi: float | None = None,
           open_interval: bool = False) -> float:
    """Check that ``value`` is a finite real number within the stated bounds."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    if integer and not float(x).is_integer():
        raise ConfigError(f"{where}: expected a whole number, got {value!r}")
    if positive and x <= 0:
        raise ConfigError(f"{where}: expected a positive value, got {value!r}")
    if nonneg and x < 0:
        raise ConfigError(f"{where}: expected a value >= 0, got {value!r}")
    if lo is not None and hi is not None:
        inside = lo < x < hi if open_interval else lo <= x <= hi
        if not inside:
            brackets = ("(", ")") if open_interval else ("[", "]")
            raise ConfigError(f"{where}: expected a value in {brackets[0]}{lo:g}, {hi:g}{brackets[1]}, got {value!r}")
    return x


def number_list(value: Any, where: str, **checks: Any) -> list[float]:
    """A non-empty list of numbers, each checked as in :func:`number`."""
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where}: expected a non-empty list of numbers, got {value!r}")
    return [number(v, f"{where}[{i}]", **checks) for i, v in enumerate(value)]
