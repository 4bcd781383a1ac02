"""A whole backfill against moto's S3 server on loopback: nothing local, queries through fsspec."""

import os
import re

import pytest
from s3 import BUCKET, list_keys
from tiny import TINY

from flows.cli import main
from vlmvac.pool import Pool

TINY_ARGS = [
    f"--{k.replace('_', '-')}={v}"
    for k, v in TINY.items()
    if k not in ("pretrain_frames", "pretrain_epochs")
] + ["--base=scratch"]


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_harness")
def test_backfill_sql_and_report_on_s3(s3_storage, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("VLMVAC_STORAGE", raising=False)
    backfill = ["backfill", "--methods", "replay", "--days", "2", "--storage", s3_storage]
    assert main([*backfill, *TINY_ARGS]) == 0
    assert not (tmp_path / "storage").exists() and not list(tmp_path.iterdir())

    prefix = s3_storage.removeprefix(f"s3://{BUCKET}/")
    keys = list_keys(os.environ["AWS_ENDPOINT_URL"], prefix)
    for table in ("frames", "experiences", "buffer", "daily_metrics", "holdout_metrics"):
        for day in (1, 2):
            want = (
                f"{prefix}/pool/{table}/robot_id=robot-0/run_id=replay-s0/day={day}/part-0.parquet"
            )
            assert want in keys, want
    assert f"{prefix}/checkpoints/robot-0/replay-s0/day-2.pt" in keys
    assert any(k.startswith(f"{prefix}/images/") for k in keys)
    assert not any(k.endswith((".tmp", ".partial", ".partial.pt")) for k in keys)
    assert not any(k.endswith("catalog.duckdb") for k in keys)

    capsys.readouterr()
    query = "SELECT robot_id, count(*) AS n FROM daily_metrics GROUP BY 1"
    assert main(["sql", query, "--storage", s3_storage, "--format", "csv"]) == 0
    assert capsys.readouterr().out.split() == ["robot_id,n", "robot-0,2"]

    # a second identical run finds every day done and adds no rows
    pool = Pool(s3_storage)
    before = {t: pool.read(t).num_rows for t in ("frames", "experiences", "daily_metrics")}
    assert main([*backfill, *TINY_ARGS]) == 0
    assert {t: pool.read(t).num_rows for t in before} == before
    assert before["daily_metrics"] == 2 and before["frames"] == 2 * TINY["frames_per_day"]

    capsys.readouterr()
    assert main(["report", "--storage", s3_storage]) == 0
    out = capsys.readouterr().out
    assert "Table I" in out and "replay" in out
    assert not list(tmp_path.iterdir())  # the plots went to the bucket too
    assert f"{prefix}/report/f1_per_day.png" in list_keys(os.environ["AWS_ENDPOINT_URL"], prefix)

    # the HTML page reads its tables and the buffer's images from the bucket
    page = tmp_path / "page" / "report.html"
    assert main(["report", "--storage", s3_storage, "--no-plots", "--html", str(page)]) == 0
    html = page.read_text()
    assert html.lstrip().lower().startswith("<!doctype html") and 'data-method="replay"' in html
    assert re.search(r'<figure style="width:\d+px"><img src="data:image/png;base64,', html)
    assert not re.search(r'<figure style="width:\d+px"><figcaption>', html)  # no image missing


def test_storage_urls_reach_the_config_and_backends(tmp_path):
    from tiny import tiny_config

    from vlmvac.pipeline.backends import build_backends
    from vlmvac.storage import RemotePath, location
    from vlmvac.student import checkpoint_path

    cfg = tiny_config("s3://bkt/some/prefix", robot_id="robot-2")
    assert isinstance(cfg.storage, RemotePath) and str(cfg.storage) == "s3://bkt/some/prefix"
    assert cfg.to_dict()["storage"] == "s3://bkt/some/prefix"
    assert str(checkpoint_path(cfg, 3)) == (
        "s3://bkt/some/prefix/checkpoints/robot-2/robot-2-replay-s0/day-3.pt"
    )
    assert location(f"file://{tmp_path}") == tmp_path and location("rel/dir") == location("rel/dir")
    local = tiny_config(tmp_path, robot_id="robot-2")
    pool = build_backends(local).pool
    assert pool.robot_id == "robot-2" and pool.root == tmp_path
    assert "robot_id=robot-2" in str(pool.partition_path("frames", local.run_id, 1))


def test_json_caches_live_in_the_bucket(s3_storage):
    from vlmvac.storage import location
    from vlmvac.storage.cache import JsonCache, json_key

    cache = JsonCache(location(s3_storage) / "teacher_cache")
    key = json_key("image", "v1", "model")
    assert cache.get(key) is None and len(cache) == 0
    cache.put(key, {"text": "crumbs, suck, 1, gray carpet"})
    again = JsonCache(f"{s3_storage}/teacher_cache")  # another robot's process, same bucket
    assert again.get(key) == {"text": "crumbs, suck, 1, gray carpet"} and len(again) == 1
    (location(s3_storage) / "teacher_cache" / key[:2] / f"{key}.json").write_bytes(b"{broken")
    assert again.get(key) is None  # a corrupt entry is a miss, as on disk


def test_the_pretrained_base_is_kept_in_the_bucket(s3_storage, monkeypatch, tmp_path):
    import tempfile

    from tiny import tiny_config

    from vlmvac.storage import location
    from vlmvac.student import base_dir, ensure_base

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the local copy goes here
    cfg = tiny_config(s3_storage)
    local = ensure_base(cfg, log=lambda _: None)
    remote = base_dir(cfg) / local.name
    assert remote == location(s3_storage) / "base" / local.name and remote.is_file()
    assert remote.read_bytes() == local.read_bytes() and remote.with_suffix(".json").is_file()
    local.unlink()  # another machine: no local copy, the bucket's base is fetched, not rebuilt
    built = []
    again = ensure_base(cfg, log=built.append)
    assert again.read_bytes() == remote.read_bytes() and built == []
