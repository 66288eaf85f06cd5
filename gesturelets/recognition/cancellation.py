"""The one cancellation type of long jobs (training, evaluation, the service's worker tasks): a
job takes a ``cancelled()`` callback and raises :class:`Cancelled` once it returns true."""
from __future__ import annotations

from typing import Callable

__all__ = ["Cancelled", "check_cancelled"]


class Cancelled(RuntimeError):
    """A long job's ``cancelled()`` callback said stop."""


def check_cancelled(cancelled: Callable[[], bool] | None, message: str = "cancelled") -> None:
    """Raise :class:`Cancelled` (with ``message``) if ``cancelled`` is given and returns true."""
    if cancelled is not None and cancelled():
        raise Cancelled(message)
