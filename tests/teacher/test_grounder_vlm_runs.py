"""The `vlm` grounder in a run: its configuration, the default grounder of each teacher, and days
and backfills of real photos with only an OpenAI-compatible endpoint (the loopback stub)."""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import pytest
from openai_stub import OpenAIStub, Reply, request_image
from teacher_kit import KEY

from vlmvac.config import RunConfig
from vlmvac.pipeline.backends import GROUNDERS, build_backends, check, default_grounder, truth_only
from vlmvac.pool import Pool
from vlmvac.settings import GROUNDER_BOX_FORMATS
from vlmvac.teacher import (
    CachedTeacher,
    VLMGrounder,
)

# ------------------------------------------------------------------ configuration


def test_the_default_grounder_follows_the_teacher(tmp_path) -> None:
    assert default_grounder("openai") == "vlm" and default_grounder("simulated") == "simulated"
    cfg = check(
        RunConfig.from_options(
            storage=tmp_path, teacher="openai", teacher_base_url="http://127.0.0.1:9/v1"
        )
    )
    assert cfg.grounder == "vlm" and cfg.to_dict()["grounder"] == "vlm"
    assert check(RunConfig(storage=tmp_path)).grounder == "simulated"
    named = check(RunConfig(storage=tmp_path, teacher="openai", grounder="owlvit"))
    assert named.grounder == "owlvit"
    assert RunConfig.from_dict(cfg.to_dict()).grounder == "vlm"


def test_truth_only_backends_say_so_themselves(tmp_path) -> None:
    assert truth_only(RunConfig(storage=tmp_path)) == ["teacher", "grounder"]
    real = RunConfig.from_options(
        storage=tmp_path, teacher="openai", teacher_base_url="http://x/v1"
    )
    assert truth_only(real) == []


def test_the_vlm_grounder_is_built_like_the_teacher(tmp_path) -> None:
    def throttle():
        return contextmanager(lambda: (yield))()

    cfg = RunConfig.from_options(
        storage=tmp_path,
        teacher="openai",
        teacher_model="llava:13b",
        teacher_base_url="http://127.0.0.1:9/v1",
        teacher_timeout_s=7.0,
        embedder="tfidf",
        grounder_box_format="qwen2.5-vl",
    )
    b = build_backends(cfg, api_key="sk-from-a-secret-123456", throttle=throttle)
    g = b.grounder
    assert isinstance(g, VLMGrounder) and g.throttle is throttle
    assert g.box_format == "qwen2.5-vl" and cfg.run_id in g.run
    assert (g.vlm.model, g.vlm.base_url, g.vlm.timeout_s) == ("llava:13b", cfg.endpoint.base_url, 7)
    assert g.vlm._secret == "sk-from-a-secret-123456"
    assert isinstance(b.teacher, CachedTeacher) and g.cache.root == b.teacher.cache.root
    assert "sk-from" not in repr(g)
    assert isinstance(GROUNDERS["vlm"](cfg), VLMGrounder)
    assert RunConfig(storage=tmp_path).grounding.box_format == "auto"


@pytest.mark.parametrize("box_format", GROUNDER_BOX_FORMATS)
def test_the_box_format_is_an_option_stored_with_the_run(tmp_path, box_format: str) -> None:
    from flows.cli import build_parser
    from flows.options import checked_config

    argv = ["backfill", "--storage", str(tmp_path / "s"), "--grounder-box-format", box_format]
    args = build_parser().parse_args(argv)
    checked_config(args)
    assert args.config.grounding.box_format == box_format
    assert RunConfig.from_dict(args.config.to_dict()).grounding.box_format == box_format


# ------------------------------------------------------------------ a day of real frames


def _photos(root, n: int = 4):
    import cv2

    root.mkdir(parents=True)
    for i in range(n):
        img = np.zeros((60, 80, 3), np.uint8)
        img[:] = (40 * i, 90, 200 - 40 * i)
        cv2.imwrite(str(root / f"img{i}.jpg"), img)
    return root


def test_a_day_of_photos_with_only_a_vlm_endpoint(tmp_path) -> None:
    """Teacher and grounder are one endpoint; a no-box answer is counted, stored, not trained."""
    from tiny import tiny_config

    from vlmvac.pipeline import day as steps

    photos = _photos(tmp_path / "photos")

    def boxes(_: int, body: dict) -> Reply:
        blue = request_image(body)[..., 2].mean() > 50  # img2, img3: a box; img0, img1: none
        return Reply('{"boxes": [[10, 10, 40, 30]]}' if blue else "No nail visible.")

    with OpenAIStub(default=Reply("nail, avoid, 1, wooden floor"), ground=boxes) as stub:
        cfg = tiny_config(
            tmp_path / "store",
            method="naive",
            source=f"folder:{photos}",
            teacher="openai",
            teacher_base_url=stub.base_url,
            base="scratch",
            grounder_box_format="gpt-4o",
        )
        assert check(cfg).grounder == "vlm"
        row = steps.Day.run(cfg, 1)
        assert len(stub.ground_requests) == 4
    pool = Pool(cfg.storage)
    exp = {e["frame_id"]: e for e in pool.read("experiences").to_pylist()}
    assert {k: e["status"] for k, e in exp.items()} == {
        "img0.jpg": "no_box",
        "img1.jpg": "no_box",
        "img2.jpg": "ok",
        "img3.jpg": "ok",
    }
    assert exp["img0.jpg"]["boxes"] == [] and exp["img0.jpg"]["item"] == "nail"
    assert exp["img2.jpg"]["boxes"] == [10, 10, 40, 30] and exp["img2.jpg"]["embedding"]
    assert row["ungrounded"] == 2 and row["failed"] == 0 and row["queries"] == 4
    assert row["train_samples"] == 2  # only the boxed frames are trained on
    from vlmvac.pipeline.runs import day_done

    assert day_done(cfg, 1)


def test_daily_metrics_of_older_days_read_with_ungrounded_null(tmp_path) -> None:
    """A partition written before the column existed still reads, beside a newer one."""
    import pyarrow.parquet as pq

    from vlmvac.pool.rows import run_keys

    pool = Pool(tmp_path)
    row = {
        "frames": 4,
        "queries": 4,
        "deferred": 0,
        "parse_errors": 0,
        "train_samples": 2,
        "train_steps": 1,
        "train_sample_steps": 2,
        "train_seconds": 0.1,
        "energy_j": 0.0,
        "energy_source": "estimate",
        "wall_seconds": 1.0,
    }
    for day in (1, 2):
        pool.write_day("daily_metrics", "r", day, [{**run_keys("r", "naive", 0, day), **row}])
    old = pool.partition_path("daily_metrics", "r", 1, "robot-0")
    pq.write_table(pq.read_table(old).drop_columns(["ungrounded"]), old)
    pool.write_day(
        "daily_metrics", "r", 2, [{**run_keys("r", "naive", 0, 2), **row, "ungrounded": 3}]
    )
    assert "ungrounded" not in pq.read_schema(old).names
    rows = sorted(pool.read("daily_metrics").to_pylist(), key=lambda r: r["day"])
    assert [(r["day"], r["ungrounded"], r["frames"]) for r in rows] == [(1, None, 4), (2, 3, 4)]


@pytest.mark.slow
def test_cli_backfill_of_photos_needs_only_the_endpoint(tmp_path, fresh_prefect_home) -> None:
    """The issue's command, with no --grounder: exit 0, and the no-box answers show in SQL."""
    import json
    import os
    import subprocess
    import sys

    photos = _photos(tmp_path / "photos")

    def boxes(_: int, body: dict) -> Reply:
        blue = request_image(body)[..., 2].mean() > 50  # img2, img3: a box; img0, img1: none
        return Reply('{"boxes": [[10, 10, 40, 30]]}' if blue else "No nail visible.")

    drop = ("PREFECT_API_URL", "OPENAI_API_KEY", "VLMVAC_STORAGE")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(PREFECT_HOME=str(fresh_prefect_home), OMP_NUM_THREADS="1")
    cli = [sys.executable, "-m", "vlmvac_flows.cli"]
    with OpenAIStub(default=Reply("nail, avoid, 1, wooden floor"), ground=boxes) as stub:
        # The command of the issue, as a user with only an Ollama/vLLM endpoint types it.
        args = ["backfill", "--days", "1", "--source", f"folder:{photos}", "--teacher", "openai"]
        args += ["--teacher-base-url", stub.base_url, "--frames-per-day", "4", "--epochs", "1"]
        args += ["--embedder", "tfidf", "--base", "scratch", "--workers", "1"]
        args += ["--grounder-box-format", "gpt-4o"]  # the stub answers in pixels
        run = subprocess.run(
            cli + args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900
        )
        assert run.returncode == 0, run.stderr[-3000:]
        assert stub.ground_requests  # the grounder asked the teacher's endpoint

    def sql(query: str) -> list[dict]:
        out = subprocess.run(
            [*cli, "sql", query, "--format", "json"],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout)

    exp = sql("SELECT method, frame_id, status, error, boxes FROM experiences ORDER BY ALL")
    assert {e["method"] for e in exp} == {"replay", "naive", "cumulative"}
    for e in exp:
        boxed = e["frame_id"] in ("img2.jpg", "img3.jpg")
        assert e["status"] == ("ok" if boxed else "no_box"), e
        assert (e["boxes"] == [10, 10, 40, 30]) if boxed else (e["boxes"] == [] and e["error"])
    days = sql("SELECT method, ungrounded, failed, train_samples FROM daily_metrics")
    assert [(d["ungrounded"], d["failed"], d["train_samples"]) for d in days] == [(2, 0, 2)] * 3
    runs = sql("SELECT config_json FROM runs")
    assert {json.loads(r["config_json"])["grounder"] for r in runs} == {"vlm"}


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        ([], "argument --teacher: the simulated teacher answers from the synthetic world's"),
        (
            ["--teacher", "openai", "--teacher-base-url", "http://127.0.0.1:9/v1"]
            + ["--grounder", "simulated"],
            "argument --grounder: the simulated grounder answers from the synthetic world's",
        ),
    ],
)
def test_truth_only_backends_on_photos_are_refused_before_prefect(
    tmp_path, capsys, monkeypatch, extra: list[str], says: str
) -> None:
    from flows.cli import main

    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    photos = _photos(tmp_path / "photos", n=1)
    argv = ["backfill", "--source", f"folder:{photos}", "--storage", str(tmp_path / "s"), *extra]
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and says in err, err
    assert not (tmp_path / "s").exists()  # nothing ran


def test_world_frames_keep_the_simulated_backends(tmp_path) -> None:
    from flows.cli import build_parser
    from flows.options import checked_config

    args = build_parser().parse_args(["backfill", "--storage", str(tmp_path / "s")])
    checked_config(args)
    assert (args.config.teacher, args.config.grounder) == ("simulated", "simulated")


def test_the_vlm_grounder_without_a_key_or_endpoint_is_refused(tmp_path, capsys, monkeypatch):
    from flows.cli import main

    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with pytest.raises(SystemExit) as e:
        main(["backfill", "--grounder", "vlm", "--storage", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "argument --grounder: vlm needs a key" in err, err


@pytest.mark.parametrize(
    ("model", "fmt"),
    [
        ("Qwen/Qwen2.5-VL-7B-Instruct", "qwen2.5-vl"),
        ("qwen2.5vl:7b", "qwen2.5-vl"),
        ("qwen2_5_vl", "qwen2.5-vl"),
        ("Qwen/Qwen2-VL-7B-Instruct", "qwen2-vl"),
        ("gemini-2.0-flash", "gemini"),
        ("microsoft/Florence-2-large", "florence-2"),
        ("gpt-4o-mini", "gpt-4o"),
        ("llava:13b", "auto"),
        ("Qwen/Qwen3-VL-8B-Instruct", "auto"),
    ],
)
def test_under_auto_a_models_name_declares_its_familys_format(model: str, fmt: str) -> None:
    """The name the user gave the model declares its family; any other model stays on auto."""

    class Named:
        pass

    vlm = Named()
    vlm.model = model
    assert VLMGrounder(vlm).box_format == fmt
    assert VLMGrounder(vlm, box_format="pixels").box_format == "pixels"  # declared wins


def test_the_vlm_grounder_of_the_simulated_teacher_needs_an_endpoint(tmp_path, capsys, monkeypatch):
    """Not OpenAI's by default: the simulated teacher asks no endpoint, so the user names one."""
    from flows.cli import build_parser, main
    from flows.options import checked_config

    monkeypatch.setenv("OPENAI_API_KEY", KEY)
    with pytest.raises(SystemExit) as e:
        main(["backfill", "--grounder", "vlm", "--storage", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1, err
    assert "argument --grounder: vlm asks the teacher's endpoint" in err
    assert "give --teacher-base-url" in err and KEY not in err
    assert not (tmp_path / "s").exists()
    for given in (["--teacher-base-url", "http://127.0.0.1:9/v1"], ["--teacher", "openai"]):
        args = build_parser().parse_args(
            ["backfill", "--grounder", "vlm", *given, "--storage", str(tmp_path / "s")]
        )
        checked_config(args)
        assert args.config.grounder == "vlm"
