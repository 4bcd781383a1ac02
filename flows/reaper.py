"""A watchdog that stops what a vlmvac command started once the command is gone, SIGKILL too.

The CLI starts it (`start_reaper`) with a pipe on its stdin whose write end only the command
holds, and marks its own environment with VLMVAC_REAP=MARKER, which every child inherits
(Prefect's temporary server, `prefect server start`, Dask workers). EOF on the pipe means the
command has exited, however it died; the watchdog then sends SIGTERM to every process whose
environment carries the marker, and SIGKILL to those left 5 s later. Linux only (/proc).

Run as a script (`python reaper.py MARKER`) it imports nothing but the standard library.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time

ENV = "VLMVAC_REAP"
_PIPES: list[int] = []  # write ends held open for the life of this process


def start_reaper() -> None:
    """Start this process's watchdog, once (Linux only; elsewhere nothing happens)."""
    if not os.path.isdir("/proc") or os.environ.get(ENV, "").startswith(f"{os.getpid()}-"):
        return
    marker = f"{os.getpid()}-{time.time_ns()}"
    r, w = os.pipe()  # not inheritable: no child holds the write end
    env = {k: v for k, v in os.environ.items() if k != ENV}
    subprocess.Popen(
        [sys.executable, os.path.abspath(__file__), marker],
        stdin=r,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
        start_new_session=True,  # a Ctrl-C or a kill of the command's group leaves it running
    )
    os.close(r)
    _PIPES.append(w)
    os.environ[ENV] = marker


def marked(marker: str) -> list[int]:
    """Live processes (not this one) whose environment carries VLMVAC_REAP=marker."""
    needle, me, out = f"{ENV}={marker}".encode(), os.getpid(), []
    for name in os.listdir("/proc"):
        if not name.isdigit() or int(name) == me:
            continue
        try:
            with open(f"/proc/{name}/environ", "rb") as f:
                if needle in f.read().split(b"\0"):
                    out.append(int(name))
        except OSError:  # gone, or not ours
            continue
    return out


def _signal(pids: list[int], sig: int) -> None:
    for pid in pids:
        with contextlib.suppress(OSError):  # already gone
            os.kill(pid, sig)


def main(marker: str) -> None:
    """Wait for the command to be gone, then stop what it left behind."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while sys.stdin.buffer.read(65536):  # nobody writes; EOF when the command is gone
        pass
    pids = marked(marker)
    _signal(pids, signal.SIGTERM)
    deadline = time.monotonic() + 5
    while pids and time.monotonic() < deadline:
        time.sleep(0.1)
        pids = marked(marker)  # a zombie's environ reads empty: it is gone
    _signal(pids, signal.SIGKILL)


if __name__ == "__main__":
    main(sys.argv[1])
