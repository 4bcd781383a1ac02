"""A storage of the layout before robots: refused with one line, converted by `vlmvac migrate`."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from pool_rows import RUN, old_storage

from flows.cli import main
from vlmvac.pool import OldLayoutError, Pool, query_readonly


def test_an_old_layout_is_refused_naming_the_command(tmp_path: Path, capsys) -> None:
    root = old_storage(tmp_path / "old")
    with pytest.raises(OldLayoutError, match=r"`vlmvac migrate --storage .*old`"):
        Pool(root)
    with pytest.raises(OldLayoutError):
        query_readonly(root, "SELECT 1")
    assert main(["sql", "SELECT count(*) FROM frames", "--storage", str(root)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "vlmvac migrate --storage" in err
    assert main(["report", "--storage", str(root), "--no-plots"]) == 2
    assert "vlmvac migrate" in capsys.readouterr().err
    # opening refused, nothing moved: the conversion is the command's alone
    assert len(list(root.glob("pool/*/run_id=*/day=*/part-0.parquet"))) == 3


def test_migrate_converts_once(tmp_path: Path, capsys) -> None:
    root = old_storage(tmp_path / "old")
    assert main(["migrate", "--storage", str(root)]) == 0
    assert "3 partitions moved" in capsys.readouterr().out
    pool = Pool(root)
    frames = pool.read("frames", run_id=RUN)
    assert frames.column("day").to_pylist() == [1, 1, 1, 2, 2, 2]
    assert set(frames.column("robot_id").to_pylist()) == {"robot-0"}
    assert pool.read("daily_metrics").num_rows == 1
    assert (root / "checkpoints" / "robot-0" / RUN / "day-1.pt").read_bytes() == b"weights"
    assert not list(root.glob("pool/*/run_id=*"))
    assert main(["sql", "SELECT count(*) FROM frames", "--storage", str(root)]) == 0
    assert "6" in capsys.readouterr().out
    assert main(["migrate", "--storage", str(root)]) == 0  # a current storage: nothing to do
    assert "0 partitions moved" in capsys.readouterr().out
    assert pool.read("frames").num_rows == 6


def test_migrate_leaves_a_damaged_file_and_says_so(tmp_path: Path, capsys) -> None:
    root = old_storage(tmp_path / "old")
    bad = root / "pool" / "frames" / f"run_id={RUN}" / "day=2" / "part-0.parquet"
    bad.write_bytes(b"PAR1 not really")
    assert main(["migrate", "--storage", str(root)]) == 1
    captured = capsys.readouterr()
    assert "2 partitions moved" in captured.out
    assert str(bad.parent.parent) in captured.err and bad.exists()
    with pytest.raises(OldLayoutError):
        Pool(root)  # still refused until the damaged file is moved out
    shutil.rmtree(bad.parent.parent)
    assert Pool(root).read("frames").num_rows == 3
