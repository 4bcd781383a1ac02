"""The installed packages: `vlmvac` and `vlmvac_flows` (the flows/ folder), never a top-level
`flows` that would clash with a Prefect project's own flows/ folder."""

from __future__ import annotations

import shlex
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python 3.11+

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_is_listed_in_pyproject():
    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        ".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "vlmvac").rglob("__init__.py")
    }
    assert found | {"vlmvac_flows"} == listed


def test_every_data_file_is_in_package_data():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    globs = [
        (ROOT.joinpath(*package.split("."), pattern))
        for package, patterns in data["package-data"].items()
        for pattern in patterns
    ]
    files = [
        p
        for p in (ROOT / "vlmvac").rglob("*")
        if p.is_file() and p.suffix not in {".py", ".pyc"} and "__pycache__" not in p.parts
    ]
    assert files, "no data files: the tables moved, or this test looks in the wrong place"
    unlisted = [p for p in files if not any(p.match(str(g)) for g in globs)]
    assert not unlisted, f"not in [tool.setuptools.package-data]: {unlisted}"


@pytest.mark.slow
def test_the_wheel_installs_vlmvac_flows_and_no_flows(tmp_path):
    wheels, site, elsewhere = tmp_path / "wheels", tmp_path / "site", tmp_path / "elsewhere"
    elsewhere.mkdir()
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    build = [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(ROOT)]
    subprocess.run(build, check=True, cwd=tmp_path)
    (wheel,) = wheels.glob("vlmvac-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "vlmvac_flows/cli.py" in names and "vlmvac/pipeline/day.py" in names
    assert "vlmvac/sources/world/data/paper.json" in names
    assert not [n for n in names if n.startswith("flows/")]
    assert (
        "vlmvac = vlmvac_flows.cli:main"
        in zipfile.ZipFile(wheel)
        .read(next(n for n in names if n.endswith("entry_points.txt")))
        .decode()
    )
    subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)], check=True)

    def run(code: str, *flags: str) -> subprocess.CompletedProcess:
        env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
        cmd = [sys.executable, *flags, "-c", code]
        return subprocess.run(cmd, cwd=elsewhere, env=env, capture_output=True, text=True)

    # -S: only the wheel's files, not this environment's own (editable) install of the repo
    assert run("import vlmvac_flows", "-S").returncode == 0
    assert "No module named 'flows'" in run("import flows", "-S").stderr
    ok = run("from vlmvac_flows.cli import build_parser; build_parser().parse_args(['report'])")
    assert ok.returncode == 0, ok.stderr
    # The worlds' data tables load from the wheel's own files (importlib.resources).
    tables = run(
        "import vlmvac.sources.world as w; from vlmvac.sources.world.large.names import"
        " LARGE_ITEM_SYNONYMS as n; print(w.__file__, len(n))"
    )
    assert tables.returncode == 0, tables.stderr
    where, count = tables.stdout.split()
    assert where.startswith(str(site)) and int(count) == 33


@pytest.mark.slow
def test_python_m_flows_cli_runs_in_the_repo():
    out = subprocess.run(
        [sys.executable, "-m", "flows.cli", "--help"], cwd=ROOT, capture_output=True, text=True
    )
    assert out.returncode == 0 and "usage: vlmvac" in out.stdout, out.stderr


@pytest.mark.slow
def test_the_default_path_needs_only_the_core_install(prefect_server, tmp_path):
    """`vlmvac demo` (backfill's runs at the default --workers 2), reproduce and serve, with
    every module outside vlmvac's core requirements (read from the metadata) made unimportable:
    what `pip install vlmvac` with no extra can run."""
    import os

    env = {**os.environ, "PREFECT_API_URL": f"{prefect_server}/api"}
    script = ROOT / "tests" / "scripts" / "core_only.py"
    ran = subprocess.run(
        [sys.executable, str(script), str(tmp_path)],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert ran.returncode == 0, ran.stdout[-2000:] + ran.stderr[-3000:]
    assert "refused (optional, fell back):" in ran.stdout
    from vlmvac.pool import Pool

    rows = Pool(tmp_path / "b" / "demo").read("daily_metrics").to_pylist()
    methods = ("replay", "naive", "cumulative")
    assert {(r["run_id"], r["day"]) for r in rows} == {
        (f"{m}-s0", d) for m in methods for d in range(1, 10)
    }


def test_the_core_closure_holds_dask_and_not_the_dev_tools():
    """What the plain install brings, from the metadata: the fan-out's engine, no test tools."""
    sys.path.insert(0, str(ROOT / "tests" / "scripts"))
    from core_only import core_closure

    core = core_closure()
    assert {"prefect-dask", "distributed", "torch", "prefect", "duckdb"} <= core
    assert not {"pytest", "moto", "ruff", "ultralytics", "s3fs"} & core


def test_ci_installs_and_tests_as_the_readme_says():
    """`.ci/run` runs the README's install commands (venv, pip install) and its test command
    (pytest), as written."""
    readme, ci = (ROOT / "README.md").read_text(), (ROOT / ".ci" / "run").read_text()
    install = readme.split("## Install", 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    ci_lines = [set(shlex.split(line.rstrip("\\"))) for line in ci.splitlines() if line[:1] != "#"]
    for line in install.strip().splitlines():
        for part in line.split("#")[0].split("&&"):
            words = set(shlex.split(part)) - {"pip", "python3", "python"}
            assert any(words <= c for c in ci_lines), f"README step {part!r} is not in .ci/run"
    test = readme.split("## Test", 1)[1].split("```bash\n", 1)[1].split("```", 1)[0].strip()
    assert test in ci.splitlines(), f"README test command {test!r} is not what .ci/run runs"
