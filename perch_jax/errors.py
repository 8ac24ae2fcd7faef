"""Errors raised for bad input.

Every error that a user can cause names the offending field, so that a CLI, an HTTP route or a
notebook can show a message that says what to fix.
"""

from __future__ import annotations


class PerchError(Exception):
    """Base class of all perch-jax errors."""


class InputError(PerchError, ValueError):
    """A user-supplied value is invalid.

    Attributes:
      field: dotted name of the offending input (``"depth"``, ``"intrinsics.fx"``, ``"model.units"``).
      message: what is wrong and, where possible, how to fix it.
    """

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class Busy(PerchError):
    """Too much work is waiting; try again after ``retry_after`` seconds (a service answers 429)."""

    def __init__(self, message: str, retry_after: int = 1):
        self.retry_after = max(1, int(retry_after))
        super().__init__(message)


class DeviceFull(Busy):
    """The device's queue of scoring work is full (a service answers 503)."""


class NotFoundError(PerchError, KeyError):
    """An id (model, scene handle, job) is unknown."""

    def __init__(self, field: str, key: object):
        self.field = field
        self.key = key
        super().__init__(f"{field}: unknown id {key!r}")

    def __str__(self) -> str:  # KeyError quotes its argument; keep the message readable.
        return self.args[0]
