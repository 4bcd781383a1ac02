"""A 2-day backfill against a real `prefect server start` on loopback: its artifacts through the
API, and a day's artifact page in the Prefect UI in the system Chromium.

Set VLMVAC_SCREENSHOT_DIR to keep the screenshot (how docs/img/prefect-ui.png is made), and
VLMVAC_UI_RUN to a JSON object of run settings over the tiny ones, with "days", for a run worth
looking at, e.g. '{"days": 4, "frames_per_day": 150, "epochs": 8, "base": "pretrained"}'.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from chromium import CHROMIUM, browser, leaves_loopback, open_offline  # noqa: F401
from conftest import prefect_api, server_artifacts
from tiny import tiny_config


@pytest.fixture(scope="module")
def server(prefect_server):
    """The session's real Prefect server (tests/conftest.py): its base URL."""
    return prefect_server


@pytest.fixture(scope="module")
def backfilled(server, tmp_path_factory):
    """A 2-day replay backfill run against the server: (server URL, its artifacts)."""
    from flows.backfill import backfill

    over = json.loads(os.environ.get("VLMVAC_UI_RUN") or "{}")
    days = over.pop("days", 2)
    cfg = tiny_config(tmp_path_factory.mktemp("storage"), **{"holdout_frames": 4, **over})
    keys = [
        f"replay-s0-day-{d}-{kind}" for d in range(1, days + 1) for kind in ("metrics", "report")
    ]
    keys += [f"backfill-replay-s0-{days}d-{kind}" for kind in ("progress", "table-one")]
    with prefect_api(server):
        rows = backfill(cfg.to_dict(), days=days, methods=["replay"], seeds=[0])
        # newest first, one per key: the session's server holds other tests' runs of these keys
        artifacts = list({a.key: a for a in reversed(server_artifacts(keys))}.values())
    assert [r["day"] for r in rows] == list(range(1, days + 1))
    return server, artifacts, days


@pytest.mark.slow
def test_each_day_has_its_artifacts_and_the_backfill_its_progress(backfilled):
    _, artifacts, days = backfilled
    by_key = {a.key: a for a in artifacts if a.key}
    for day in range(1, days + 1):
        table = by_key[f"replay-s0-day-{day}-metrics"]
        assert table.type == "table"
        assert '"f1"' in str(table.data) or "'f1'" in str(table.data)
        md = by_key[f"replay-s0-day-{day}-report"]
        assert md.type == "markdown"
        assert "F1" in md.data and "data:image/png;base64," in md.data
        assert f"replay-s0 day {day}" in md.data
    progress = by_key[f"backfill-replay-s0-{days}d-progress"]
    assert progress.type == "progress" and float(progress.data) == 100.0
    final = by_key[f"backfill-replay-s0-{days}d-table-one"]
    assert final.type == "markdown" and "Table I" in final.data and "| replay |" in final.data


@pytest.mark.slow
@pytest.mark.skipif(
    CHROMIUM is None, reason="no Chromium binary (see tests/analysis/test_browser.py)"
)
def test_a_days_artifact_page_in_the_prefect_ui(backfilled, browser, tmp_path):  # noqa: F811
    from playwright.sync_api import expect

    server, artifacts, days = backfilled
    md = next(a for a in artifacts if a.key == f"replay-s0-day-{days}-report")
    page, requests = open_offline(
        browser, f"{server}/artifacts/artifact/{md.id}", allow_loopback=True
    )
    skip = page.get_by_role("button", name="Skip")
    try:  # a fresh profile's first page may be covered by "Join the Prefect Community"
        skip.wait_for(timeout=5000)
        skip.click()
    except Exception:
        pass
    f1 = page.locator("th", has_text="F1").first
    expect(f1).to_be_visible(timeout=30_000)
    cell = page.locator("td").first
    expect(cell).to_be_visible()
    plot = page.locator('img[src^="data:image/png;base64,"]').first
    plot.scroll_into_view_if_needed()
    expect(plot).to_be_visible()
    assert plot.evaluate("i => i.complete && i.naturalWidth > 0")
    page.locator("h1").first.scroll_into_view_if_needed()
    shot = tmp_path / "prefect-ui.png"
    page.screenshot(path=str(shot))
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [u for u in requests if leaves_loopback(u)] == [], "requests left loopback"
    if keep := os.environ.get("VLMVAC_SCREENSHOT_DIR"):
        from PIL import Image

        Path(keep).mkdir(parents=True, exist_ok=True)
        small = Image.open(shot).convert("RGB").quantize(256, method=Image.Quantize.FASTOCTREE)
        small.save(Path(keep) / "prefect-ui.png", optimize=True)
    page.close()
