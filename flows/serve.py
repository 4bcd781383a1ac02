"""Serving the nightly deployment, with a local Prefect server when none is configured."""

from __future__ import annotations

import os
import subprocess
import sys
import time

from vlmvac.config import RunConfig


def start_prefect_server(port: int) -> subprocess.Popen:
    """Start `prefect server start` on loopback and wait until it answers."""
    import urllib.request

    cmd = [sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1"]
    proc = subprocess.Popen(
        [*cmd, "--port", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT
    )
    url = f"http://127.0.0.1:{port}/api"
    for _ in range(120):
        try:
            urllib.request.urlopen(f"{url}/health", timeout=2)
            os.environ["PREFECT_API_URL"] = url
            print(f"started a local Prefect server at {url} (UI: http://127.0.0.1:{port})")
            return proc
        except OSError:
            if proc.poll() is not None:
                raise SystemExit(
                    "prefect server start exited; run it yourself and set PREFECT_API_URL"
                ) from None
            time.sleep(1)
    proc.terminate()
    raise SystemExit("the Prefect server did not become healthy in 120 s")


def serve_nightly(cfg: RunConfig, name: str, cron: str, port: int, start_server: bool) -> None:
    """Serve `nightly` on `cron` for the run: each firing runs its next unfinished day."""
    server = None
    if not os.environ.get("PREFECT_API_URL"):
        if start_server:
            print(
                "PREFECT_API_URL is not set: cron schedules only fire against a real Prefect "
                "server; starting one."
            )
            server = start_prefect_server(port)
        else:
            print(
                "note: PREFECT_API_URL is not set; cron schedules only fire against a real "
                "`prefect server start` (the temporary server stores them but never runs them)."
            )
    from .day import nightly

    print(
        f"serving deployment 'nightly/{name}' on cron '{cron}' for run {cfg.run_id}: "
        "each firing runs the run's next unfinished day. Ctrl-C to stop."
    )
    try:
        nightly.serve(name=name, cron=cron, parameters={"config": cfg.to_dict()})
    finally:
        if server is not None:
            server.terminate()
