"""The large-world study (issue 13) timed on this machine, and its tables as markdown.

python bench/large_world.py --storage /tmp/large                 # 3 seeds x 5 methods x 30 days
python bench/large_world.py --storage /tmp/large --seeds 0 --days 12 --epochs 4   # a quick look
python bench/large_world.py --from-json study.log                 # tables of a run already made

Runs `vlmvac reproduce --world large --format json` (12 epochs a night for every method, buffer
300 unless told otherwise; options it does not know go to reproduce) and prints its wall time
and load, then Table I, the paired comparisons, F1 by size and floor and recall on rare items as
markdown, from the JSON line reproduce prints last. With --from-json it only reads that line from
a file.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
METHODS = "replay,random,balanced,vision-replay,naive"


def last_json(text: str) -> dict:
    """The last line of `text` that is a JSON object."""
    for line in reversed(text.strip().splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    raise ValueError("no JSON line found")


def _f(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def markdown(out: dict) -> str:
    """Table I, the paired comparisons, F1 by size and floor and rare recall of a reproduce line."""
    days = out.get("eval_days", [4, 30])
    back = out.get("revisit", {})
    first = next(iter(out["methods"].values()), {})
    blocks = " / ".join(
        f"d{a}-{b}" for a, b in first.get("query_pct_days", [[1, 3], [4, 6], [7, 9]])
    )
    lines = [
        f"| method | F1 days {days[0]}-{days[1]} (± std, seeds) | F1 revisit days | F1 first "
        f"visits | held-out F1 | forgetting | BWT | query % {blocks} | J / day |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m, r in out["methods"].items():
        q = " / ".join("-" if v is None else f"{v:.1f}" for v in r["query_pct"])
        lines.append(
            f"| {m} | {_f(r['f1'])} ± {_f(r['f1_std'])} | {_f(back.get('f1', {}).get(m))} | "
            f"{_f(back.get('f1_first_visits', {}).get(m))} | {_f(r.get('holdout_f1'))} | "
            f"{_f(r['forgetting'])} | {_f(r['bwt'])} | {q} | {r['energy_j_per_day']:.0f} "
            f"({r['energy_source']}) |"
        )
    lines += ["", f"Paired over seeds, days {days[0]}-{days[1]}:"]
    lines += [f"- {p['words']}" for p in out.get("paired", {}).values()]
    lines += ["", "Paired over seeds, held-out F1 of every room seen, after the last night:"]
    lines += [f"- {p['words']}" for p in out.get("paired_holdout", {}).values()]
    lines += ["", "Paired over seeds, revisit days:"]
    lines += [f"- {p['words']}" for p in back.get("paired", {}).values()]
    lines += versus_table(out.get("versus_baseline", {}), back.get("versus_baseline", {}), days)
    for key, title in (("by_size", "size class"), ("by_floor", "floor")):
        for scope, table in ((f"days {days[0]}-{days[1]}", out.get(key, {})),
                             ("revisit days", back.get(key, {}))):  # fmt: skip
            if not table:
                continue
            methods = list(out["methods"])
            lines += ["", f"F1 by {title}, {scope} (mean over seeds):", ""]
            lines += [f"| {title} | " + " | ".join(methods) + " |"]
            lines += ["|---|" + "---|" * len(methods)]
            for g, per in table.items():
                lines.append(f"| {g} | " + " | ".join(_f(per.get(m)) for m in methods) + " |")
    lines += rare_table(out.get("rare_recall", {}), days)
    for key in ("buffer_sizes", "buffer_sizes_revisit"):
        if len(out.get(key, {})) > 1:
            lines += ["", f"{key}: {json.dumps(out[key])}"]
    return "\n".join(lines)


def versus_table(whole: dict, back: dict, days: list[int]) -> list[str]:
    """Each method minus the baseline (random), paired over seeds, on every eval day and on the
    revisit days: what the study's rule reads."""
    if not whole:
        return []
    lines = ["", "Each method - random, paired over seeds (95% interval):", ""]
    lines += [f"| method | days {days[0]}-{days[1]} | revisit days | seeds |", "|---|---|---|---|"]

    def cell(p: dict | None) -> str:
        if not p:
            return "-"
        ci = "" if p.get("lo") is None else f" ({p['lo']:+.3f} to {p['hi']:+.3f})"
        return f"{p['diff']:+.3f}{ci}"

    for m, p in whole.items():
        lines.append(f"| {m} | {cell(p)} | {cell(back.get(m))} | {p['n']} |")
    return lines


def rare_table(rare: dict, days: list[int]) -> list[str]:
    """Recall on rare items per method and seed, and its mean over the seeds that have one."""
    seeds = sorted({s for per in rare.values() for s in per}, key=int)
    if not seeds:
        return []
    scope = f"days {days[0]}-{days[1]}"
    lines = ["", f"Recall at the gate on rare items (in at most 2 of the home's rooms), {scope}:"]
    lines += [""]
    lines += ["| method | " + " | ".join(f"seed {s}" for s in seeds) + " | mean |"]
    lines += ["|---|" + "---|" * (len(seeds) + 1)]
    for m, per in rare.items():
        got = [v for v in per.values() if v is not None]
        mean = sum(got) / len(got) if got else None
        lines.append(f"| {m} | " + " | ".join(_f(per.get(s)) for s in seeds) + f" | {_f(mean)} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--from-json", type=Path, help="read reproduce's output from this file")
    p.add_argument("--storage", default=None, help="storage of the study (a fresh one times it)")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--methods", default=METHODS)
    p.add_argument("--days", default="30")
    p.add_argument("--epochs", default="12")
    args, rest = p.parse_known_args(argv)
    rest = [a for a in rest if a != "--"]  # `-- --teacher-profile ...`: reproduce's own options
    if args.from_json:
        print(markdown(last_json(args.from_json.read_text())))
        return 0
    if not args.storage:
        p.error("--storage is required unless --from-json")
    cmd = [sys.executable, "-m", "flows.cli", "reproduce", "--world", "large", "--format", "json"]
    cmd += ["--seeds", args.seeds, "--methods", args.methods, "--days", args.days]
    cmd += ["--epochs", args.epochs, "--storage", args.storage, *rest]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        print(done.stdout[-2000:], done.stderr[-2000:], file=sys.stderr)
        return done.returncode
    out = last_json(done.stdout)
    print(markdown(out))
    print(
        json.dumps({"wall_s": round(wall, 1), "load_avg": os.getloadavg(), "cores": os.cpu_count()})
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
