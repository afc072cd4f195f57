"""Per-call timeouts: the client's default, and the `timeout=` each call method takes."""

from __future__ import annotations

import enum
import math
from typing import TypeAlias

from .errors import InvalidArgument, InvalidArgumentType

__all__ = ["DEFAULT_TIMEOUT", "Timeout", "check_timeout"]


class _Default(enum.Enum):
    """The type of DEFAULT_TIMEOUT."""

    DEFAULT_TIMEOUT = "DEFAULT_TIMEOUT"

    def __repr__(self) -> str:
        return "DEFAULT_TIMEOUT"


# A call's `timeout=` left out: the client's default timeout applies.
DEFAULT_TIMEOUT = _Default.DEFAULT_TIMEOUT

# What a call's `timeout=` takes: seconds (a positive number), None (no deadline) or
# DEFAULT_TIMEOUT (the client's default).
Timeout: TypeAlias = float | None | _Default


def check_timeout(timeout: float | None, what: str = "timeout") -> float | None:
    """`timeout` as grpc takes it: a positive, finite number of seconds or None (no
    deadline); anything else is refused naming `what`."""
    if timeout is None:
        return None
    if isinstance(timeout, bool) or not isinstance(timeout, (int, float)):
        raise InvalidArgumentType(f"{what}: expected seconds (a number) or None, got {timeout!r}")
    if not (math.isfinite(timeout) and timeout > 0):
        raise InvalidArgument(f"{what}: {timeout} is not a positive, finite number of seconds")
    return float(timeout)
