"""The operating day as plain functions (no Prefect): every stage on a few tiny frames."""

import json

import cv2
import numpy as np
import pytest
from tiny import tiny_config as _cfg

from vlmvac.pipeline import day as steps
from vlmvac.pipeline.backends import build_backends
from vlmvac.pipeline.runs import day_done, next_day
from vlmvac.pool import Pool, query_readonly
from vlmvac.student import checkpoint_path
from vlmvac.teacher.base import TeacherReply

STEPS = ["ingest", "gate", "query_teacher", "append_to_pool", "evaluate", "build_buffer"]
STEPS += ["fine_tune", "evaluate_holdout"]


def _count(pool: Pool, table: str, run_id: str, day: int) -> int:
    return pool.read(table, run_id=run_id, day=day).num_rows


@pytest.mark.slow
def test_two_days_fill_every_table(tmp_path):
    cfg = _cfg(tmp_path)
    rows = [steps.Day.run(cfg, d) for d in (1, 2)]
    pool = Pool(tmp_path)
    assert [r["day"] for r in rows] == [1, 2]
    assert rows[0]["frames"] == 14 and rows[0]["queries"] == 14  # the base student knows nothing
    assert rows[0]["room"] == "gray carpet" and rows[1]["room"] == "wooden floor"
    frames = pool.read("frames", run_id=cfg.run_id)
    assert frames.num_rows == 28
    assert pool.read("experiences", run_id=cfg.run_id, day=1).num_rows == rows[0]["queries"]
    buf = pool.read("buffer", run_id=cfg.run_id, day=2).to_pylist()
    assert buf and all(b["cluster"] is not None for b in buf)
    assert {b["source_day"] for b in buf} == {
        1,
        2,
    }  # replay mixes the old room into tonight's buffer
    assert rows[1]["train_samples"] == len(buf) and rows[1]["train_sample_steps"] > 0
    assert rows[1]["energy_source"] in ("nvml", "rapl", "estimate") and rows[1]["energy_j"] > 0
    assert 0.0 <= rows[1]["f1"] <= 1.0 and rows[1]["f1_teacher"] is not None
    # the free simulated teacher audits every confident frame, to score the student against it
    assert rows[1]["audits"] == 14 - rows[1]["queries"]
    exps = pool.read("experiences", run_id=cfg.run_id).to_pylist()
    audits = [e["frame_id"] for e in exps if e["audit"]]
    assert len(audits) == rows[1]["audits"]
    assert not set(audits) & {b["frame_id"] for b in buf}  # audits never train
    assert checkpoint_path(cfg, 2).exists() and next_day(cfg) == 3
    assert list(json.loads(rows[1]["stage_seconds"])) == STEPS
    emb = [e["embedding"] for e in exps if e["status"] == "ok"]
    assert all(e is not None and len(e) == 512 for e in emb)
    cols, out = query_readonly(
        tmp_path, "SELECT day, count(*) FROM frames GROUP BY day ORDER BY day"
    )
    assert out == [(1, 14), (2, 14)]


@pytest.mark.slow
def test_identical_frames_are_stored_once_across_methods(tmp_path):
    for method in ("naive", "cumulative"):
        steps.Day.run(_cfg(tmp_path, method=method), 1)
    assert len(list((tmp_path / "images").rglob("*.png"))) == 14


@pytest.mark.slow
def test_rerun_of_a_finished_day_replaces_it(tmp_path):
    cfg = _cfg(tmp_path, method="naive")
    first = steps.Day.run(cfg, 1)
    again = steps.Day.run(cfg, 1)
    pool = Pool(tmp_path)
    ok = sum(e["status"] == "ok" for e in pool.read("experiences", run_id=cfg.run_id).to_pylist())
    expected = {"frames": 14, "daily_metrics": 1, "experiences": first["queries"], "buffer": ok}
    for table, n in expected.items():
        assert _count(pool, table, cfg.run_id, 1) == n, table
    assert again["queries"] == first["queries"]


def test_crash_mid_day_loses_nothing_and_rerun_completes(tmp_path, monkeypatch):
    cfg = _cfg(tmp_path, method="naive")

    def boom(*a, **k):
        raise RuntimeError("power cut during training")

    monkeypatch.setattr(steps.Day, "fine_tune", boom)
    with pytest.raises(RuntimeError, match="power cut"):
        steps.Day.run(cfg, 1)
    pool = Pool(tmp_path)
    assert _count(pool, "frames", cfg.run_id, 1) == 14  # what was done before the crash is kept
    assert not day_done(cfg, 1) and next_day(cfg) == 1
    monkeypatch.undo()
    steps.Day.run(cfg, 1)
    assert day_done(cfg, 1)
    assert (
        _count(pool, "frames", cfg.run_id, 1) == 14
        and _count(pool, "daily_metrics", cfg.run_id, 1) == 1
    )


@pytest.mark.slow
def test_deferred_frames_come_back_from_the_image_store_until_asked(tmp_path):
    # the oracle teacher, so every asked frame is answered (the default profile misses some boxes)
    cfg = _cfg(
        tmp_path,
        method="cumulative",
        frames_per_day=6,
        max_queries_per_day=2,
        teacher_profile="oracle",
    )
    cfg.gate_threshold, cfg.holdout_frames = 1.0, 0  # every frame is uncertain
    rows = [steps.Day.run(cfg, d) for d in (1, 2, 3)]
    assert [(r["frames"], r["queries"], r["deferred"]) for r in rows] == [
        (6, 2, 4),
        (10, 2, 8),  # yesterday's 4 first: 2 asked, 2 deferred again with today's 6
        (14, 2, 12),
    ]
    pool = Pool(tmp_path)
    deferred = [f["frame_id"] for f in pool.read("frames", day=2).to_pylist() if f["deferred"]]
    day3 = pool.read("frames", day=3).column("frame_id").to_pylist()
    assert day3[:8] == deferred and sum(f.startswith("w0-d1-") for f in day3) == 2
    # the simulated teacher answers carried frames from their truth, found again by frame id
    asked = [e for e in pool.read("experiences", day=3).to_pylist() if e["status"] != "deferred"]
    assert [e["frame_id"] for e in asked] == deferred[:2]
    assert all(e["status"] == "ok" for e in asked)


class _SloppyTeacher:
    """Garbage for every other frame, the paper's format otherwise."""

    name = "sloppy"

    def __init__(self):
        self.n = 0

    def ask(self, frame):
        self.n += 1
        raw = "I cannot tell, sorry!" if self.n % 2 else f"{frame.truth.text()}"
        return TeacherReply(raw=raw, latency_s=0.0, model="sloppy", prompt_version="t")


def test_unparseable_answers_are_recorded_not_fatal(tmp_path):
    cfg = _cfg(tmp_path, method="naive", teacher_concurrency=1)
    row = steps.Day.run(cfg, 1, build_backends(cfg, teacher=_SloppyTeacher()))
    exp = Pool(tmp_path).read("experiences", run_id=cfg.run_id).to_pylist()
    bad = [e for e in exp if e["status"] == "parse_error"]
    assert len(bad) == 7 and row["parse_errors"] == 7
    assert all(e["raw_answer"] == "I cannot tell, sorry!" and e["error"] for e in bad)
    assert row["train_samples"] == 7  # only the parsed answers train the student


class _FixedTeacher:
    name = "fixed"

    def ask(self, frame):
        return TeacherReply(
            raw="ring, avoid, 1, wooden floor", latency_s=0.0, model="fixed", prompt_version="t"
        )


class _CornerGrounder:
    def ground(self, frame, item, count):
        return np.array([[2, 2, 20, 20]], np.float32), np.array([0.8], np.float32)


def test_folder_day_skips_a_corrupt_image_and_scores_against_the_teacher(tmp_path):
    frames_dir = tmp_path / "frames"
    frames_dir.mkdir()
    rng = np.random.default_rng(0)
    for i in range(4):
        cv2.imwrite(
            str(frames_dir / f"f{i}.png"), rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
        )
    (frames_dir / "f9.png").write_bytes(b"truncated")
    cfg = _cfg(tmp_path / "store", method="naive", source=f"folder:{frames_dir}")
    fakes = build_backends(cfg, teacher=_FixedTeacher(), grounder=_CornerGrounder())
    row = steps.Day.run(cfg, 1, fakes)
    assert row["frames"] == 4 and row["skipped"] == 1
    assert row["f1"] is None and row["f1_teacher"] is not None  # no truth: scored vs the teacher
    rows = Pool(cfg.storage).read("frames", run_id=cfg.run_id).to_pylist()
    skipped = [r for r in rows if r["error"]]
    assert [r["frame_id"] for r in skipped] == ["f9.png"] and skipped[0]["image_sha"] is None


@pytest.mark.slow
def test_a_strategy_that_needs_uncertainty_gets_the_gating_students(tmp_path, monkeypatch):
    """replay-rainbow's candidates carry 1 - the gating student's top confidence per frame."""
    from vlmvac.replay import ClusterReplay

    seen = []
    select = ClusterReplay.select

    def spy(self, cands, day, seed):
        seen.append(cands.uncertainty)
        return select(self, cands, day, seed)

    monkeypatch.setattr(ClusterReplay, "select", spy)
    cfg = _cfg(tmp_path, method="replay-rainbow")
    rows = [steps.Day.run(cfg, d) for d in (1, 2)]
    assert rows[1]["train_samples"] > 0
    day2 = seen[-1]
    assert day2 is not None and len(day2) and np.all((day2 >= 0) & (day2 <= 1))
    # a trained student's confidences, not the no-student 1s (a student of one tiny night may
    # give every frame the same one)
    assert np.all(day2 < 1.0)


@pytest.mark.slow
def test_a_days_record_lets_the_report_name_its_teachers_profile(tmp_path):
    from vlmvac.analysis.load import build_table, load_metrics

    quick = dict(base="scratch", holdout_frames=0, teacher_profile="paper")
    steps.Day.run(_cfg(tmp_path / "sim", **quick), 1)
    caption = build_table(tmp_path / "sim", load_metrics(tmp_path / "sim")).caption()
    assert "teacher: simulated, profile paper;" in caption
    stored = json.loads(Pool(tmp_path / "sim").read("runs").to_pylist()[0]["config_json"])
    assert stored["teacher_has_profile"] is True and stored["teacher_profile"] == "paper"
