"""Teacher throughput: OpenAIVLM against a loopback stub with 200 ms latency, sequential vs concurrent.

    python bench/teacher.py [--frames 40] [--latency 0.2] [--concurrency 10]

Runs `query_frames` over N frames at concurrency 1 and at --concurrency, prints frames/s for each
and their ratio (target >= 8x at 10-way), then one JSON line. Nothing leaves 127.0.0.1.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from openai_stub import OpenAIStub, Reply  # noqa: E402

from vlmvac.teacher import SimulatedGrounder, query_frames, summarize  # noqa: E402
from vlmvac.teacher.openai_vlm import OpenAIVLM  # noqa: E402
from vlmvac.types import AVOID, Frame, Label  # noqa: E402


def bench_frames(n: int, size: int = 128) -> list[Frame]:
    """n random frames, each with two nails as ground truth (for the simulated grounder)."""
    rng = np.random.default_rng(0)
    boxes = np.array([[10, 10, 30, 24], [60, 70, 84, 90]], np.float32)
    truth = Label("nails", "avoid", 2, "wooden floor", boxes, np.full(2, AVOID))
    return [
        Frame(f"b{i:03d}", rng.integers(0, 255, (size, size, 3), dtype=np.uint8), 1, None, truth)
        for i in range(n)
    ]


def run(frames: list[Frame], base_url: str, concurrency: int) -> tuple[float, dict]:
    """(wall seconds, summary) of one query_frames pass."""
    vlm = OpenAIVLM(base_url=base_url, api_key="sk-bench", timeout_s=10)
    t0 = time.perf_counter()
    res = query_frames(frames, vlm, SimulatedGrounder(), concurrency=concurrency)
    return time.perf_counter() - t0, summarize(res)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--latency", type=float, default=0.2)
    ap.add_argument("--concurrency", type=int, default=10)
    args = ap.parse_args(argv)
    frames = bench_frames(args.frames)
    with OpenAIStub(default=Reply("nails, avoid, 2, wooden floor"), latency_s=args.latency) as stub:
        run(frames[:2], stub.base_url, 2)  # warm up imports and the connection pool
        t1, s1 = run(frames, stub.base_url, 1)
        tc, sc = run(frames, stub.base_url, args.concurrency)
        peak = stub.max_in_flight
    assert s1["ok"] == sc["ok"] == len(frames), (s1, sc)
    fps1, fpsc = len(frames) / t1, len(frames) / tc
    ratio = fpsc / fps1
    print(f"stub latency {args.latency * 1000:.0f} ms, {len(frames)} frames")
    print(f"concurrency 1:  {t1:6.2f} s  {fps1:6.2f} frames/s")
    print(
        f"concurrency {args.concurrency}: {tc:6.2f} s  {fpsc:6.2f} frames/s  (peak in flight {peak})"
    )
    verdict = "ok" if ratio >= 8 else "BELOW TARGET"
    print(f"speed-up {ratio:.1f}x (target >= 8x: {verdict})")
    out = {
        "bench": "teacher",
        "frames": len(frames),
        "latency_s": args.latency,
        "concurrency": args.concurrency,
        "fps_c1": round(fps1, 3),
        "fps_cn": round(fpsc, 3),
        "speedup": round(ratio, 2),
        "peak_in_flight": peak,
    }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
