import json

import pytest

from flows.cli import build_parser, main
from vlmvac.config import run_options
from vlmvac.pool import Pool


@pytest.mark.slow
@pytest.mark.parametrize(
    "cmd", ["demo", "reproduce", "pretrain", "backfill", "day", "report", "sql", "serve", "deploy"]
)
def test_every_subcommand_explains_itself(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--storage" in out and "(default:" in out


def test_backfill_options_reach_the_config():
    args = build_parser().parse_args(
        [
            "backfill",
            "--methods",
            "replay,naive",
            "--seeds",
            "0,2",
            "--frames-per-day",
            "20",
            "--max-queries-per-day",
            "5",
            "--teacher-base-url",
            "http://127.0.0.1:1/v1",
        ]
    )
    assert args.methods == ["replay", "naive"] and args.seeds == [0, 2]
    assert args.frames_per_day == 20 and args.max_queries_per_day == 5
    assert args.teacher_base_url == "http://127.0.0.1:1/v1"


def test_unknown_method_is_refused(capsys):
    with pytest.raises(SystemExit):
        main(["backfill", "--methods", "replay,magic"])
    assert "unknown method(s) magic" in capsys.readouterr().err


def test_every_config_field_is_an_option_of_day(capsys):
    with pytest.raises(SystemExit):
        main(["day", "--help"])
    out = capsys.readouterr().out
    for name in set(run_options()) - {"days"}:
        assert f"--{name.replace('_', '-')} " in out, name
    assert "--audit-fraction" in out and "--holdout-frames" in out and "--run-id" in out


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, says",
    [
        (["day", "--day", "1", "--teacher", "gpt5"], "--teacher: unknown teacher 'gpt5'; choose"),
        (["backfill", "--image-features", "sift"], "choose from colour, student"),
        (["demo", "--holdout-frames", "-1"], "--holdout-frames: must be >= 0 and <= 10000, got -1"),
        (["reproduce", "--audit-fraction", "2"], "--audit-fraction: must be >= 0 and <= 1, got 2"),
        (["serve", "--source", "s3://bucket"], "use world, folder:PATH"),
        (["backfill", "--source", "folder:/nonexistent/frames"], "does not exist"),
        (["pretrain", "--device", "tpu"], "choose from cpu, cuda"),
        (["day", "--day", "1", "--run-id", "a/b"], "--run-id: bad run_id 'a/b'"),
        (["day", "--day", "1", "--epochs", "many"], "argument --epochs: invalid int value"),
    ],
)
def test_a_bad_option_fails_at_once_in_one_line(tmp_path, capsys, args, says):
    storage = tmp_path / "store"
    with pytest.raises(SystemExit) as e:
        main([*args, "--storage", str(storage)])
    err = capsys.readouterr().err
    assert e.value.code == 2 and says in err and err.count("\n") == 1, err
    assert not storage.exists()  # nothing was written


def _metrics(tmp_path):
    Pool(tmp_path).write_day(
        "daily_metrics",
        "replay-s0",
        1,
        [
            {
                "method": "replay",
                "seed": 0,
                "room": "gray carpet",
                "f1": 0.5,
                "frames": 10,
                "queries": 4,
                "deferred": 0,
                "parse_errors": 0,
                "train_samples": 4,
                "train_steps": 1,
                "train_sample_steps": 4,
                "train_seconds": 0.1,
                "energy_j": 1.0,
                "energy_source": "estimate",
                "wall_seconds": 1.0,
            }
        ],
    )


def test_sql_reads_and_formats(tmp_path, capsys):
    _metrics(tmp_path)
    q = "SELECT day, method, f1, queries FROM daily_metrics"
    assert main(["sql", q, "--storage", str(tmp_path), "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out) == [
        {"day": 1, "method": "replay", "f1": 0.5, "queries": 4}
    ]
    assert main(["sql", q, "--storage", str(tmp_path), "--format", "csv"]) == 0
    assert capsys.readouterr().out.splitlines()[0] == "day,method,f1,queries"


@pytest.mark.slow
@pytest.mark.parametrize(
    "q",
    [
        "DROP VIEW daily_metrics",
        "INSERT INTO daily_metrics SELECT * FROM daily_metrics",
        "ATTACH 'x.db'",
        "COPY daily_metrics TO 'out.csv'",
    ],
)
def test_sql_refuses_writes(tmp_path, capsys, q):
    _metrics(tmp_path)
    assert main(["sql", q, "--storage", str(tmp_path)]) == 2
    assert "read-only" in capsys.readouterr().err
    assert Pool(tmp_path).read("daily_metrics").num_rows == 1
    assert not (tmp_path / "out.csv").exists()


def test_sql_error_is_a_message_not_a_traceback(tmp_path, capsys):
    _metrics(tmp_path)
    assert main(["sql", "SELECT nope FROM daily_metrics", "--storage", str(tmp_path)]) == 1
    assert "vlmvac sql:" in capsys.readouterr().err


@pytest.mark.slow
def test_predict_and_export_a_finished_day(tmp_path, capsys):
    import cv2
    from tiny import tiny_config

    from vlmvac.pipeline.day import Day
    from vlmvac.sources.world import make_day

    cfg = tiny_config(tmp_path, method="naive")
    Day.run(cfg, 1)
    images = tmp_path / "imgs"
    images.mkdir()
    frame = make_day(cfg.seed, 2, cfg.frames_per_day, cfg.image_size)[0]
    cv2.imwrite(str(images / "a.png"), cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
    (images / "b.png").write_bytes(b"not an image")
    out = tmp_path / "drawn"
    args = ["--run", "naive-s0", "--day", "1", "--storage", str(tmp_path)]
    assert main(["predict", str(images), *args, "--out", str(out), "--threshold", "0"]) == 0
    text = capsys.readouterr().out
    assert "a.png:" in text and "max " in text and "b.png: skipped" in text
    assert cv2.imread(str(out / "a.png")).shape == (96, 96, 3)
    assert main(["export", str(tmp_path / "yolo"), "--format", "yolo", *args]) == 0
    assert (tmp_path / "yolo" / "data.yaml").exists()
    assert len(list((tmp_path / "yolo").rglob("*.txt"))) == len(
        Pool(tmp_path).read("buffer", day=1).to_pylist()
    )


def test_cluster_eval_prints_its_scores_and_stores_them(tmp_path, capsys):
    args = ["cluster-eval", "--frames", "24", "--clusters", "3", "--features", "colour"]
    assert main([*args, "--format", "json", "--storage", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    stored = Pool(tmp_path).read("cluster_eval").to_pylist()
    assert [r["feature"] for r in stored] == list(out["features"]) == ["colour"]
    assert stored[0]["purity"] == out["features"]["colour"]["purity"] and stored[0]["frames"] == 24


def test_only_bad_input_exits_2_a_bug_s_key_error_is_a_traceback(tmp_path, capsys, monkeypatch):
    from vlmvac.errors import NotFound

    args = ["report", "--storage", str(tmp_path)]

    def missing(_args):
        raise NotFound("no run 'x' under here")

    def bug(_args):
        raise KeyError("teacher_profile")

    monkeypatch.setattr("flows.cli.cmd_report", missing)
    assert main(args) == 2 and "no run 'x'" in capsys.readouterr().err
    monkeypatch.setattr("flows.cli.cmd_report", bug)
    with pytest.raises(KeyError, match="teacher_profile"):
        main(args)
