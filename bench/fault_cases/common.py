"""What every section of bench/faults.py shares: verdicts, the CLI in a subprocess, a tiny run.

Import it first: it puts the tests' stand-ins (tests/openai_stub.py, tests/tiny.py, tests/fixtures,
tests/pool_rows.py) on sys.path, as the cases use them, and the two test folders whose tests some
cases run as they are (tests/teacher/, tests/faults/).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]
sys.path += [str(ROOT / "tests" / "teacher"), str(ROOT / "tests" / "faults")]  # tests run as cases
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from tiny import TINY as TEST_TINY  # noqa: E402

from vlmvac.config import RunConfig  # noqa: E402

GOOD = "nails, avoid, 2, wooden floor"
# The tests' tiny run, smaller still: 6 frames, no held-out scoring, no base to pretrain.
TINY = {**TEST_TINY, "method": "naive", "frames_per_day": 6, "holdout_frames": 0, "base": "scratch"}


class Outcome(Exception):
    """A case's verdict other than clean."""

    def __init__(self, kind: str, why: str):
        super().__init__(why)
        self.kind = kind


def expect(ok: bool, why: str, kind: str = "silent") -> None:
    """Raise the verdict `kind` unless `ok`."""
    if not ok:
        raise Outcome(kind, why)


def cli(argv: list[str], tmp: Path, want: int = 2, limit: float = 120, env: dict | None = None):
    """Run `vlmvac ARGV`; clean when it exits `want` with one line on stderr and no traceback."""
    e = {k: v for k, v in os.environ.items() if k not in ("PREFECT_API_URL", "OPENAI_API_KEY")}
    e.update(PREFECT_HOME=str(tmp / "prefect"), PYTHONPATH=str(ROOT), **(env or {}))
    try:
        p = subprocess.run(
            [sys.executable, "-m", "vlmvac_flows.cli", *argv],
            cwd=ROOT,
            env=e,
            capture_output=True,
            text=True,
            timeout=limit,
        )
    except subprocess.TimeoutExpired:
        raise Outcome("hung", f"still running after {limit:g} s") from None
    expect("Traceback" not in p.stderr + p.stdout, p.stderr[-300:], "traceback")
    expect(p.returncode == want, f"exit {p.returncode}, wanted {want}: {p.stderr[-200:]}")
    if want == 2:
        expect(len(p.stderr.strip().splitlines()) == 1, f"not one line: {p.stderr[-300:]}")
    return p


def cfg(tmp: Path, **kw) -> RunConfig:
    """A tiny run under tmp/store."""
    return RunConfig.from_options(storage=tmp / "store", **{**TINY, **kw})


def dead_url() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{s.getsockname()[1]}/v1"


def frames(n: int):
    from vlmvac.types import Frame

    rng = np.random.default_rng(0)
    return [Frame(f"f{i}", rng.integers(0, 255, (16, 16, 3), np.uint8), 1) for i in range(n)]


Cases = list[tuple[str, Callable[[Path], None], float]]


def run_case(fn: Callable[[Path], None], tmp: Path, limit: float) -> tuple[str, str]:
    """(verdict, why) of one case, run in a daemon thread so a hang cannot stop the bench."""
    box: list[tuple[str, str]] = []

    def target() -> None:
        try:
            fn(tmp)
            box.append(("clean", ""))
        except Outcome as o:
            box.append((o.kind, str(o)))
        except Exception as e:
            box.append(("traceback", f"{type(e).__name__}: {str(e)[:200]}"))

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(limit)
    return box[0] if box else ("hung", f"still running after {limit:g} s")
