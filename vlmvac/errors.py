"""The kind of error whose message says it all, whichever part of the library raises it."""

from __future__ import annotations


class ClearError(Exception):
    """An error whose message tells the user everything (a day that stopped asking, a damaged
    partition, a full disk): the CLI prints it in one line and Prefect's run logs keep it
    without its traceback."""


class UsageError(ValueError):
    """Bad input from the user (a run id that cannot be one, a day not run yet): the CLI says it
    in one line and exits 2, whichever command met it."""


class NotFound(UsageError, LookupError):
    """A run, a day or a buffer the user named is not in the storage: exit 2, as bad input."""
