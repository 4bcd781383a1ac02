"""The paper's Table I as one model, built once from `daily_metrics` rows.

`TableOne.build` averages each method over the day window and the seeds; `grid` gives the cells
of any choice of columns to the text, markdown and HTML renderers, `cell` and `pm` write each
cell for all of them, and `to_json` the machine-readable table of `vlmvac reproduce --format
json`.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vlmvac.analysis.forgetting import forgetting_by_run
from vlmvac.config import DEFAULT_ROBOT

BLOCKS = ((1, 3), (4, 6), (7, 9))
# The paper's Table I (VLM-Vac, ICRA 2025): F1 over days 4-9 and the GPU energy relative to
# cumulative learning (replay used 47% of its energy).
PAPER_F1 = {"replay": 0.913, "cumulative": 0.930, "naive": 0.239}
PAPER_WORLD = "paper"  # the only world whose runs the paper's numbers describe
FLEET_HOMES = "paper-fleet"  # the paper's world with other robots' homes in the table
EVAL_DAYS = (4, 9)  # the paper's Table I window
MISSING = "-"  # a cell with no value, in every rendering

# Each column's header by key ({lo}-{hi}: the day window).
HEADERS = {
    "method": "method",
    "seeds": "seeds",
    "days": "days",
    "f1": "F1 d{lo}-{hi}",
    "f1_paper": "F1 paper-metric",
    "f1_reported": "F1 reported",
    "energy_j_per_day": "energy J/day",
    "energy_source": "source",
    "train_sample_steps": "sample-steps",
    "train_seconds": "train s",
    "query_pct": "query % ",
    "forgetting": "forgetting",
    "bwt": "BWT",
    "holdout_f1": "holdout F1",
}
# Every column of Table I, in order (the markdown page shows fewer).
COLUMNS = (
    "method",
    "seeds",
    "f1",
    "f1_paper",
    "f1_reported",
    "energy_j_per_day",
    "energy_source",
    "train_sample_steps",
    "train_seconds",
    "query_pct",
    "forgetting",
    "bwt",
    "holdout_f1",
)
# The columns with a spread across seeds, and the field that holds it.
SPREAD = {"f1": "f1_std", "f1_paper": "f1_paper_std"}
STD_HEADER = "+-std"
# What the F1 columns measure, for Table I's caption: (column, its name there, the words).
LEGEND = (
    ("f1", "F1", "micro, vs the world's truth, at conf 0.9, before the night's training"),
    (
        "f1_paper",
        "F1 paper-metric",
        "at conf 0.9 exactly, greedy matching by score, P and R averaged over the two classes, "
        "vs the teacher's labels",
    ),
    ("f1_reported", "F1 reported", "the F1 the VLM-Vac paper reports (ICRA 2025)"),
)


def eval_window(rows: list[dict], paper: tuple[int, int] = EVAL_DAYS) -> tuple[int, int]:
    """The days Table I averages: the paper's 4-9 for its 9 days, days 4 to the last for longer
    runs (the large world's 30), every day run so far before day 4."""
    if not rows:
        return (1, 1)
    first, last = min(r["day"] for r in rows), max(r["day"] for r in rows)
    if last < paper[0]:
        return (first, last)
    return (paper[0], max(paper[1], last))


def query_blocks(last_day: int) -> tuple[tuple[int, int], ...]:
    """The days each query-share column covers: the paper's 1-3, 4-6, 7-9 up to day 9, thirds of
    a longer run (1-10, 11-20, 21-30 for the large world's 30 days)."""
    if last_day <= BLOCKS[-1][1]:
        return BLOCKS
    cuts = [round(last_day * k / 3) for k in range(4)]
    return tuple((cuts[k] + 1, cuts[k + 1]) for k in range(3))


def missing(v: object) -> bool:
    """True for None and NaN: a value Table I has not got."""
    return v is None or (isinstance(v, float) and math.isnan(v))


def cell(v: object) -> str:
    """A cell as every renderer writes it: MISSING for None and NaN, a float to 3 decimals (whole
    from 100 on), anything else as `str`; each renderer escapes it for its medium."""
    if v is None:
        return MISSING
    if isinstance(v, float):
        if math.isnan(v):
            return MISSING
        return f"{v:.3f}" if abs(v) < 100 else f"{v:.0f}"
    return str(v)


def pm(mean: float | None, std: float | None) -> str:
    """`mean ± std` to 3 decimals; the mean alone without a spread; MISSING without a mean."""
    if missing(mean):
        return MISSING
    return f"{mean:.3f}" if missing(std) else f"{mean:.3f} ± {std:.3f}"


def mean_std(values: Sequence) -> tuple[float, float]:
    """Mean and sample std of the values that are not None/NaN (NaN when there are none)."""
    v = np.asarray([x for x in values if not missing(x)], np.float64)
    if not len(v):
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def _seed_mean(rows: list[dict], seed: int, key: str, days: tuple[int, int]) -> float | None:
    """Mean of `key` over one seed's days in [lo, hi], None when no such value exists."""
    vals = [r.get(key) for r in rows if r["seed"] == seed and days[0] <= r["day"] <= days[1]]
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals else None


def _over_seeds(rows: list[dict], seeds: list[int], key: str, days: tuple[int, int]) -> tuple:
    """Mean and std across seeds of each seed's mean of `key` over the days."""
    return mean_std([_seed_mean(rows, s, key, days) for s in seeds])


# The teacher's scorecard columns of `daily_metrics` and their names in Table I's JSON.
TEACHER_COLUMNS = {
    "teacher_f1": "f1_vs_truth",
    "teacher_box_iou": "box_iou_median",
    "teacher_naming_inconsistency": "naming_inconsistency",
    "teacher_hallucination": "hallucination",
}


@dataclass(frozen=True)
class TeacherSummary:
    """The runs' teacher and its labels scored against the truth, over every day of the runs.

    Each value is the mean of a `teacher_*` column over days 1 to the last day of every run in
    the table (not only Table I's window: the teacher labels every day), each day weighted by the
    answers it scored (queries plus audits), a plain mean where no day has a count; None where
    every day's column is null (a real teacher on frames without truth).
    """

    teacher: str | None  # the backend (simulated, openai); None when no run's config was found
    profile: str | None  # the simulated teacher's error profile; None for another teacher
    error_scale: float | None
    days: tuple[int, int]
    f1_vs_truth: float | None
    box_iou_median: float | None  # the weighted mean of each day's median box IoU
    naming_inconsistency: float | None
    hallucination: float | None

    @property
    def known(self) -> bool:
        """Whether there is anything to say: a teacher named by the configs, or a scored day."""
        return self.teacher is not None or any(
            not missing(getattr(self, k)) for k in TEACHER_COLUMNS.values()
        )

    def words(self) -> str:
        """Table I's caption of the teacher: "teacher: simulated, profile default; its labels
        score F1 0.812 vs truth, box IoU median 0.790"."""
        who = self.teacher or "unknown"
        if self.profile is not None:
            who += f", profile {self.profile}"
            if self.error_scale is not None and self.error_scale != 1.0:
                who += f" x{self.error_scale:g}"
        if missing(self.f1_vs_truth):
            return f"teacher: {who}; its labels are not scored (frames without truth)"
        iou = "" if missing(self.box_iou_median) else f", box IoU median {self.box_iou_median:.3f}"
        days = f"days {self.days[0]}-{self.days[1]}"
        return f"teacher: {who}; its labels score F1 {self.f1_vs_truth:.3f} vs truth{iou} ({days})"

    def to_json(self) -> dict:
        """The `teacher` object of `vlmvac reproduce --format json`."""

        def clean(v):
            return None if missing(v) else round(v, 4)

        return {
            "teacher": self.teacher,
            "profile": self.profile,
            "error_scale": self.error_scale,
            "days": list(self.days),
            **{k: clean(getattr(self, k)) for k in TEACHER_COLUMNS.values()},
        }


def _setup(setups: dict[str, dict], ids: set[str], key: str) -> str | float | None:
    """The runs' common value of config field `key` ("a,b" when they differ; None: unknown)."""
    vals = sorted({str(setups[i][key]) for i in ids if i in setups and key in setups[i]})
    return ",".join(vals) if vals else None


def teacher_summary(metrics: list[dict], setups: dict[str, dict] | None = None) -> TeacherSummary:
    """The `TeacherSummary` of `daily_metrics` rows; `setups` maps a run id to its config (the
    `runs` table's config_json), which names the teacher and its profile."""
    setups = setups or {}
    ids = {r["run_id"] for r in metrics}
    teacher = _setup(setups, ids, "teacher")
    profiled = _setup(setups, ids, "teacher_has_profile") == "True"  # stored by the run's day
    profile = _setup(setups, ids, "teacher_profile") if profiled else None
    scale = _setup(setups, ids, "teacher_error_scale") if profiled else None
    values = {}
    for col, name in TEACHER_COLUMNS.items():
        rs = [r for r in metrics if not missing(r.get(col))]
        w = np.array([(r.get("queries") or 0) + (r.get("audits") or 0) for r in rs], np.float64)
        v = np.array([r[col] for r in rs], np.float64)
        if not len(v):
            values[name] = None
        elif w.sum() > 0:
            values[name] = float(np.average(v, weights=w))
        else:
            values[name] = float(v.mean())
    days = [r["day"] for r in metrics]
    return TeacherSummary(
        teacher=teacher,
        profile=profile,
        error_scale=float(scale) if scale is not None and "," not in scale else None,
        days=(min(days, default=1), max(days, default=1)),
        **values,
    )


@dataclass(frozen=True)
class MethodRow:
    """One method's line of Table I: means over the window, spreads across seeds."""

    method: str
    seeds: int
    days: int  # the last day any of its runs reached
    f1: float  # micro F1 against the world's truth
    f1_std: float
    f1_paper: float  # the paper's metric: P and R averaged over the classes, vs the teacher
    f1_paper_std: float
    f1_teacher: float
    f1_reported: float | None  # the F1 the paper reports for this method, in its world only
    energy_j_per_day: float
    energy_source: str
    train_sample_steps: int
    train_seconds: float
    query_pct: tuple[float, ...]  # the share of frames sent to the teacher, per query block
    forgetting: float
    bwt: float
    holdout_f1: float


@dataclass(frozen=True)
class TableOne:
    """Table I: one row per method, with the day window and query blocks it was built over."""

    window: tuple[int, int]
    query_blocks: tuple[tuple[int, int], ...]
    rows: tuple[MethodRow, ...]
    world: str = PAPER_WORLD
    teacher: TeacherSummary | None = None

    @classmethod
    def build(
        cls,
        metrics: list[dict],
        window: tuple[int, int] | None = None,
        holdout: list[dict] | None = None,
        world: str = PAPER_WORLD,
        setups: dict[str, dict] | None = None,
    ) -> TableOne:
        """Table I of `daily_metrics` rows over `window` (default: `eval_window`), with
        forgetting and backward transfer from `holdout_metrics` rows (mean over runs) and the
        teacher's scorecard (`teacher_summary`, its name from `setups`: run id -> config)."""
        window = tuple(window or eval_window(metrics))
        robots = {r.get("robot_id") or DEFAULT_ROBOT for r in metrics}
        if world == PAPER_WORLD and robots - {DEFAULT_ROBOT}:
            world = FLEET_HOMES  # past robot-0, each robot lives in a home of its own draw
        cl = forgetting_by_run(holdout) if holdout else {}
        blocks = query_blocks(max((r["day"] for r in metrics), default=1))
        by_method: dict[str, list[dict]] = defaultdict(list)
        for r in metrics:
            by_method[r["method"]].append(r)
        out = []
        for method, rs in by_method.items():
            seeds = sorted({r["seed"] for r in rs})
            shares = []
            for a, b in blocks:
                sel = [r for r in rs if a <= r["day"] <= b]
                frames = sum(r["frames"] for r in sel)
                shares.append(100.0 * sum(r["queries"] for r in sel) / frames if frames else np.nan)
            runs = [cl[r] for r in sorted({r["run_id"] for r in rs}) if r in cl]
            f1, f1_std = _over_seeds(rs, seeds, "f1", window)
            f1p, f1p_std = _over_seeds(rs, seeds, "f1_paper", window)
            out.append(
                MethodRow(
                    method=method,
                    seeds=len(seeds),
                    days=max(r["day"] for r in rs),
                    f1=f1,
                    f1_std=f1_std,
                    f1_paper=f1p,
                    f1_paper_std=f1p_std,
                    f1_teacher=_over_seeds(rs, seeds, "f1_teacher", window)[0],
                    f1_reported=PAPER_F1.get(method) if world == PAPER_WORLD else None,
                    energy_j_per_day=float(np.mean([r["energy_j"] for r in rs])),
                    energy_source=",".join(sorted({r["energy_source"] for r in rs})),
                    train_sample_steps=int(sum(r["train_sample_steps"] for r in rs) / len(seeds)),
                    train_seconds=float(sum(r["train_seconds"] for r in rs) / len(seeds)),
                    query_pct=tuple(shares),
                    forgetting=mean_std([c["forgetting"] for c in runs])[0],
                    bwt=mean_std([c["bwt"] for c in runs])[0],
                    holdout_f1=mean_std([c["average_accuracy"] for c in runs])[0],
                )
            )
        return cls(window, blocks, tuple(out), world, teacher_summary(metrics, setups))

    def row(self, method: str) -> MethodRow:
        """The row of `method` (KeyError when the table has none)."""
        for r in self.rows:
            if r.method == method:
                return r
        raise KeyError(method)

    def grid(self, keys: Sequence[str], joined: bool) -> tuple[list[tuple[str, str]], list[list]]:
        """The (key, header) of each column and each row's cells, in `keys`' order.

        joined: a spread column is one `pm` cell; otherwise its std is a column of its own.
        `query_pct` is one column per query block; `f1_reported` is left out beyond the paper's
        world, whose numbers it is.
        """
        lo, hi = self.window
        cols: list[tuple[str, str]] = []
        for key in keys:
            if key == "f1_reported" and self.world != PAPER_WORLD:
                continue
            if key == "query_pct":
                for k, (a, b) in enumerate(self.query_blocks):
                    cols.append((key, f"{HEADERS[key] if k == 0 else ''}d{a}-{b}"))
                continue
            cols.append((key, HEADERS[key].format(lo=lo, hi=hi)))
            if key in SPREAD and not joined:
                cols.append((SPREAD[key], STD_HEADER))
        body = []
        for r in self.rows:
            cells, blocks = [], iter(r.query_pct)
            for key, _ in cols:
                if key == "query_pct":
                    cells.append(next(blocks))
                elif key in SPREAD and joined:
                    cells.append(pm(getattr(r, key), getattr(r, SPREAD[key])))
                else:
                    cells.append(getattr(r, key))
            body.append(cells)
        return cols, body

    def legend(self) -> str:
        """What the F1 columns measure ("F1: micro, vs the world's truth, ...; ...")."""
        shown = [(n, w) for k, n, w in LEGEND if k != "f1_reported" or self.world == PAPER_WORLD]
        return "; ".join(f"{name}: {words}" for name, words in shown)

    def caption(self) -> str:
        """Table I's caption in every rendering: the F1 legend, then the teacher's scorecard."""
        if self.teacher is None or not self.teacher.known:
            return self.legend()
        return f"{self.legend()}. {self.teacher.words()}"

    def to_json(self, seeds: Sequence[int]) -> dict:
        """The machine-readable Table I of `vlmvac reproduce --format json`: `f1_paper_metric` is
        the paper's metric as measured here, `f1_reported` the paper's own number (its world
        only), `teacher` the teacher's scorecard (`TeacherSummary.to_json`)."""

        def clean(v):
            return None if missing(v) else round(v, 4)

        methods = {}
        for r in self.rows:
            m = {
                "f1": clean(r.f1),
                "f1_std": clean(r.f1_std),
                "f1_paper_metric": clean(r.f1_paper),
                "f1_paper_metric_std": clean(r.f1_paper_std),
            }
            if self.world == PAPER_WORLD:
                m["f1_reported"] = r.f1_reported
            methods[r.method] = {
                **m,
                "sample_steps": r.train_sample_steps,
                "energy_j_per_day": clean(r.energy_j_per_day),
                "energy_source": r.energy_source,
                "query_pct": [clean(v) for v in r.query_pct],
                "query_pct_days": [list(b) for b in self.query_blocks],
                "forgetting": clean(r.forgetting),
                "bwt": clean(r.bwt),
                "holdout_f1": clean(r.holdout_f1),
            }
        out = {"protocol": self.world, "seeds": list(seeds), "methods": methods}
        if self.teacher is not None:
            out["teacher"] = self.teacher.to_json()
        return out
