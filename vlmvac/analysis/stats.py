"""Statistics across seeds and within runs: paired differences of two methods with a t interval,
and F1 per item size class and per floor and recall on rare items from the stored predictions of
the `frames` table."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from vlmvac.analysis.forgetting import forgetting_by_run
from vlmvac.metrics.detection import PRF1, match
from vlmvac.pool.rows import detections_from_row
from vlmvac.storage import StoragePath
from vlmvac.types import Detections, Label

# Two-sided 95% t quantiles t(0.975, df) for df 1..30, used when scipy is not installed.
T975 = (
    12.706205, 4.302653, 3.182446, 2.776445, 2.570582, 2.446912, 2.364624, 2.306004, 2.262157,
    2.228139, 2.200985, 2.178813, 2.160369, 2.144787, 2.131450, 2.119905, 2.109816, 2.100922,
    2.093024, 2.085963, 2.079614, 2.073873, 2.068658, 2.063899, 2.059539, 2.055529, 2.051831,
    2.048407, 2.045230, 2.042272,
)  # fmt: skip
_Z975 = 1.959964  # beyond df 30 the table's last step is below 0.1%; the normal limit is close


def t_quantile(df: int, level: float = 0.95, use_scipy: bool = True) -> float:
    """The two-sided `level` t quantile for df degrees of freedom (scipy, else the 95% table)."""
    if df < 1:
        raise ValueError(f"df must be >= 1, got {df}")
    if use_scipy:
        try:
            from scipy.stats import t
        except ImportError:
            pass
        else:
            return float(t.ppf(0.5 + level / 2, df))
    if not math.isclose(level, 0.95):
        raise ValueError("without scipy only the 95% level is tabled")
    return T975[df - 1] if df <= len(T975) else _Z975


@dataclass(frozen=True)
class Paired:
    """Mean of A - B over paired seeds, its 95% (or `level`) paired-t interval and the seeds."""

    diff: float
    lo: float | None  # None with a single seed: no interval
    hi: float | None
    n: int
    level: float = 0.95

    @property
    def half(self) -> float | None:
        """Half the interval's width (the ± of `words`)."""
        return None if self.hi is None else (self.hi - self.lo) / 2

    def words(self, a: str, b: str) -> str:
        """The comparison in a sentence: "replay beats random by 0.040 ± 0.020 (...)"."""
        seeds = f"{self.n} seed{'s' if self.n != 1 else ''}"
        if self.lo is None:
            return f"{a} - {b} = {self.diff:+.3f} on {seeds} (no interval from one seed)"
        ci = f"{self.level:.0%} interval {self.lo:+.3f} to {self.hi:+.3f}, {seeds}"
        if self.lo > 0:
            return f"{a} beats {b} by {self.diff:.3f} ± {self.half:.3f} ({ci})"
        if self.hi < 0:
            return f"{b} beats {a} by {-self.diff:.3f} ± {self.half:.3f} ({ci})"
        return f"{a} and {b} tie: {a} - {b} = {self.diff:+.3f} ± {self.half:.3f} ({ci})"

    def as_json(self) -> dict:
        """{"diff", "lo", "hi", "n"} for the `--format json` line."""
        return {"diff": self.diff, "lo": self.lo, "hi": self.hi, "n": self.n}


def paired_difference(
    a: Mapping[int, float], b: Mapping[int, float], level: float = 0.95, use_scipy: bool = True
) -> Paired:
    """A - B over the seeds both have a value for: the mean difference and its paired-t interval."""
    seeds = sorted(
        s for s in set(a) & set(b) if _finite(a[s]) and _finite(b[s])
    )  # a seed missing on either side has no pair
    if not seeds:
        raise ValueError("no seed has a value for both methods")
    d = np.asarray([a[s] - b[s] for s in seeds], np.float64)
    mean = float(d.mean())
    if len(d) < 2:
        return Paired(mean, None, None, 1, level)
    half = t_quantile(len(d) - 1, level, use_scipy) * float(d.std(ddof=1)) / math.sqrt(len(d))
    return Paired(mean, mean - half, mean + half, len(d), level)


def _finite(v) -> bool:
    return v is not None and not (isinstance(v, float) and math.isnan(v))


# ---- F1 per group of frames, from the stored predictions ----

_DAY_OF_ID = re.compile(r"-d(\d+)-\d+$")


detections_of = detections_from_row  # a frames-table row's stored detections (`pred_*`)


def scored_rows(rows: Sequence[Mapping], truth: Callable[[str, int], Label | None]) -> list:
    """(truth, detections) of each frame a day scored: its new, readable frames with truth.

    As the day's `f1`: frames carried over from yesterday's deferred queue are left out.
    `truth(frame_id, day)` gives a frame's ground truth (None: none).
    """
    out = []
    for r in rows:
        m = _DAY_OF_ID.search(r["frame_id"])
        if r.get("image_sha") is None or (m is not None and int(m[1]) != r["day"]):
            continue
        lab = truth(r["frame_id"], r["day"])
        if lab is not None:
            out.append((lab, detections_of(r)))
    return out


def f1_by(
    scored: Sequence[tuple[Label, Detections]],
    key: Callable[[Label], str | None],
    conf: float = 0.9,
    iou: float = 0.5,
) -> dict[str, PRF1]:
    """Micro P/R/F1 vs truth per group (`key` of a frame's truth; None: in no group)."""
    counts: dict[str, list[int]] = {}
    for lab, dets in scored:
        g = key(lab)
        if g is None:
            continue
        tp, fp, fn = match(dets, lab.boxes, lab.classes, conf, iou)
        c = counts.setdefault(g, [0, 0, 0])
        c[0], c[1], c[2] = c[0] + tp, c[1] + fp, c[2] + fn
    return {g: PRF1.from_counts(*c) for g, c in sorted(counts.items())}


def by_size(scored: Sequence[tuple[Label, Detections]], conf: float = 0.9) -> dict[str, PRF1]:
    """F1 per item size class (small, large); clean-floor (NONE) frames have no size."""
    return f1_by(scored, lambda lab: lab.size, conf)


def by_floor(scored: Sequence[tuple[Label, Detections]], conf: float = 0.9) -> dict[str, PRF1]:
    """F1 per floor type."""
    return f1_by(scored, lambda lab: lab.floor, conf)


def rare_recall(
    scored: Sequence[tuple[Label, Detections]], rare: Collection[str], conf: float = 0.9
) -> float | None:
    """Recall on the frames whose truth item is in `rare` (None: no such category or frame)."""
    if not rare:
        return None
    group = f1_by(scored, lambda lab: "rare" if lab.item in rare else None, conf).get("rare")
    return None if group is None else group.recall


def run_scored(
    storage: StoragePath | str,
    run_id: str,
    days: tuple[int, int] | None = None,
    cache: dict | None = None,
    only: set[int] | None = None,
) -> list[tuple[Label, Detections]]:
    """A world run's scored frames (truth, stored detections) on days in [lo, hi] (None: all),
    and in `only` when given.

    `cache` keeps each rendered day's truth for the next run of the same world (every method of
    a seed sees the same frames)."""
    from vlmvac.pipeline.backends import has_truth
    from vlmvac.pipeline.runs import run_config
    from vlmvac.pool import Pool
    from vlmvac.sources import WorldSource

    cfg = run_config(storage, run_id)
    if not has_truth(cfg):
        raise ValueError(f"run {run_id!r} has no ground truth (source {cfg.source!r})")
    rows = Pool(cfg.storage, robot_id=cfg.robot_id).read("frames", run_id=run_id)
    rows = [r for r in rows.to_pylist() if days is None or days[0] <= r["day"] <= days[1]]
    rows = [r for r in rows if only is None or r["day"] in only]
    src = WorldSource(
        cfg.seed, cfg.frames_per_day, cfg.image_size, robot_id=cfg.robot_id, world=cfg.world
    )
    truths = {} if cache is None else cache
    world = (cfg.world, cfg.robot_id, cfg.seed, cfg.frames_per_day, cfg.image_size)

    def truth(frame_id: str, day: int) -> Label | None:
        if (*world, day) not in truths:  # one rendering of the day for all its frames
            truths[(*world, day)] = {f.frame_id: f.truth for f in src.load_day(day).frames}
        return truths[(*world, day)].get(frame_id)

    return scored_rows(rows, truth)


# ---- a comparison of methods across seeds ----


def seed_means(
    rows: Sequence[Mapping], method: str, days: tuple[int, int], key: str = "f1"
) -> dict[int, float]:
    """Per seed, the mean of `key` over a method's daily_metrics rows on days in [lo, hi]."""
    out: dict[int, list[float]] = {}
    for r in rows:
        if r["method"] == method and days[0] <= r["day"] <= days[1] and _finite(r.get(key)):
            out.setdefault(r["seed"], []).append(float(r[key]))
    return {s: float(np.mean(v)) for s, v in sorted(out.items())}


def revisits(rows: Sequence[Mapping]) -> dict[str, set[int]]:
    """Per run, the days whose room it had already visited on an earlier day (daily_metrics)."""
    seen: dict[str, set[str]] = {}
    out: dict[str, set[int]] = {}
    for r in sorted(rows, key=lambda r: (r["run_id"], r["day"])):
        rooms = seen.setdefault(r["run_id"], set())
        if r.get("room") in rooms:
            out.setdefault(r["run_id"], set()).add(r["day"])
        rooms.add(r.get("room"))
    return out


def paired_against(per: Mapping[str, Mapping[int, float]], reference: str = "replay") -> dict:
    """Reference - each other method over seeds: {method: {diff, lo, hi, n, words}}."""
    out = {}
    if per.get(reference):
        for m, v in per.items():
            if m != reference and set(v) & set(per[reference]):
                p = paired_difference(per[reference], v)
                out[m] = {**p.as_json(), "words": p.words(reference, m)}
    return out


def paired_over(per: Mapping[str, Mapping[int, float]], baseline: str = "random") -> dict:
    """Each other method - the baseline over seeds: {method: {diff, lo, hi, n, words}}."""
    out = {}
    if per.get(baseline):
        for m, v in per.items():
            if m != baseline and set(v) & set(per[baseline]):
                p = paired_difference(v, per[baseline])
                out[m] = {**p.as_json(), "words": p.words(m, baseline)}
    return out


def compare(
    storage: StoragePath | str,
    runs: Sequence,
    days: tuple[int, int],
    reference: str = "replay",
    metrics: Sequence[Mapping] | None = None,
    holdout: Sequence[Mapping] | None = None,
    baseline: str = "random",
) -> dict:
    """`paired` (reference - each other method, over seeds), `versus_baseline` (each other
    method - the baseline, what a candidate must beat), `by_size` and `by_floor` (F1 per
    group and method, mean over seeds) of `runs` (RunConfigs, one per method and seed) on
    `days`, and the same on the revisit days alone (`revisit`: a room the run had seen before,
    where a buffer can help; a first visit scores what the base and the other rooms taught);
    `paired_holdout` pairs the final held-out F1 over every room seen; `rare_recall` (method ->
    seed -> recall at the gate on `days`) scores the items of the home's `rare_categories`, None
    where it has none. metrics and holdout: the storage's daily_metrics and holdout rows when the
    caller has them (else they are read)."""
    from vlmvac.analysis.load import load_holdout, load_metrics
    from vlmvac.sources.world import home_for, rare_categories

    ids = {c.run_id for c in runs}
    metrics = load_metrics(storage) if metrics is None else metrics
    rows = [r for r in metrics if r["run_id"] in ids]
    again = revisits(rows)
    methods = list(dict.fromkeys(c.method for c in runs))
    per = {m: seed_means(rows, m, days) for m in methods}
    back = [r for r in rows if r["day"] in again.get(r["run_id"], ())]
    first = [r for r in rows if r["day"] not in again.get(r["run_id"], ())]
    per_back = {m: seed_means(back, m, days) for m in methods}
    sizes: dict[str, dict[str, list[float]]] = {}
    floors: dict[str, dict[str, list[float]]] = {}
    sizes_back: dict[str, dict[str, list[float]]] = {}
    floors_back: dict[str, dict[str, list[float]]] = {}
    rare: dict[str, dict[int, float | None]] = {}
    cache: dict = {}
    for c in runs:
        scored = run_scored(storage, c.run_id, days, cache)
        home = home_for(c.robot_id, c.seed, c.world)
        rare.setdefault(c.method, {})[c.seed] = rare_recall(
            scored, rare_categories(home), c.gate_threshold
        )
        scored_back = run_scored(storage, c.run_id, days, cache, again.get(c.run_id, set()))
        for table, groups in (
            (sizes, by_size(scored, c.gate_threshold)),
            (floors, by_floor(scored, c.gate_threshold)),
            (sizes_back, by_size(scored_back, c.gate_threshold)),
            (floors_back, by_floor(scored_back, c.gate_threshold)),
        ):
            for g, m in groups.items():
                table.setdefault(g, {}).setdefault(c.method, []).append(m.f1)

    def means(table: dict) -> dict:
        return {g: {m: float(np.mean(v)) for m, v in t.items()} for g, t in sorted(table.items())}

    revisit = {
        "days": {
            c.seed: sum(days[0] <= d <= days[1] for d in again.get(c.run_id, ())) for c in runs
        },
        "f1": over_seeds(per_back),
        "f1_first_visits": over_seeds({m: seed_means(first, m, days) for m in methods}),
        "paired": paired_against(per_back, reference),
        "versus_baseline": paired_over(per_back, baseline),
        "by_size": means(sizes_back),
        "by_floor": means(floors_back),
    }
    holdout = load_holdout(storage) if holdout is None else holdout
    cl = forgetting_by_run([h for h in holdout if h["run_id"] in ids])
    held: dict[str, dict[int, float]] = {}
    for c in runs:
        if c.run_id in cl:
            held.setdefault(c.method, {})[c.seed] = cl[c.run_id]["average_accuracy"]
    return {
        "paired": paired_against(per, reference),
        "versus_baseline": paired_over(per, baseline),
        # the last night's student on held-out frames of every room seen (forgetting's view)
        "paired_holdout": paired_against(held, reference),
        "by_size": means(sizes),
        "by_floor": means(floors),
        "rare_recall": rare,
        "revisit": revisit,
    }


def by_buffer_size(
    storage: StoragePath | str,
    groups: Mapping[int, Sequence],
    days: tuple[int, int],
    metrics: Sequence[Mapping] | None = None,
) -> dict:
    """`buffer_sizes` and `buffer_sizes_revisit`: per buffer size (the runs of `groups`, size ->
    RunConfigs), each method's F1 over `days` and over its revisit days, mean over seeds.
    metrics: the storage's daily_metrics rows when the caller has them (else they are read)."""
    from vlmvac.analysis.load import load_metrics

    every = load_metrics(storage) if metrics is None else metrics
    again = revisits(every)
    out: dict = {"buffer_sizes": {}, "buffer_sizes_revisit": {}}
    for size, runs in sorted(groups.items()):
        ids = {c.run_id for c in runs}
        methods = list(dict.fromkeys(c.method for c in runs))
        rows = [r for r in every if r["run_id"] in ids]
        back = [r for r in rows if r["day"] in again.get(r["run_id"], ())]
        for key, rs in (("buffer_sizes", rows), ("buffer_sizes_revisit", back)):
            out[key][str(size)] = over_seeds({m: seed_means(rs, m, days) for m in methods})
    return out


def over_seeds(per: Mapping[str, Mapping[int, float]]) -> dict[str, float | None]:
    """Each method's mean over its seeds' values (None: no seed has one)."""
    return {m: float(np.mean(list(v.values()))) if v else None for m, v in per.items()}
