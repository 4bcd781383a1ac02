"""A config field's checks, from its metadata: finite, within 64 bits, one of its choices, in bounds."""

from __future__ import annotations

import math
import operator
from typing import Any

from vlmvac.errors import UsageError

# The pool stores integers as int64 (vlmvac.pool.schema).
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1


class ConfigError(UsageError):
    """A field of a RunConfig with a value it cannot take; the message names the valid ones."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


_BOUNDS = {"ge": (">=", operator.ge), "gt": (">", operator.gt), "le": ("<=", operator.le)}


def check_field(name: str, value: Any, checks: Any) -> None:
    """ConfigError naming the valid values when `value` breaks one of the field's checks."""
    if value is None:
        return
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(name, f"{name} must be a finite number, got {value!r}")
    if (
        isinstance(value, int)
        and not isinstance(value, bool)
        and not INT64_MIN <= value <= INT64_MAX
    ):
        raise ConfigError(
            name, f"{name} must fit a 64-bit integer (the pool stores it so), got {value}"
        )
    choices = checks.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(name, f"unknown {name} {value!r}; choose from {', '.join(choices)}")
    bounds = {k: checks[k] for k in _BOUNDS if k in checks}
    if not all(_BOUNDS[k][1](value, b) for k, b in bounds.items()):
        want = " and ".join(f"{_BOUNDS[k][0]} {b}" for k, b in bounds.items())
        raise ConfigError(name, f"{name} must be {want}, got {value!r}")
