"""Training speed of the built-in student: a revision (36ef7a4, main, ...) against the working tree.

python bench/train_speed.py --before 36ef7a4            # one night: 300 frames, 30 epochs, seeds 0-2
python bench/train_speed.py --epochs 5 --seeds 0        # a quick look
python bench/train_speed.py --threads 1                 # both sides on one torch thread

Both sides fit the same night (the world's frames of one room) from the same random init, once
per seed. By default each side trains as it would alone on this machine: a revision that shares
the free cores (`vlmvac.student.cores`) takes them, an older one trains on one thread (as its
fan-out did). "Before" runs from a detached git worktree of --before made under /tmp (removed
at the end unless --keep), "after" from this checkout; each fit is a fresh subprocess importing
`vlmvac` from its side, and the sides alternate (AB BA ...) so both see the same machine load.
Each worker builds one AdamW before the clock starts (the optimiser's first use imports
torch._dynamo, ~1.3 s once per process). Images/s is the training loop's
(`TrainStats.images_per_s`, wall clock); fit_s is all of `fit` (resize, training, calibration,
familiarity), and cpu_img_s the images trained per CPU second of that `fit`. F1 is at the 0.9
gate on 100 test frames of that room, paired over the seeds (mean difference and its 95%
paired-t interval).

The physical limit: each side's FLOPs per training image (forward + backward of its own network
at its own input size, `torch.utils.flop_counter`), and this CPU's sustained per-thread rate
(fp32: the better of a 512^3 GEMM and the student's widest 3x3 conv, forward + backward; bf16:
a 512^3 bf16 GEMM), times the threads the side trained on. limit_img_s = that rate / FLOPs per
image; share_* = images/s / limit_img_s.

The last line printed is one JSON object: before_img_s, after_img_s, ratio (median of the
per-fit after/before images/s), fit_ratio (the same of fit wall time), f1_before, f1_after and
their paired difference, flops_per_img and limit_img_s of each side, threads and bf16 of each
side, and beside them each side's min/median/max, whether both sides ended with bit-identical
weights, the CPU and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent

WORKER = r"""
import hashlib, json, sys, time
import numpy as np, torch
a = json.loads(sys.argv[1])
try:  # a revision that shares the free cores decides its own threads; older ones train on one
    from vlmvac.student.cores import auto_threads
    threads = auto_threads(0) if a["threads"] == 0 else a["threads"]
except ImportError:
    threads = a["threads"] or 1
torch.set_num_threads(threads)
torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))])
import vlmvac
from torch.utils.flop_counter import FlopCounterMode
from vlmvac.metrics.detection import evaluate
from vlmvac.sources.world import ROOMS, make_frames
from vlmvac.student import BuiltinStudent
train = make_frames(a["seed"], ROOMS[0], a["frames"], a["image_size"], tag="train")
test = make_frames(a["seed"], ROOMS[0], 100, a["image_size"], tag="test")
s = BuiltinStudent(a["image_size"], seed=a["seed"], threads=threads)
t0, c0 = time.perf_counter(), time.process_time()
st = s.fit([f.image for f in train], [f.truth for f in train], a["epochs"], seed=a["seed"])
fit_s, fit_cpu_s = time.perf_counter() - t0, time.process_time() - c0
f1 = evaluate(s.predict([f.image for f in test]), [f.truth for f in test], conf=0.9).f1
h = hashlib.sha256()
for k, v in s.net.state_dict().items():
    h.update(k.encode()); h.update(v.detach().contiguous().numpy().tobytes())
net = type(s.net)(**s.arch).train()  # the side's own network, at its own input size
x = torch.randn(16, 3, s.input_size, s.input_size)
with FlopCounterMode(display=False) as fc:
    hm, ltrb, sk = net(x)
    (hm.sum() + ltrb.sum() + sk.sum()).backward()
print(json.dumps({"img_s": st.images_per_s, "train_s": st.seconds, "fit_s": fit_s,
                  "cpu_img_s": st.sample_steps / fit_cpu_s, "f1": f1, "threads": threads,
                  "bf16": bool(getattr(s, "bf16", False)), "input_size": s.input_size,
                  "flops_per_img": fc.get_total_flops() / 16,
                  "weights": h.hexdigest(), "file": vlmvac.__file__}))
"""


def run_side(src: Path, args: argparse.Namespace, seed: int, threads: int) -> dict:
    """One fit in a fresh subprocess importing vlmvac from `src`; its JSON result."""
    env = dict(os.environ, PYTHONPATH=str(src), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    cfg = json.dumps(
        {
            "seed": seed,
            "frames": args.frames,
            "epochs": args.epochs,
            "image_size": 128,
            "threads": threads,
        }
    )
    out = subprocess.run(
        [sys.executable, "-c", WORKER, cfg],
        cwd=src,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    res = json.loads(out.stdout.strip().splitlines()[-1])
    if not Path(res["file"]).resolve().is_relative_to(src.resolve()):
        raise RuntimeError(f"worker imported {res['file']}, not from {src}")
    return res


def _best_rate(fn, flops: float, seconds: float = 1.5) -> float:
    """Best GFLOP/s of fn() over repeated timed calls for about `seconds`."""
    fn()
    best, t_end = 0.0, time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        t = time.perf_counter()
        fn()
        best = max(best, flops / (time.perf_counter() - t) / 1e9)
    return best


def peak_throughput() -> dict:
    """Sustained single-thread fp32 GFLOP/s of a GEMM and of a 3x3 conv (forward + backward)."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        a, b = torch.randn(512, 512), torch.randn(512, 512)
        gemm = _best_rate(lambda: a @ b, 2 * 512**3)
        a16, b16 = a.bfloat16(), b.bfloat16()
        gemm16 = _best_rate(lambda: a16 @ b16, 2 * 512**3)
        # The student's s16 convs: 128 -> 128 channels on 6x6 maps, batch 16, channels_last.
        conv = torch.nn.Conv2d(128, 128, 3, 1, 1, bias=False).to(memory_format=torch.channels_last)
        x = torch.randn(16, 128, 6, 6, requires_grad=True).contiguous(
            memory_format=torch.channels_last
        )

        def step() -> None:
            conv.zero_grad(set_to_none=True)
            x.grad = None
            conv(x).sum().backward()

        conv_flops = 3 * 2 * 16 * 6 * 6 * 128 * 128 * 9  # forward, grad input, grad weight
        conv_rate = _best_rate(step, conv_flops)
    finally:
        torch.set_num_threads(old)
    return {
        "gemm_gflop_s": round(gemm, 1),
        "conv_gflop_s": round(conv_rate, 1),
        "bf16_gemm_gflop_s": round(gemm16, 1),
    }


def summary(xs: list[float]) -> dict:
    """Min, median and max."""
    return {
        "min": round(min(xs), 2),
        "median": round(statistics.median(xs), 2),
        "max": round(max(xs), 2),
    }


def main(argv: list[str] | None = None) -> dict:
    """Time both sides, alternating, and print the JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="main", help="git revision of the 'before' side")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated; F1 is paired over them")
    ap.add_argument("--reps", type=int, default=1, help="fits a side per seed")
    ap.add_argument(
        "--threads",
        type=int,
        default=0,
        help="torch threads of each fit (0: as each side would train alone: its free cores)",
    )
    ap.add_argument("--keep", action="store_true", help="keep the /tmp worktree of --before")
    args = ap.parse_args(argv)
    seeds = [int(x) for x in args.seeds.split(",") if x.strip()]

    from vlmvac.analysis.stats import paired_difference

    sha = subprocess.run(
        ["git", "-C", str(HERE), "rev-parse", args.before],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    before_dir = Path(tempfile.gettempdir()) / f"ts-before-{sha[:12]}"
    made = not before_dir.exists()
    if made:
        subprocess.run(
            ["git", "-C", str(HERE), "worktree", "add", "--detach", str(before_dir), sha],
            check=True,
            capture_output=True,
        )
    sides = {"before": before_dir, "after": HERE}
    runs: dict[str, list[dict]] = {"before": [], "after": []}
    try:
        k = 0
        for rep in range(args.reps):
            for seed in seeds:
                order = ["before", "after"] if k % 2 == 0 else ["after", "before"]
                k += 1
                for name in order:
                    r = {**run_side(sides[name], args, seed, args.threads), "seed": seed}
                    runs[name].append(r)
                    print(
                        f"rep {rep} seed {seed} {name}: {r['img_s']:.1f} img/s on "
                        f"{r['threads']} thread(s), bf16 {r['bf16']} "
                        f"({r['cpu_img_s']:.1f} per CPU s), fit {r['fit_s']:.1f} s, "
                        f"F1 {r['f1']:.4f}",
                        file=sys.stderr,
                    )
    finally:
        if made and not args.keep:
            subprocess.run(
                ["git", "-C", str(HERE), "worktree", "remove", "--force", str(before_dir)],
                check=False,
                capture_output=True,
            )

    peak = peak_throughput()
    rate = {k: [r["img_s"] for r in v] for k, v in runs.items()}
    ratios = [a / b for a, b in zip(rate["after"], rate["before"])]
    fit_ratios = [b["fit_s"] / a["fit_s"] for a, b in zip(runs["after"], runs["before"])]
    cpu = {k: [r["cpu_img_s"] for r in v] for k, v in runs.items()}
    cpu_ratios = [a / b for a, b in zip(cpu["after"], cpu["before"])]
    med_b, med_a = statistics.median(rate["before"]), statistics.median(rate["after"])
    f1 = {
        k: {s: statistics.mean(r["f1"] for r in v if r["seed"] == s) for s in seeds}
        for k, v in runs.items()
    }
    paired = paired_difference(f1["after"], f1["before"])

    def limit(r: dict) -> float:
        """The side's images/s at this CPU's measured rate on all the threads it trained on."""
        per_thread = (
            peak["bf16_gemm_gflop_s"]
            if r["bf16"]
            else max(peak["gemm_gflop_s"], peak["conv_gflop_s"])
        )
        return per_thread * 1e9 * r["threads"] / r["flops_per_img"]

    b0, a0 = runs["before"][0], runs["after"][0]
    out = {
        "before_img_s": round(med_b, 1),
        "after_img_s": round(med_a, 1),
        "ratio": round(statistics.median(ratios), 3),
        "fit_ratio": round(statistics.median(fit_ratios), 3),
        "f1_before": round(statistics.mean(f1["before"].values()), 4),
        "f1_after": round(statistics.mean(f1["after"].values()), 4),
        "f1_after_minus_before": paired.as_json(),
        "f1_by_seed": {k: {str(s): round(x, 4) for s, x in v.items()} for k, v in f1.items()},
        "flops_per_img": {
            "before": round(b0["flops_per_img"]),
            "after": round(a0["flops_per_img"]),
        },
        "limit_img_s": {"before": round(limit(b0), 1), "after": round(limit(a0), 1)},
        "threads": {"before": b0["threads"], "after": a0["threads"]},
        "bf16": {"before": b0["bf16"], "after": a0["bf16"]},
        "input_size": {"before": b0["input_size"], "after": a0["input_size"]},
        "share_before": round(med_b / limit(b0), 3),
        "share_after": round(med_a / limit(a0), 3),
        **peak,
        "before_img_s_range": summary(rate["before"]),
        "after_img_s_range": summary(rate["after"]),
        "ratio_range": summary(ratios),
        "cpu_img_s_before": summary(cpu["before"]),
        "cpu_img_s_after": summary(cpu["after"]),
        "cpu_ratio": summary(cpu_ratios),
        "fit_s_before": summary([r["fit_s"] for r in runs["before"]]),
        "fit_s_after": summary([r["fit_s"] for r in runs["after"]]),
        "same_weights": len({r["weights"] for v in runs.values() for r in v}) == 1,
        "before": sha[:12],
        "epochs": args.epochs,
        "frames": args.frames,
        "seeds": seeds,
        "reps": args.reps,
        "cpu": _cpu_name(),
        "loadavg": Path("/proc/loadavg").read_text().split()[:3]
        if Path("/proc/loadavg").exists()
        else None,
    }
    print(json.dumps(out))
    return out


def _cpu_name() -> str | None:
    """The CPU's model name (Linux), for the figure's caption."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


if __name__ == "__main__":
    main()
