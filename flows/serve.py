"""Serving the nightly deployment, with a local Prefect server when none is configured."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
import urllib.request

from vlmvac.config import RunConfig

_SERVERS: list[subprocess.Popen] = []  # Prefect servers this process started


def stop_servers() -> None:
    """Stop the Prefect servers this process started: ours and Prefect's temporary one."""
    for proc in _SERVERS:
        if proc.poll() is None:
            proc.terminate()
    mod = sys.modules.get("prefect.server.api.server")
    instances = getattr(getattr(mod, "SubprocessASGIServer", None), "_instances", {})
    for server in list(instances.values()):
        # dying anyway: never let one server keep the others alive
        with contextlib.suppress(Exception):
            server.stop()


def _reap(signum: int, frame: object) -> None:
    stop_servers()
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)  # die of the signal, as without this handler


def _interrupt(signum: int, frame: object) -> None:
    # a KeyboardInterrupt would leave the process waiting at exit for the teacher's worker
    # threads, each in a request up to its deadline; SIGTERM's path ends them at once
    signal.signal(signal.SIGINT, _reap)  # a second Ctrl-C: die now
    os.kill(os.getpid(), signal.SIGTERM)


def reap_on_signal() -> None:
    """On SIGTERM or SIGHUP, stop the Prefect servers we started before dying; Ctrl-C is SIGTERM.

    Prefect stops its temporary server at exit, but a signal's default action skips exit
    handlers, which would leave a ~200 MB `uvicorn prefect.server` behind per killed backfill.
    """
    for sig in (signal.SIGTERM, signal.SIGHUP):
        if signal.getsignal(sig) in (signal.SIG_DFL, None):
            signal.signal(sig, _reap)
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _interrupt)


def start_prefect_server(port: int) -> subprocess.Popen:
    """Start `prefect server start` on loopback and wait until it answers."""
    cmd = [sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1"]
    proc = subprocess.Popen(
        [*cmd, "--port", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT
    )
    _SERVERS.append(proc)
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


def serve_nightly(
    cfg: RunConfig,
    name: str,
    cron: str,
    port: int,
    start_server: bool,
    html: bool = False,
    last_day: int | None = None,
) -> None:
    """Serve `nightly` on `cron` for the run: each firing runs its next unfinished day (and,
    with html, links the HTML report in an artifact); past last_day a firing runs nothing."""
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
    from .day import nightly  # only now: Prefect reads PREFECT_API_URL when it is imported

    until = f" up to day {last_day}" if last_day else ""
    print(
        f"serving deployment 'nightly/{name}' on cron '{cron}' for run {cfg.run_id}: "
        f"each firing runs the run's next unfinished day{until}. Ctrl-C to stop."
    )
    try:
        params = {"config": cfg.to_dict(), "html": html, "last_day": last_day}
        # one night at a time: a firing that comes while a night still runs waits for it, so
        # two firings never pick the same unfinished day
        nightly.serve(name=name, cron=cron, parameters=params, limit=1)
    finally:
        if server is not None:
            server.terminate()
