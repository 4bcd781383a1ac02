"""Prefect flows and the `vlmvac` CLI: thin wrappers over the `vlmvac` library."""

import os

SERVER_STARTUP_S = 300  # the default wait for the temporary Prefect server to answer

# Prefect reads these at import time; a local, offline, quiet setup unless the user says otherwise.
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")
# The temporary server's start is waited for patiently: on a busy machine (training beside it)
# it can take minutes, where Prefect's own default waits 20 s.
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", str(SERVER_STARTUP_S))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
# The embedding model's own "Loading weights" bars would land between the CLI's progress bars.
os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")
# The library's loggers (teacher retries, skipped frames) reach the flow runs' logs in the UI.
os.environ.setdefault("PREFECT_LOGGING_EXTRA_LOGGERS", "vlmvac")
# ...and the same loggers used outside a flow run (plain library calls) stay quiet about it.
os.environ.setdefault("PREFECT_LOGGING_TO_API_WHEN_MISSING_FLOW", "ignore")

# Installs the torchvision import hook (vlmvac.tv_ops) before anything imports transformers.
import vlmvac  # noqa: E402, F401
