"""One operating day, in the order data flows through it.

ingest -> gate -> query_teacher -> append_to_pool -> evaluate -> build_buffer -> fine_tune
-> evaluate_holdout -> record_metrics. Each step is a method of `Day`, which holds the run's
config, its backends and the seconds each step took. `Day.run(cfg, day)` is how a day runs: it
chains them in plain Python; the `operating-day` flow (`flows/day.py`) calls the same methods as
Prefect tasks. Data only moves forward: each step gets what it needs from the steps before it.
Every step that writes replaces its (run, day) partition, so re-running a day (after a crash, or
on purpose) never duplicates rows.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from vlmvac.config import RunConfig
from vlmvac.embed import answer_text
from vlmvac.metrics.detection import evaluate as prf1
from vlmvac.metrics.detection import evaluate_paper
from vlmvac.metrics.energy import EnergyMeter
from vlmvac.metrics.teacher import empty_columns, teacher_scorecard
from vlmvac.pipeline.backends import (
    Backends,
    audit_share,
    build_backends,
    check,
    has_truth,
    report_traits,
    resolve,
)
from vlmvac.pipeline.features import clustered, uncertainty
from vlmvac.pipeline.records import Buffer, Counts, Gated, Ingested, Scores, Trained
from vlmvac.pipeline.runs import check_unchanged, record_run
from vlmvac.pool import refresh_catalog, rows
from vlmvac.replay import Candidates
from vlmvac.replay.trust import TrustAll
from vlmvac.sources import NoFramesDecoded
from vlmvac.sources.world import home_for, make_frames
from vlmvac.student import checkpoint_path, load_student, make_student, save_student
from vlmvac.student.cores import set_threads
from vlmvac.teacher.base import Status, TeacherResult, unavailable
from vlmvac.teacher.query import query_frames
from vlmvac.types import Detections, Frame

if TYPE_CHECKING:
    from vlmvac.student.base import Student

__all__ = ["Buffer", "Counts", "Day", "Gated", "Ingested", "Scores", "Trained"]

F = TypeVar("F", bound=Callable[..., Any])
log = logging.getLogger(__name__)


def _timed(step: F) -> F:
    """Record how long the step took in its day's `seconds`, under the step's name."""

    @functools.wraps(step)
    def timed(self: Day, *args: Any, **kw: Any) -> Any:
        t0 = time.perf_counter()
        out = step(self, *args, **kw)
        self.seconds[step.__name__] = time.perf_counter() - t0
        return out

    return timed  # type: ignore[return-value]


@dataclass
class Day:
    """One operating day of one run: its config, its backends and each step's seconds."""

    cfg: RunConfig
    day: int
    backends: Backends
    progress: bool = False
    seconds: dict[str, float] = field(default_factory=dict)

    @classmethod
    def start(
        cls,
        cfg: RunConfig,
        day: int,
        backends: Backends | None = None,
        progress: bool = False,
        restart: bool = False,
    ) -> Day:
        """Pin torch's threads, build the backends (unless given) and check the run's stored
        settings (`restart`: day 1 of redoing every day, so other settings may replace them).

        The settings are recorded with the day's first rows (`append_to_pool`), so a day that
        fails before them (a student that does not load, a refusing teacher) leaves them as
        they were."""
        set_threads(cfg.threads)
        cfg = check(cfg) if backends is None else resolve(cfg)
        backends = backends or build_backends(cfg)
        if not restart:
            check_unchanged(cfg, backends.pool, day)
        return cls(cfg, day, backends, progress)

    @property
    def keys(self) -> dict:
        """The key columns of the day's rows."""
        cfg = self.cfg
        return rows.run_keys(cfg.run_id, cfg.method, cfg.seed, self.day, cfg.robot_id)

    @classmethod
    def run(
        cls,
        cfg: RunConfig,
        day: int,
        backends: Backends | None = None,
        progress: bool = False,
        restart: bool = False,
    ) -> dict:
        """Run day `day` of the run `cfg`: every step in order, in plain Python; the day's
        `daily_metrics` row. backends: fakes for tests; progress: draw epoch and teacher bars."""
        d = cls.start(cfg, day, backends, progress, restart)
        ing = d.ingest()
        gated = d.gate(ing)
        results = d.query_teacher(ing, gated)
        counts = d.append_to_pool(ing, gated, results)
        scores = d.evaluate(ing, gated, results)
        buf = d.build_buffer(gated.student)
        trained = d.fine_tune(buf, gated.student)
        d.evaluate_holdout(trained)
        return d.record_metrics(ing, counts, scores, trained)

    @_timed
    def ingest(self) -> Ingested:
        """Load the day's frames (after yesterday's deferred ones) and store each image once."""
        source, images = self.backends.source, self.backends.pool.images
        loaded = source.load_day(self.day)
        if loaded.skipped and not loaded.frames:
            name, why = loaded.skipped[0]
            raise NoFramesDecoded(
                f"{self.cfg.run_id} day {self.day}: none of its {len(loaded.skipped)} frame "
                f"file(s) could be read (first: {name}: {why}); nothing was written and the "
                "day is not done: fix the source and run it again"
            )
        frames = self._deferred() + loaded.frames
        return Ingested(
            frames, [images.put(f.image) for f in frames], source.has_truth, loaded.skipped
        )

    def _deferred(self) -> list[Frame]:
        """Frames the teacher budget deferred yesterday, from the image store: gated again today."""
        if self.day < 2:
            return []
        pool, source = self.backends.pool, self.backends.source
        stored = pool.read("frames", run_id=self.cfg.run_id, day=self.day - 1).to_pylist()
        found = [r for r in stored if r["deferred"]]
        return [
            Frame(
                r["frame_id"],
                pool.images.get(r["image_sha"]),
                self.day - 1,
                r["room"],
                source.truth(r["frame_id"]) if source.has_truth else None,
            )
            for r in found
        ]

    @_timed
    def gate(self, ing: Ingested) -> Gated:
        """Run yesterday's student; a frame goes to the teacher when no box reaches the threshold.

        With `ood_gate=familiarity` the gate compares confidence x familiarity instead, so frames
        unlike the student's training frames are asked too; detections (and so every metric) keep
        the student's own confidences.
        """
        cfg, frames = self.cfg, ing.frames
        student = load_student(cfg, self.day - 1, self.backends.student)
        if frames and hasattr(student, "detect"):
            dets, ood = student.detect([f.image for f in frames])
        else:
            dets = student.predict([f.image for f in frames]) if frames else []
            ood = np.ones(len(dets), np.float32)
        conf = np.array([d.max_score for d in dets], np.float64)
        ood = np.asarray(ood, np.float64)
        scores = conf * ood if cfg.ood_gate == "familiarity" else conf
        queried = scores < cfg.gate_threshold
        draw = np.random.default_rng([cfg.seed, self.day, 99]).random(len(frames))
        audited = ~queried & (draw < audit_share(cfg))
        return Gated(dets, scores, queried, audited, conf, ood, student)

    @_timed
    def query_teacher(self, ing: Ingested, gated: Gated) -> list[TeacherResult]:
        """Ask the teacher about the uncertain frames (within the day's query budget)."""
        asked = [f for f, q in zip(ing.frames, gated.queried) if q]
        audits = [f for f, a in zip(ing.frames, gated.audited) if a]
        if not asked and not audits:
            return []
        teacher, grounder = self.backends.teacher, self.backends.grounder
        kw = {
            "concurrency": self.cfg.teacher_concurrency,
            "breaker": self.cfg.teacher_breaker,
            "progress": self.progress,
            "threshold": self.cfg.grounding_threshold,
        }
        budget = self.cfg.max_queries_per_day
        results = query_frames(asked, teacher, grounder, max_queries=budget, **kw)
        self._check_failures(results)
        if audits:
            results += query_frames(audits, teacher, grounder, **kw)
            self._check_failures(results)
        return results

    def _check_failures(self, results: list[TeacherResult]) -> None:
        """TeacherUnavailable, before anything is written, when the day cannot go on."""
        where = f"{self.cfg.run_id} day {self.day}"
        unavailable(results, self.cfg.max_teacher_failures, where)

    @_timed
    def append_to_pool(self, ing: Ingested, gated: Gated, results: list[TeacherResult]) -> Counts:
        """Write the day's frames and the teacher's embedded answers to the pool (replacing it)."""
        keys, source = self.keys, self.cfg.source
        status = {r.frame_id: r.status for r in results}
        conf = gated.scores if gated.conf is None else gated.conf
        ood = np.ones(len(ing.frames)) if gated.ood is None else gated.ood
        frame_rows = [
            rows.frame_row(
                keys,
                f,
                sha,
                source,
                (gated.scores[i], conf[i], ood[i]),
                gated.detections[i],
                bool(gated.queried[i]),
                status.get(f.frame_id),
            )
            for i, (f, sha) in enumerate(zip(ing.frames, ing.shas))
        ]
        frame_rows += [rows.skipped_frame_row(keys, n, source, why) for n, why in ing.skipped]
        sha_of = {f.frame_id: s for f, s in zip(ing.frames, ing.shas)}
        audit_ids = {f.frame_id for f, a in zip(ing.frames, gated.audited) if a}
        exp_rows = [
            rows.experience_row(keys, r, sha_of[r.frame_id], r.frame_id in audit_ids, vec)
            for r, vec in zip(results, self._embed(results))
        ]
        pool = self.backends.pool
        record_run(self.cfg, pool, report_traits(self.cfg))
        pool.write_day("frames", self.cfg.run_id, self.day, frame_rows)
        pool.write_day("experiences", self.cfg.run_id, self.day, exp_rows)
        statuses = [r.status for r in results if r.frame_id not in audit_ids]
        return Counts(
            audits=len(audit_ids),
            frames=len(ing.frames),
            skipped=len(ing.skipped),
            queries=sum(s.asked for s in statuses),
            deferred=statuses.count(Status.DEFERRED),
            parse_errors=statuses.count(Status.PARSE_ERROR),
            failed=statuses.count(Status.FAILED),
            ungrounded=statuses.count(Status.NO_BOX),
        )

    def _embed(self, results: list[TeacherResult]) -> list[np.ndarray | None]:
        """Each answer's embedding (None where there is no label); each wording embedded once.

        Every run embeds its answers, whatever its strategy: the pool stays queryable by meaning.
        """
        texts = [
            answer_text(r.label.item, r.label.action, r.label.count, r.label.floor)
            if r.status is Status.OK
            else None
            for r in results
        ]
        unique = list(dict.fromkeys(t for t in texts if t is not None))
        vecs = dict(zip(unique, self.backends.embedder.embed(unique))) if unique else {}
        return [None if t is None else vecs[t] for t in texts]

    @_timed
    def evaluate(self, ing: Ingested, gated: Gated, results: list[TeacherResult]) -> Scores:
        """F1 of the student that gated the day's new frames, i.e. before tonight's training.

        Against the world's true labels on every new frame (when the source has truth), and
        against the teacher's labels on the new frames the teacher labelled (as the paper did
        with GPT-4o). Frames carried over from yesterday's deferred queue are not scored again.
        """
        out = Scores()
        threshold = self.cfg.gate_threshold
        index = {f.frame_id: i for i, f in enumerate(ing.frames) if f.day == self.day}
        if ing.has_truth and index:
            dets = [gated.detections[i] for i in index.values()]
            m = prf1(dets, [ing.frames[i].truth for i in index.values()], conf=threshold)
            out.f1, out.precision, out.recall = m.f1, m.precision, m.recall
        ok = [
            r
            for r in results
            if r.status is Status.OK and r.label is not None and r.frame_id in index
        ]
        if ok:
            # Queried frames are all labelled; confident ones only as an audit sample, so they
            # count 1/fraction each: the estimate is for the whole day, not the uncertain frames.
            audited = {f.frame_id for f, a in zip(ing.frames, gated.audited) if a}
            args = ([gated.detections[index[r.frame_id]] for r in ok], [r.label for r in ok])
            weights = [1.0 / audit_share(self.cfg) if r.frame_id in audited else 1.0 for r in ok]
            m = prf1(*args, conf=threshold, weights=weights)
            out.f1_teacher, out.precision_teacher, out.recall_teacher = m.f1, m.precision, m.recall
            m = evaluate_paper(*args, conf=threshold, weights=weights)
            out.f1_paper, out.precision_paper, out.recall_paper = m.f1, m.precision, m.recall
        return out

    @_timed
    def build_buffer(self, student: Student | None) -> Buffer:
        """Pick tonight's training frames with the run's strategy and record them in the pool.

        `student` is the one that gated the day, for strategies that cluster its image features.
        """
        cfg, pool, strategy = self.cfg, self.backends.pool, self.backends.strategy
        exps = pool.read("experiences", run_id=cfg.run_id).to_pylist()
        found = [
            r for r in exps if r["day"] <= self.day and r["status"] == Status.OK and not r["audit"]
        ]
        found = self._trusted(found)
        spread = getattr(strategy, "needs_uncertainty", False)
        cands = Candidates(
            [r["frame_id"] for r in found],
            np.asarray([r["day"] for r in found], np.int64),
            clustered(self.backends, strategy.features, found, student),
            [f"{r['item']} | {r['floor']}" for r in found],
            uncertainty(self.backends.pool.images, found, student) if spread else None,
        )
        sel = strategy.select(cands, self.day, cfg.seed)
        chosen = [found[i] for i in sel.index]
        buf = Buffer(
            [r["frame_id"] for r in chosen],
            [r["image_sha"] for r in chosen],
            [rows.label_from_row(r) for r in chosen],
            sel.cluster,
            np.asarray([r["day"] for r in chosen], np.int64),
        )
        clusters = [None] * len(chosen) if buf.clusters is None else buf.clusters
        buffer_rows = [
            rows.buffer_row(self.keys, fid, sha, c, d)
            for fid, sha, c, d in zip(buf.frame_ids, buf.shas, clusters, buf.source_days)
        ]
        pool.write_day("buffer", cfg.run_id, self.day, buffer_rows)
        return buf

    def _trusted(self, found: list[dict]) -> list[dict]:
        """The answers the run's label check lets train (all of them unless one is set)."""
        check = self.backends.label_check
        if check.name == TrustAll.name or not found:
            return found
        frames = self.backends.pool.read("frames", run_id=self.cfg.run_id).to_pylist()
        pred = {(r["day"], r["frame_id"]): rows.detections_from_row(r) for r in frames}
        none = Detections.empty()
        preds = [pred.get((r["day"], r["frame_id"]), none) for r in found]
        keep = check.keep([rows.label_from_row(r) for r in found], preds)
        log.info(
            "%s: %s holds out %d of %d answers",
            self.cfg.run_id,
            check.name,
            int((~keep).sum()),
            len(found),
        )
        return [r for r, k in zip(found, keep) if k]

    @_timed
    def fine_tune(self, buf: Buffer, student: Student | None) -> Trained:
        """Train tonight's student on the buffer and measure the energy.

        Warm strategies go on from `student` (the one that gated, trained in place); the others
        start again from the base.
        """
        cfg, images = self.cfg, self.backends.pool.images
        if not self.backends.strategy.warm_start:
            student = make_student(cfg, self.backends.student)
        imgs = [images.get(s) for s in buf.shas]
        steps = sample_steps = 0
        seconds = 0.0
        threads = set_threads(cfg.threads)  # neighbours may have finished since the day began
        clock = "thread" if threads == 1 else "process"
        with EnergyMeter(idle_seconds=cfg.energy_idle_s, cpu_clock=clock) as meter:
            if imgs:
                stats = student.fit(
                    imgs,
                    buf.labels,
                    epochs=cfg.epochs,
                    max_seconds=cfg.max_train_seconds,
                    seed=cfg.seed * 1000 + self.day,
                    progress=self.progress,
                )
                steps, sample_steps, seconds = stats.steps, stats.sample_steps, stats.seconds
        path = checkpoint_path(cfg, self.day)
        save_student(student, path)
        return Trained(
            str(path),
            len(imgs),
            steps,
            sample_steps,
            seconds,
            meter.joules,
            meter.source,
            student,
            threads,
        )

    @_timed
    def evaluate_holdout(self, trained: Trained) -> list[dict]:
        """F1 of tonight's student on fixed held-out frames of every room seen so far."""
        cfg = self.cfg
        if cfg.holdout_frames <= 0 or not has_truth(cfg):
            return []
        home, out = home_for(cfg.robot_id, cfg.seed, cfg.world), []
        for room in dict.fromkeys(home.room_for_day(d) for d in range(1, self.day + 1)):
            tag, n = f"holdout-{room}", cfg.holdout_frames
            frames = make_frames(home.world_seed, room, n, cfg.image_size, tag=tag, home=home)
            dets = trained.student.predict([f.image for f in frames])
            m = prf1(dets, [f.truth for f in frames], conf=cfg.gate_threshold)
            out.append(rows.holdout_row(self.keys, room, len(frames), m))
        self.backends.pool.write_day("holdout_metrics", cfg.run_id, self.day, out)
        return out

    def record_metrics(
        self, ing: Ingested, counts: Counts, scores: Scores, trained: Trained
    ) -> dict:
        """Write the day's row of `daily_metrics` (replacing a previous run of the same day)."""
        today = [f for f in ing.frames if f.day == self.day]  # not a frame carried from yesterday
        room = today[0].room if today else None
        row = rows.metrics_row(self.keys, room, counts, scores, trained, self.seconds)
        row.update(self._teacher_scorecard(ing))
        self.backends.pool.write_day("daily_metrics", self.cfg.run_id, self.day, [row])
        refresh_catalog(self.cfg.storage)
        return row

    def _teacher_scorecard(self, ing: Ingested) -> dict:
        """The `teacher_*` columns: today's teacher labels (audits too) vs the frames' truth."""
        truth = {f.frame_id: f.truth for f in ing.frames if f.truth is not None}
        if not ing.has_truth or not truth:
            return empty_columns()
        found = self.backends.pool.read("experiences", run_id=self.cfg.run_id, day=self.day)
        found = [
            r for r in found.to_pylist() if Status(r["status"]).asked and r["frame_id"] in truth
        ]
        labels = [
            None if r["status"] == Status.PARSE_ERROR else rows.label_from_row(r) for r in found
        ]
        return teacher_scorecard(labels, [truth[r["frame_id"]] for r in found]).columns()
