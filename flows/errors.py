"""Errors whose message says it all: printed in one line by the CLI, and kept without their
traceback in Prefect's run logs."""

from __future__ import annotations

import logging
import re

from vlmvac.errors import ClearError
from vlmvac.storage import no_space


def no_traceback(record: logging.LogRecord) -> bool:
    """Prefect's run logs keep the message of an error that says it all, not its traceback."""
    if record.exc_info and (
        isinstance(record.exc_info[1], ClearError) or no_space(record.exc_info[1])
    ):
        record.exc_info, record.exc_text = None, None
    return True


# What Prefect raises when its temporary server does not answer in time (a RuntimeError).
_LATE_SERVER = "Timed out while attempting to connect to ephemeral Prefect API server"


def late_server(e: BaseException | None) -> str | None:
    """The one line to print when `e` (or what it was raised from) is the temporary Prefect
    server not starting in time; None for any other error."""
    while e is not None:
        text = str(e)
        if isinstance(e, RuntimeError) and text.startswith(_LATE_SERVER):
            from prefect.settings import PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS as WAIT

            exited = re.search(r"exited with code (-?\d+)", text)
            why = f" (its process exited with code {exited.group(1)})" if exited else ""
            return (
                f"the temporary Prefect server did not answer within {WAIT.value()} s{why}: "
                "raise PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS on a busy machine, or run "
                "`prefect server start` and set PREFECT_API_URL=http://127.0.0.1:4200/api"
            )
        e = e.__cause__ or e.__context__
    return None
