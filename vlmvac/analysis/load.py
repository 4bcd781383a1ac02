"""What the reports read: the storage's daily metrics, holdout scores and run configs, and
Table I built from them (`TableOne`), for every renderer (text, HTML, JSON, figures)."""

from __future__ import annotations

from vlmvac.analysis.table1 import TableOne
from vlmvac.storage import RemotePath, StoragePath, location


def load_metrics(storage: StoragePath | str) -> list[dict]:
    """Every `daily_metrics` row under the storage root, ordered by method, seed and day."""
    from vlmvac.pool import Pool

    rows = Pool(storage).read("daily_metrics").to_pylist()
    return sorted(rows, key=lambda r: (r["method"], r["seed"], r["day"]))


# The folders `vlmvac demo` and `vlmvac reproduce` write their runs to under --storage (with
# `-WORLD` past the paper's world), beside the pretrained base.
PROTOCOLS = ("demo", "reproduce")


def protocol_folders(storage: StoragePath | str) -> list[StoragePath]:
    """The folders of `storage` that `demo` or `reproduce` wrote runs to, in name order (none on
    object storage: only a local storage is listed)."""
    root = location(storage)
    if isinstance(root, RemotePath) or not root.is_dir():
        return []
    found = []
    for child in sorted(root.iterdir()):
        named = child.name.split("-", 1)[0] in PROTOCOLS
        if named and (child / "pool" / "daily_metrics").is_dir() and load_metrics(child):
            found.append(child)
    return found


def load_holdout(storage: StoragePath | str) -> list[dict]:
    """Every `holdout_metrics` row: each night's student scored on every room seen so far."""
    from vlmvac.pool import Pool

    return Pool(storage).read("holdout_metrics").to_pylist()


def run_setups(storage: StoragePath | str) -> dict[str, dict]:
    """Each registered run's config (the `runs` table's config_json), by run id."""
    import json

    from vlmvac.pool import Pool

    out = {}
    for r in Pool(storage).read("runs").to_pylist():
        try:
            out[r["run_id"]] = json.loads(r["config_json"])
        except (TypeError, ValueError):  # a damaged config names no teacher; the table still shows
            continue
    return out


def build_table(storage: StoragePath | str, rows: list[dict], world: str | None = None) -> TableOne:
    """Table I of `daily_metrics` rows with the storage's holdout scores and run configs."""
    kw = {} if world is None else {"world": world}
    return TableOne.build(rows, holdout=load_holdout(storage), setups=run_setups(storage), **kw)
