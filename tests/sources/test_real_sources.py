"""A day from real frames: image folders and video through an OpenAI-compatible teacher on loopback."""

import cv2
import numpy as np
import pytest
from openai_stub import OpenAIStub, Reply
from owl_tiny import tiny_owl
from tiny import tiny_config

from vlmvac.config import RunConfig
from vlmvac.pipeline import day as steps
from vlmvac.pool import Pool


def _openai_cfg(tmp_path, stub, source: str, **kw) -> RunConfig:
    """A tiny naive run whose teacher is the loopback OpenAI stub."""
    return tiny_config(
        tmp_path / "store",
        method="naive",
        source=source,
        teacher="openai",
        teacher_base_url=stub.base_url,
        **kw,
    )


def _folder(root, days=1, n=4):
    rng = np.random.default_rng(0)
    for d in range(days):
        sub = root / f"day{d + 1}"
        sub.mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(sub / f"img{i}.png"), rng.integers(0, 255, (64, 80, 3), dtype=np.uint8))
    return root


@pytest.mark.slow
def test_folder_day_with_openai_teacher_and_owlvit(tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test-not-a-real-key")
    frames = _folder(tmp_path / "frames")
    (tmp_path / "owl").mkdir()
    owl = tiny_owl(tmp_path / "owl", "owlvit")
    with OpenAIStub(default=Reply("Sure: ring, avoid, 2, wooden floor.")) as stub:
        cfg = _openai_cfg(
            tmp_path,
            stub,
            f"folder:{frames}",
            teacher_model="gpt-4o",
            grounder="owlvit",
            grounder_model=owl,
            grounding_threshold=0.0,  # a random tiny model scores its proposals near 0
        )
        row = steps.Day.run(cfg, 1)
        assert len(stub.requests) == 4
        exp = Pool(cfg.storage).read("experiences").to_pylist()
        assert {e["status"] for e in exp} == {"ok"} and {e["item"] for e in exp} == {"ring"}
        assert all(
            len(e["boxes"]) == 8 and e["model"].startswith("gpt-4o") and e["prompt_tokens"] > 0
            for e in exp
        )
        assert (
            row["f1"] is None and row["f1_teacher"] is not None
        )  # no truth: scored vs the teacher
        # re-running the day asks the teacher nothing: every reply comes from the cache
        steps.Day.run(cfg, 1)
        assert len(stub.requests) == 4
        assert all(e["cached"] for e in Pool(cfg.storage).read("experiences").to_pylist())
        assert "sk-test-not-a-real-key" not in "".join(
            p.read_text(errors="ignore") for p in cfg.storage.rglob("*.json")
        )


def test_video_day_with_openai_teacher(tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    path = tmp_path / "run.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (80, 64))
    for i in range(12):
        w.write(np.full((64, 80, 3), 20 * i, np.uint8))
    w.release()
    with OpenAIStub(default=Reply("crumbs, suck, 1, gray carpet")) as stub:
        cfg = _openai_cfg(tmp_path, stub, f"video:{path}@4")
        row = steps.Day.run(cfg, 1)
    assert row["frames"] == 3 and row["queries"] == 3 and row["train_samples"] == 3
    labels = Pool(cfg.storage).read("experiences").to_pylist()
    assert all(
        e["boxes"] == [0.0, 0.0, 80.0, 64.0] and e["classes"] == [1] for e in labels
    )  # full frame


def test_budget_defers_frames_to_the_next_day(tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    frames = _folder(tmp_path / "frames", days=2, n=3)
    with OpenAIStub(default=Reply("crumbs, suck, 1, gray carpet")) as stub:
        cfg = _openai_cfg(
            tmp_path, stub, f"folder:{frames}", max_queries_per_day=2, teacher_concurrency=1
        )
        day1 = steps.Day.run(cfg, 1)
        assert day1["queries"] == 2 and day1["deferred"] == 1 and len(stub.requests) == 2
        exps = Pool(cfg.storage).read("experiences").to_pylist()
        deferred = [e["frame_id"] for e in exps if e["status"] == "deferred"]
        day2 = steps.Day.run(cfg, 2)
    ids = Pool(cfg.storage).read("frames", day=2).column("frame_id").to_pylist()
    assert deferred[0] in ids and len(ids) == 4  # yesterday's deferred frame is gated again today
    assert day2["frames"] == 4 and day2["queries"] <= 2
