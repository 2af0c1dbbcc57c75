"""The one home of the "reject unknown keys" rule for every frozen config dataclass.

VMAS-style: an option nobody reads is an error naming it and listing the known ones, so a
typo in a sweep never silently trains the default.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

import numpy as np

from coopvln_env.errors import ConfigError

T = TypeVar("T")


def check_known_keys(what: str, given: Iterable[str], known: Iterable[str]) -> None:
    """Raise ConfigError naming every key of ``given`` that is not in ``known``.

    Args:
        what: the plural noun of the message, e.g. ``"environment option(s)"`` or
            ``"TrainConfig fields"``.
        given: the keys supplied.
        known: the keys accepted.
    """
    known = set(known)
    unknown = sorted(set(given) - known)
    if unknown:
        raise ConfigError(f"unknown {what} {unknown}; known: {sorted(known)}")


def dataclass_from_mapping(
    cls: type[T],
    data: Mapping[str, Any],
    what: str | None = None,
    nested: Mapping[str, Callable[[Any], Any]] | None = None,
) -> T:
    """``cls(**data)`` after checking that every key is a field of the dataclass ``cls``.

    Args:
        cls: a dataclass.
        data: its fields by name.
        what: the plural noun of the error message; ``"{cls.__name__} fields"`` by default.
        nested: field name -> builder for fields that are themselves configs: a mapping given
            for such a field is passed to its builder (which checks its own keys).
    """
    what = what or f"{cls.__name__} fields"
    if not isinstance(data, Mapping):
        raise ConfigError(f"{what} must be a mapping of options, got {type(data).__name__}")
    check_known_keys(what, data, (f.name for f in dataclasses.fields(cls)))  # type: ignore[arg-type]
    values = dict(data)
    for name, build in (nested or {}).items():
        if isinstance(values.get(name), Mapping):
            values[name] = build(values[name])
    return cls(**values)


# ----------------------------------------------------------------------------- exact types
# Strict where a wrong type would be misread (``"false"`` is truthy, ``1.7`` truncates to 1, a
# bool is an int to Python), lenient where the value is exact: numpy integers and bools, which
# numpy-based sweeps pass, become the Python values, so configs still compare and serialise.


def exact_int(value: object, what: str, low: int | None = None) -> int:
    """``value`` as a Python int (numpy integers accepted); ConfigError for bools, floats, strings."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{what} must be an integer, got {value!r} ({type(value).__name__})")
    value = int(value)
    if low is not None and value < low:
        raise ConfigError(f"{what} must be >= {low}, got {value}")
    return value


def exact_bool(value: object, what: str) -> bool:
    """``value`` as a Python bool (numpy bools accepted); ConfigError for strings, numbers, None."""
    if not isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"{what} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


def finite_float(value: object, what: str) -> float:
    """``value`` as a finite Python float; ConfigError for NaN, inf, bools, strings, None."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{what} must be a number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{what} must be finite, got {value}")
    return value
