"""The one home of the "reject unknown keys" rule for every frozen config dataclass.

VMAS-style: an option nobody reads is an error naming it and listing the known ones, so a
typo in a sweep never silently trains the default.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

from coopvln_env.errors import ConfigError

T = TypeVar("T")


def check_known_keys(what: str, given: Iterable[str], known: Iterable[str]) -> None:
    """Raise ConfigError naming every key of ``given`` that is not in ``known``."""
    known = set(known)
    unknown = sorted(set(given) - known)
    if unknown:
        raise ConfigError(f"unknown {what} option(s) {unknown}; known options: {sorted(known)}")


def dataclass_from_mapping(cls: type[T], data: Mapping[str, Any], what: str | None = None) -> T:
    """``cls(**data)`` after checking that every key is a field of the dataclass ``cls``."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{what or cls.__name__} must be a mapping of options, got {type(data).__name__}")
    check_known_keys(what or cls.__name__, data, (f.name for f in dataclasses.fields(cls)))  # type: ignore[arg-type]
    return cls(**data)
