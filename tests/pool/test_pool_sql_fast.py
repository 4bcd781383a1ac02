"""`vlmvac sql` imports only what it needs and, on object storage, lists only the named tables."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import duckdb
import numpy as np
import pytest
from pool_rows import RUN, sample_rows

from vlmvac.pool import DamagedPartitionError, ImageStore, Pool, query_readonly, remote

REPO = Path(__file__).resolve().parents[2]
HEAVY = {"torch", "prefect", "sklearn", "s3fs", "cv2", "matplotlib", "transformers"}


def _run(argv: list[str], code: str = "") -> tuple[set[str], str]:
    """The modules `python -X importtime -m flows.cli ARGV` imported (top-level names), and
    what it printed."""
    cmd = [sys.executable, "-X", "importtime", *(["-c", code] if code else ["-m", "flows.cli"])]
    out = subprocess.run(
        [*cmd, *argv],
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    lines = [line for line in out.stderr.splitlines() if line.startswith("import time:")]
    return {line.rsplit("|", 1)[-1].strip().split(".")[0] for line in lines}, out.stdout


def _imports(argv: list[str]) -> set[str]:
    return _run(argv)[0]


def test_sql_and_help_import_no_torch_prefect_or_fsspec(storage: Path) -> None:
    helped = _imports(["--help"])
    assert not helped & (HEAVY | {"duckdb", "pyarrow"}), helped & (HEAVY | {"duckdb", "pyarrow"})
    queried = _imports(["sql", "SELECT count(*) FROM frames", "--storage", str(storage)])
    assert "duckdb" in queried and not queried & HEAVY, queried & HEAVY
    assert "vlmvac" in queried  # the import list is read, not empty


def test_report_imports_no_torch_prefect_or_opencv(storage: Path) -> None:
    found = _imports(["report", "--storage", str(storage), "--no-plots"])
    assert "duckdb" in found and not found & HEAVY, found & HEAVY


def _two_robots(root: Path | str) -> None:
    """Robots 0 and 1 write days 1-6 of the same run of `frames` at once (odd days twice)."""
    start, errors = threading.Barrier(2), []

    def robot(name: str) -> None:
        pool = Pool(root, robot_id=name)
        start.wait()
        try:
            for day in range(1, 7):
                rows = [{**r, "robot_id": name} for r in sample_rows("frames", 5, day)]
                for _ in range(1 + day % 2):  # a rerun of a day replaces it
                    pool.write_day("frames", RUN, day, rows)
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=robot, args=(f"robot-{k}",)) for k in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors


@pytest.mark.parametrize("where", ["local", pytest.param("s3", marks=pytest.mark.slow)])
def test_two_robots_writing_one_table_at_once_lose_nothing(
    where: str, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    root = request.getfixturevalue("s3_storage") if where == "s3" else tmp_path / "storage"
    _two_robots(root)
    rows = Pool(root).read("frames").to_pylist()
    keys = [(r["robot_id"], r["day"], r["frame_id"]) for r in rows]
    assert len(keys) == len(set(keys)) == 2 * 6 * 5  # no row lost, none twice
    q = "SELECT robot_id, count(*), count(DISTINCT day) FROM frames GROUP BY 1 ORDER BY 1"
    assert query_readonly(root, q).rows == [("robot-0", 30, 6), ("robot-1", 30, 6)]


@pytest.mark.slow
def test_sql_on_s3_lists_only_the_tables_it_names(s3_storage: str, monkeypatch) -> None:
    pool = Pool(s3_storage)
    for day in (1, 2):
        pool.write_day("frames", RUN, day, sample_rows("frames", 4, day))
        pool.write_day("experiences", RUN, day, sample_rows("experiences", 3, day))
    ImageStore(s3_storage).put(np.zeros((4, 4, 3), np.uint8))
    listed: list[str] = []
    real = remote.list_prefix
    monkeypatch.setattr(remote, "list_prefix", lambda fs, p: listed.append(p) or real(fs, p))
    assert query_readonly(s3_storage, "SELECT 1").rows == [(1,)]
    assert len(query_readonly(s3_storage, "SHOW TABLES").rows) == 7 and listed == []
    q = 'SELECT day, count(*) FROM "frames" GROUP BY 1 ORDER BY 1'
    assert query_readonly(s3_storage, q).rows == [(1, 4), (2, 4)]
    assert [p.rsplit("/", 2)[-2:] for p in listed] == [["pool", "frames"]]
    # a damaged object is named by the queries that read its table, and only by them
    bad = pool.partition_path("experiences", RUN, 2)
    bad.write_bytes(b"PAR1 not really")
    assert query_readonly(s3_storage, "SELECT count(*) FROM frames").rows == [(8,)]
    with pytest.raises(DamagedPartitionError, match="run_id=replay-s0/day=2") as e:
        query_readonly(s3_storage, "SELECT status, count(*) FROM experiences GROUP BY 1")
    assert str(e.value.path) == str(bad)
    assert not any("images" in p for p in listed)
    # nothing outside the registered tables is reachable, and no extension is fetched for it
    for escape in (
        f"SELECT * FROM read_parquet('{s3_storage}/pool/frames/*/*/*/part-0.parquet')",
        "SELECT * FROM read_csv('https://127.0.0.1:9/x.csv')",
        "SELECT * FROM 'images/ab/x.png'",
    ):
        with pytest.raises(duckdb.Error) as err:
            query_readonly(s3_storage, escape)
        assert "install" not in str(err.value).lower(), err.value


@pytest.mark.slow
def test_sql_on_s3_needs_no_fsspec_driver(s3_storage: str) -> None:
    Pool(s3_storage).write_day("frames", RUN, 1, sample_rows("frames", 3, 1))
    code = (
        "import sys; sys.modules['s3fs'] = sys.modules['fsspec'] = None\n"
        "from flows.cli import main\n"
        "raise SystemExit(main(sys.argv[1:]))"
    )
    argv = ["sql", "SELECT count(*) AS n FROM frames", "--storage", s3_storage, "--format", "csv"]
    found, printed = _run(argv, code)
    assert printed.split() == ["n", "3"]
    assert not found & {"s3fs", "fsspec", "botocore", "torch", "prefect"}


def test_the_pool_reads_without_vlmvac_as_docs_pool_md_says(storage: Path, monkeypatch) -> None:
    text = (REPO / "docs" / "pool.md").read_text()
    blocks = text.split("```python\n")[1:]
    assert len(blocks) == 2
    monkeypatch.chdir(storage.parent)
    scope: dict = {}
    for block in blocks:
        exec(block.split("```", 1)[0], scope)  # noqa: S102
    expected = [(run, day, 4) for run in ("naive-s0", "replay-s0") for day in (1, 2)]
    assert scope["rows"] == expected
    assert scope["table"].num_rows == 16 and scope["table"].column_names[0] == "run_id"


def test_s3_scans_merge_column_reads_a_few_mib_apart() -> None:
    fmt, _ = remote._format("frames")
    scan = fmt.default_fragment_scan_options
    # run_id and gate_score lie ~2.3 MB apart in a 100,000-row frames file: one GET, not two
    assert scan.pre_buffer and scan.cache_options.hole_size_limit >= 4 << 20
