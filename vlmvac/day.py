"""One operating day as plain functions, in the order data flows through them.

ingest -> gate -> query_teacher -> append_to_pool -> evaluate -> build_buffer -> fine_tune
-> evaluate_holdout -> record_metrics. `flows/day.py` wraps each step in a Prefect task;
`run_day` chains them without Prefect. Every step that writes replaces its (run, day) partition, so re-running a day
(after a crash, or on purpose) never duplicates rows.
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vlmvac.config import RunConfig
from vlmvac.frames import make_source
from vlmvac.types import Detections, Frame, Label


@dataclass
class Ingested:
    """The day's frames and the content hashes under which their images are stored."""

    frames: list[Frame]
    shas: list[str]
    has_truth: bool
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (frame name, why unreadable)


@dataclass
class Gated:
    """The student's detections (before tonight's training) and which frames go to the teacher."""

    detections: list[Detections]
    scores: np.ndarray
    queried: np.ndarray  # bool mask over the day's frames
    audited: np.ndarray  # confident frames also asked, only to score the student vs the teacher
    conf: np.ndarray | None = None  # each frame's top confidence alone
    ood: np.ndarray | None = None  # each frame's familiarity factor (1: none)


@dataclass
class Buffer:
    """Tonight's training set: frames with the teacher's labels."""

    frame_ids: list[str]
    shas: list[str]
    labels: list[Label]
    clusters: np.ndarray | None = None
    source_days: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))


@dataclass
class Trained:
    """What tonight's fine-tuning cost and where the new student is."""

    checkpoint: str
    samples: int
    steps: int
    sample_steps: int
    seconds: float
    energy_j: float
    energy_source: str


def open_pool(cfg: RunConfig):
    """The run's experience pool under the storage root."""
    from vlmvac.pool import Pool

    return Pool(cfg.storage)


def set_threads(n: int) -> int:
    """Pin torch's CPU threads (0: at most 2); oversubscribing a small CPU costs 5-10x."""
    import torch

    n = n or min(2, os.cpu_count() or 1)
    torch.set_num_threads(n)
    return n


# --- student checkpoints -------------------------------------------------------------------


def checkpoint_path(cfg: RunConfig, day: int) -> Path:
    """Where the student trained on the night after `day` is stored."""
    return cfg.storage / "checkpoints" / cfg.run_id / f"day-{day}.pt"


def _student_class(cfg: RunConfig):
    if cfg.student == "builtin":
        from vlmvac.student import BuiltinStudent

        return BuiltinStudent
    if cfg.student == "yolov8n":
        from vlmvac.student.yolo import YoloStudent

        return YoloStudent
    raise ValueError(f"unknown student {cfg.student!r}; choose builtin or yolov8n")


def base_spec(cfg: RunConfig):
    """The pretraining that makes the run's base (shared by every seed and method)."""
    from vlmvac.student.pretrain import PretrainSpec

    return PretrainSpec(
        image_size=cfg.image_size, frames=cfg.pretrain_frames, epochs=cfg.pretrain_epochs
    )


def base_dir(cfg: RunConfig) -> Path:
    """Where pretrained bases are cached."""
    return Path(cfg.base_dir) if cfg.base_dir else cfg.storage / "base"


def ensure_base(cfg: RunConfig, progress: bool = False, log=print) -> Path | None:
    """The built-in student's pretrained base, built and cached on first need (None: no base)."""
    if cfg.student != "builtin" or cfg.base != "pretrained":
        return None
    from vlmvac.student.pretrain import ensure_base as ensure

    return ensure(base_dir(cfg), base_spec(cfg), progress=progress, log=log)


def new_student(cfg: RunConfig):
    """The base student every method starts from (and cumulative restarts from each night).

    Built-in: the pretrained base with fresh suck/avoid heads, or random init (`base=scratch`).
    YOLOv8n: the user's COCO weights with a new 2-class head, else yolov8n.yaml (random init).
    """
    if cfg.student == "yolov8n":
        return _student_class(cfg)(
            weights=cfg.student_weights, image_size=cfg.image_size, device=cfg.device
        )
    cls = _student_class(cfg)
    path = ensure_base(cfg)
    if path is None:
        return cls(image_size=cfg.image_size, seed=cfg.seed)
    return cls.from_base(path, cfg.image_size, seed=cfg.seed)


def load_student(cfg: RunConfig, day: int):
    """The student trained after `day` (the base student for day 0)."""
    if day <= 0:
        return new_student(cfg)
    path = checkpoint_path(cfg, day)
    if not path.exists():
        raise FileNotFoundError(
            f"no student checkpoint for run {cfg.run_id} day {day} at {path}: run day {day} first"
        )
    if cfg.student == "yolov8n":
        return _student_class(cfg).load(path, image_size=cfg.image_size, device=cfg.device)
    return _student_class(cfg).load(path)


def save_student(student, path: Path) -> None:
    """Save atomically: a crash never leaves a half-written checkpoint."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.{os.getpid()}-{threading.get_ident()}.partial.pt")
    student.save(tmp)
    os.replace(tmp, path)


# --- the steps -----------------------------------------------------------------------------


def ingest(cfg: RunConfig, day: int) -> Ingested:
    """Load the day's frames (plus yesterday's deferred ones) and store each image once."""
    source = make_source(cfg.source, cfg.seed, cfg.frames_per_day, cfg.image_size)
    loaded = source.load_day(day)
    frames = _deferred_from(cfg, source, day - 1) + loaded.frames
    images = open_pool(cfg).images
    shas = [images.put(f.image) for f in frames]
    return Ingested(frames, shas, source.has_truth, loaded.skipped)


def _deferred_from(cfg: RunConfig, source, day: int) -> list[Frame]:
    """Frames the teacher budget deferred on `day`: they are gated (and asked) again today."""
    if day < 1:
        return []
    rows = open_pool(cfg).read(
        "experiences", "run_id = ? AND day = ? AND status = 'deferred'", [cfg.run_id, day]
    )
    wanted = set(rows.column("frame_id").to_pylist())
    return [f for f in source.load_day(day).frames if f.frame_id in wanted] if wanted else []


def gate(cfg: RunConfig, day: int, frames: list[Frame]) -> Gated:
    """Run yesterday's student; a frame goes to the teacher when no box reaches the threshold.

    With `ood_gate=familiarity` the gate compares confidence x familiarity instead, so frames
    unlike the student's training frames are asked too; detections (and so every metric) keep
    the student's own confidences.
    """
    student = load_student(cfg, day - 1)
    if frames and hasattr(student, "detect"):
        dets, ood = student.detect([f.image for f in frames])
    else:
        dets = student.predict([f.image for f in frames]) if frames else []
        ood = np.ones(len(dets), np.float32)
    conf = np.array([d.max_score for d in dets], np.float64)
    ood = np.asarray(ood, np.float64)
    scores = conf * ood if cfg.ood_gate == "familiarity" else conf
    queried = scores < cfg.gate_threshold
    draw = np.random.default_rng([cfg.seed, day, 99]).random(len(frames))
    return Gated(dets, scores, queried, ~queried & (draw < cfg.audit), conf, ood)


def make_teacher_for(cfg: RunConfig, api_key: str | None = None):
    """The run's teacher; a real (paid) teacher sits behind the reply cache under the storage root."""
    from vlmvac.teacher import make_teacher

    if cfg.teacher == "simulated":
        return make_teacher("simulated", seed=cfg.seed, error_rate=cfg.teacher_error_rate)
    kw = {
        "model": cfg.teacher_model,
        "base_url": cfg.teacher_base_url,
        "timeout_s": cfg.teacher_timeout_s,
    }
    if api_key:
        kw["api_key"] = api_key
    return make_teacher(cfg.teacher, cache_dir=cfg.storage / "teacher_cache", **kw)


def make_grounder_for(cfg: RunConfig):
    """The run's grounder (OWL-ViT weights from `grounder_model`, a local path)."""
    from vlmvac.teacher import make_grounder

    if cfg.grounder == "simulated":
        return make_grounder("simulated", seed=cfg.seed)
    return make_grounder(
        cfg.grounder, **({"model_path": cfg.grounder_model} if cfg.grounder_model else {})
    )


def query_teacher(
    cfg: RunConfig, frames: list[Frame], gated: Gated, api_key: str | None = None
) -> list:
    """Ask the teacher about the uncertain frames (within the day's query budget)."""
    from vlmvac.teacher import query_frames

    asked = [f for f, q in zip(frames, gated.queried) if q]
    audits = [f for f, a in zip(frames, gated.audited) if a]
    if not asked and not audits:
        return []
    teacher, grounder = make_teacher_for(cfg, api_key), make_grounder_for(cfg)
    kw = {"concurrency": cfg.teacher_concurrency}
    return query_frames(asked, teacher, grounder, max_queries=cfg.max_queries_per_day, **kw) + (
        query_frames(audits, teacher, grounder, **kw) if audits else []
    )


def _keys(cfg: RunConfig, day: int) -> dict:
    return {"run_id": cfg.run_id, "method": cfg.method, "seed": cfg.seed, "day": day}


def append_to_pool(cfg: RunConfig, day: int, ing: Ingested, gated: Gated, results: list) -> dict:
    """Write the day's frames and the teacher's answers to the pool (replacing that day)."""
    pool = open_pool(cfg)
    keys = _keys(cfg, day)
    by_id = {r.frame_id: r for r in results}
    frame_rows = []
    n = len(ing.frames)
    conf = gated.scores if gated.conf is None else gated.conf
    ood = np.ones(n) if gated.ood is None else gated.ood
    for i, (f, sha, score, q) in enumerate(zip(ing.frames, ing.shas, gated.scores, gated.queried)):
        r = by_id.get(f.frame_id)
        d = gated.detections[i]
        frame_rows.append(
            {
                **keys,
                "frame_id": f.frame_id,
                "image_sha": sha,
                "height": int(f.image.shape[0]),
                "width": int(f.image.shape[1]),
                "room": f.room,
                "source": cfg.source,
                "gate_score": float(score),
                "conf_score": float(conf[i]),
                "ood_factor": float(ood[i]),
                "pred_boxes": np.asarray(d.boxes, np.float32).reshape(-1).tolist(),
                "pred_scores": np.asarray(d.scores, np.float32).reshape(-1).tolist(),
                "pred_classes": np.asarray(d.classes, np.int64).reshape(-1).tolist(),
                "queried": bool(q) and (r is None or r.status != "deferred"),
                "deferred": r is not None and r.status == "deferred",
                "error": None,
            }
        )
    for name, reason in ing.skipped:  # unreadable frames are recorded, not lost silently
        frame_rows.append(
            {
                **keys,
                "frame_id": name,
                "image_sha": None,
                "height": 0,
                "width": 0,
                "room": None,
                "source": cfg.source,
                "gate_score": float("nan"),
                "queried": False,
                "deferred": False,
                "error": reason,
            }
        )
    sha_of = {f.frame_id: s for f, s in zip(ing.frames, ing.shas)}
    audit_ids = {f.frame_id for f, a in zip(ing.frames, gated.audited) if a}
    exp_rows = [
        {**_experience_row(keys, r, sha_of[r.frame_id]), "audit": r.frame_id in audit_ids}
        for r in results
    ]
    pool.write_day("frames", cfg.run_id, day, frame_rows)
    pool.write_day("experiences", cfg.run_id, day, exp_rows)
    statuses = [r.status for r in results if r.frame_id not in audit_ids]
    return {
        "audits": len(audit_ids),
        "frames": len(ing.frames),
        "skipped": len(ing.skipped),
        "queries": sum(s not in ("deferred",) for s in statuses),
        "deferred": statuses.count("deferred"),
        "parse_errors": statuses.count("parse_error"),
        "failed": statuses.count("failed"),
    }


def _experience_row(keys: dict, r, sha: str) -> dict:
    lab = r.label
    return {
        **keys,
        "frame_id": r.frame_id,
        "image_sha": sha,
        "status": r.status,
        "raw_answer": r.raw,
        "error": r.error,
        "item": lab.item if lab else None,
        "action": lab.action if lab else None,
        "count": int(lab.count) if lab else None,
        "floor": lab.floor if lab else None,
        "boxes": lab.boxes.astype(np.float32).reshape(-1).tolist() if lab else [],
        "classes": lab.classes.astype(np.int64).tolist() if lab else [],
        "embedding": None,
        "model": r.model,
        "prompt_version": r.prompt_version,
        "latency_s": float(r.latency_s),
        "prompt_tokens": int(r.prompt_tokens),
        "completion_tokens": int(r.completion_tokens),
        "cached": bool(r.cached),
    }


def evaluate(cfg: RunConfig, day: int, ing: Ingested, gated: Gated, results: list) -> dict:
    """F1 of the student that gated the day's new frames, i.e. before tonight's training.

    Against the world's true labels on every new frame (when the source has truth), and against
    the teacher's labels on the new frames the teacher labelled (as the paper did with GPT-4o).
    Frames carried over from yesterday's deferred queue are not scored again.
    """
    from vlmvac.metrics import evaluate as prf1
    from vlmvac.metrics import evaluate_paper

    out: dict = {}
    index = {f.frame_id: i for i, f in enumerate(ing.frames) if f.day == day}
    if ing.has_truth and index:
        m = prf1(
            [gated.detections[i] for i in index.values()],
            [ing.frames[i].truth for i in index.values()],
            conf=cfg.gate_threshold,
        )
        out.update(f1=m.f1, precision=m.precision, recall=m.recall)
    ok = [r for r in results if r.status == "ok" and r.label is not None and r.frame_id in index]
    if ok:
        # Queried frames are all labelled; confident ones only as an audit sample, so they count
        # 1/fraction each: the estimate is for the whole day, not for the uncertain frames alone.
        audited = {f.frame_id for f, a in zip(ing.frames, gated.audited) if a}
        args = ([gated.detections[index[r.frame_id]] for r in ok], [r.label for r in ok])
        kw = {
            "conf": cfg.gate_threshold,
            "weights": [1.0 / cfg.audit if r.frame_id in audited else 1.0 for r in ok],
        }
        m = prf1(*args, **kw)
        out.update(f1_teacher=m.f1, precision_teacher=m.precision, recall_teacher=m.recall)
        m = evaluate_paper(*args, **kw)
        out.update(f1_paper=m.f1, precision_paper=m.precision, recall_paper=m.recall)
    return out


def _label_from_row(row: dict) -> Label:
    boxes = np.asarray(row["boxes"] or [], np.float32).reshape(-1, 4)
    return Label(
        row["item"],
        row["action"],
        int(row["count"]),
        row["floor"],
        boxes,
        np.asarray(row["classes"] or [], np.int64),
    )


def embedder_for(cfg: RunConfig):
    """The run's answer embedder; OpenAI embeddings are cached under the storage root."""
    from vlmvac.embed import make_embedder

    if cfg.embedder == "openai":
        return make_embedder(
            "openai",
            model=cfg.embedder_model,
            base_url=cfg.teacher_base_url,
            cache_dir=str(cfg.storage / "embed_cache"),
        )
    return make_embedder(cfg.embedder)


def embed_day(cfg: RunConfig, day: int) -> int:
    """Embed the day's teacher answers (item, action, count, floor) into the pool."""
    from vlmvac.embed import answer_text

    pool = open_pool(cfg)
    table = pool.read("experiences", "run_id = ? AND day = ?", [cfg.run_id, day])
    rows = table.to_pylist()
    ok = [r for r in rows if r["status"] == "ok"]
    if ok:
        texts = [answer_text(r["item"], r["action"], r["count"], r["floor"]) for r in ok]
        unique = list(dict.fromkeys(texts))  # answers repeat a lot: embed each wording once
        vecs = dict(zip(unique, embedder_for(cfg).embed(unique)))
        for r, t in zip(ok, texts):
            r["embedding"] = vecs[t].tolist()
        pool.write_day("experiences", cfg.run_id, day, rows)
    return len(ok)


def _features(cfg: RunConfig, kind: str | None, rows: list[dict]) -> np.ndarray:
    """What a clustering strategy clusters: answer embeddings or image features of each row."""
    if kind == "language" and rows:
        return np.asarray([r["embedding"] for r in rows], np.float32)
    if kind == "image" and rows:
        from vlmvac.features import make_image_features

        images = open_pool(cfg).images
        return make_image_features(cfg.image_features).extract(
            [images.get(r["image_sha"]) for r in rows]
        )
    return np.zeros((len(rows), 0), np.float32)


def build_buffer(cfg: RunConfig, day: int) -> Buffer:
    """Pick tonight's training frames with the run's strategy and record them in the pool."""
    from vlmvac.replay import Candidates, make_strategy

    strategy = make_strategy(cfg.method, cfg.buffer_size, cfg.n_clusters)
    embed_day(cfg, day)  # every run embeds its answers: the pool stays queryable by meaning
    pool = open_pool(cfg)
    rows = pool.read(
        "experiences",
        "run_id = ? AND day <= ? AND status = 'ok' AND NOT coalesce(audit, false)",
        [cfg.run_id, day],
    ).to_pylist()
    cands = Candidates(
        [r["frame_id"] for r in rows],
        np.asarray([r["day"] for r in rows], np.int64),
        _features(cfg, strategy.features, rows),
        [f"{r['item']} | {r['floor']}" for r in rows],
    )
    sel = strategy.select(cands, day, cfg.seed)
    chosen = [rows[i] for i in sel.index]
    buf = Buffer(
        [r["frame_id"] for r in chosen],
        [r["image_sha"] for r in chosen],
        [_label_from_row(r) for r in chosen],
        sel.cluster,
        np.asarray([r["day"] for r in chosen], np.int64),
    )
    keys = _keys(cfg, day)
    pool.write_day(
        "buffer",
        cfg.run_id,
        day,
        [
            {
                **keys,
                "frame_id": fid,
                "image_sha": sha,
                "cluster": None if buf.clusters is None else int(buf.clusters[i]),
                "source_day": int(buf.source_days[i]),
            }
            for i, (fid, sha) in enumerate(zip(buf.frame_ids, buf.shas))
        ],
    )
    return buf


def fine_tune(cfg: RunConfig, day: int, buf: Buffer, progress: bool = False) -> Trained:
    """Train tonight's student on the buffer (warm or from the base model) and measure energy."""
    from vlmvac.energy import EnergyMeter
    from vlmvac.replay import make_strategy

    strategy = make_strategy(cfg.method, cfg.buffer_size, cfg.n_clusters)
    student = load_student(cfg, day - 1) if strategy.warm_start else new_student(cfg)
    images = open_pool(cfg).images
    imgs = [images.get(s) for s in buf.shas]
    steps = sample_steps = 0
    seconds = 0.0
    import torch

    clock = "thread" if torch.get_num_threads() == 1 else "process"
    with EnergyMeter(idle_seconds=cfg.energy_idle_s, cpu_clock=clock) as meter:
        if imgs:
            stats = student.fit(
                imgs,
                buf.labels,
                epochs=cfg.epochs,
                max_seconds=cfg.max_train_seconds,
                seed=cfg.seed * 1000 + day,
                progress=progress,
            )
            steps, sample_steps, seconds = stats.steps, stats.sample_steps, stats.seconds
    path = checkpoint_path(cfg, day)
    save_student(student, path)
    return Trained(str(path), len(imgs), steps, sample_steps, seconds, meter.joules, meter.source)


def evaluate_holdout(cfg: RunConfig, day: int, trained: Trained) -> list[dict]:
    """F1 of tonight's student on a fixed held-out set of every room seen so far (forgetting)."""
    if cfg.holdout_frames <= 0 or cfg.source != "world":
        return []
    from vlmvac.metrics import evaluate as prf1
    from vlmvac.world import make_frames, room_for_day

    student = load_student(cfg, day)
    rows = []
    for room in dict.fromkeys(room_for_day(d) for d in range(1, day + 1)):
        frames = make_frames(
            cfg.seed, room, cfg.holdout_frames, cfg.image_size, tag=f"holdout-{room}"
        )
        m = prf1(
            student.predict([f.image for f in frames]),
            [f.truth for f in frames],
            conf=cfg.gate_threshold,
        )
        rows.append(
            {
                **_keys(cfg, day),
                "room": room,
                "frames": len(frames),
                "f1": m.f1,
                "precision": m.precision,
                "recall": m.recall,
            }
        )
    open_pool(cfg).write_day("holdout_metrics", cfg.run_id, day, rows)
    return rows


def record_metrics(
    cfg: RunConfig,
    day: int,
    ing: Ingested,
    counts: dict,
    scores: dict,
    trained: Trained,
    stage_seconds: dict[str, float],
) -> dict:
    """Write the day's row of `daily_metrics` (replacing a previous run of the same day)."""
    from datetime import datetime, timezone

    room = ing.frames[0].room if ing.frames else None
    row = {
        **_keys(cfg, day),
        "room": room,
        "f1": scores.get("f1"),
        "precision": scores.get("precision"),
        "recall": scores.get("recall"),
        "f1_teacher": scores.get("f1_teacher"),
        "precision_teacher": scores.get("precision_teacher"),
        "recall_teacher": scores.get("recall_teacher"),
        "f1_paper": scores.get("f1_paper"),
        "precision_paper": scores.get("precision_paper"),
        "recall_paper": scores.get("recall_paper"),
        "failed": counts["failed"],
        "frames": counts["frames"],
        "skipped": counts["skipped"],
        "queries": counts["queries"],
        "deferred": counts["deferred"],
        "audits": counts["audits"],
        "parse_errors": counts["parse_errors"],
        "train_samples": trained.samples,
        "train_steps": trained.steps,
        "train_sample_steps": trained.sample_steps,
        "train_seconds": trained.seconds,
        "energy_j": trained.energy_j,
        "energy_source": trained.energy_source,
        "wall_seconds": float(sum(stage_seconds.values())),
        "stage_seconds": json.dumps({k: round(v, 3) for k, v in stage_seconds.items()}),
        "created_at": datetime.now(timezone.utc),
    }
    pool = open_pool(cfg)
    pool.write_day("daily_metrics", cfg.run_id, day, [row])
    from vlmvac.pool import refresh_catalog

    refresh_catalog(cfg.storage)
    return row


def register_run(cfg: RunConfig) -> None:
    """Record the run's configuration (so `serve` and `report` can find it)."""
    from datetime import datetime, timezone

    open_pool(cfg).write_day(
        "runs",
        cfg.run_id,
        0,
        [
            {
                **_keys(cfg, 0),
                "config_json": json.dumps(cfg.to_dict()),
                "created_at": datetime.now(timezone.utc),
            }
        ],
    )


def _direct(name: str, fn):
    return fn


def run_config(storage: Path, run_id: str) -> RunConfig:
    """The configuration a run was registered with (its storage root is the one given)."""
    rows = open_pool(RunConfig(storage=storage)).read("runs", "run_id = ?", [run_id]).to_pylist()
    if not rows:
        raise LookupError(f"no run {run_id!r} under {storage}")
    return RunConfig.from_dict({**json.loads(rows[-1]["config_json"]), "storage": storage})


def run_day(cfg: RunConfig, day: int, progress: bool = False, step=_direct) -> dict:
    """Run one operating day; returns its `daily_metrics` row.

    `step(name, fn)` returns the callable that runs step `name`; the default calls `fn` itself,
    `flows.day.operating_day` passes its Prefect tasks, so both run the very same chain.
    """
    t: dict[str, float] = {}

    def run(name, fn, *args):
        t0 = time.perf_counter()
        out = step(name, fn)(*args)
        t[name] = time.perf_counter() - t0
        return out

    set_threads(cfg.threads)
    register_run(cfg)
    ing = run("ingest", ingest, cfg, day)
    gated = run("gate", gate, cfg, day, ing.frames)
    results = run("query_teacher", query_teacher, cfg, ing.frames, gated)
    counts = run("append_to_pool", append_to_pool, cfg, day, ing, gated, results)
    scores = run("evaluate", evaluate, cfg, day, ing, gated, results)
    buf = run("build_buffer", build_buffer, cfg, day)
    trained = run("fine_tune", fine_tune, cfg, day, buf, progress)
    run("evaluate_holdout", evaluate_holdout, cfg, day, trained)
    return step("record_metrics", record_metrics)(cfg, day, ing, counts, scores, trained, t)


def day_done(cfg: RunConfig, day: int) -> bool:
    """Whether the day finished: its metrics row and its student checkpoint both exist."""
    if not checkpoint_path(cfg, day).exists():
        return False
    rows = open_pool(cfg).read("daily_metrics", "run_id = ? AND day = ?", [cfg.run_id, day])
    return rows.num_rows > 0


def next_day(cfg: RunConfig) -> int:
    """The first day of the run that has not finished (days run in order)."""
    day = 1
    while day_done(cfg, day):
        day += 1
    return day
