"""The `report --html` page in a real headless Chromium (the system's, never a downloaded one).

Set VLMVAC_REPORT_STORAGE to check the page of an existing storage instead of the fixture, and
VLMVAC_SCREENSHOT_DIR to keep a small copy of the screenshot (how docs/img/report.png is made).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
from chromium import CHROMIUM, browser, leaves_loopback, open_offline  # noqa: F401
from report_pool import make_report_pool

from flows.cli import main

pytestmark = [
    pytest.mark.slow,  # a real browser
    pytest.mark.skipif(
        CHROMIUM is None,
        reason="no Chromium binary (apt-get install chromium, or set VLMVAC_CHROMIUM); "
        ".ci/run installs it where apt-get and root are available",
    ),
]


def test_the_guard_sees_a_page_that_fetches(browser, tmp_path):  # noqa: F811
    bad = tmp_path / "bad.html"
    bad.write_text(
        '<img src="https://example.invalid/a.png"><img src="http://127.0.0.1:9/b.png">'
        '<img src="other.png">'
    )
    page, requests = open_offline(browser, bad.as_uri())
    page.close()
    assert [u for u in requests if leaves_loopback(u)] == ["https://example.invalid/a.png"]
    assert len(requests) == 3


def test_report_page_loads_offline_with_every_image(browser, tmp_path):  # noqa: F811
    from playwright.sync_api import expect

    storage = os.environ.get("VLMVAC_REPORT_STORAGE")
    root = Path(storage) if storage else make_report_pool(tmp_path / "pool")
    out = tmp_path / "report.html"
    assert main(["report", "--storage", str(root), "--no-plots", "--html", str(out)]) == 0

    page, requests = open_offline(browser, out.resolve().as_uri())
    assert [u for u in requests if leaves_loopback(u)] == [], "requests left loopback"
    assert requests == [], "a self-contained page fetches nothing, not even from disk"

    images = page.evaluate(
        "[...document.images].map(i => ({alt: i.alt, w: i.naturalWidth, h: i.naturalHeight}))"
    )
    assert len(images) >= 8  # 4 plots, a heatmap per run, thumbnails
    broken = [i["alt"] for i in images if i["w"] <= 0 or i["h"] <= 0]
    assert broken == [], f"images that did not load: {broken}"

    f1 = page.locator("#table-one td.f1").first
    expect(f1).to_be_visible()
    expect(f1).to_be_in_viewport()
    assert re.fullmatch(r"\d\.\d{3} ± \d\.\d{3}", f1.inner_text().strip())
    if not storage:
        row = page.locator('#table-one tr[data-method="replay"] td.f1')
        expect(row).to_have_text("0.590 ± 0.071")
    expect(page.locator("#galleries")).to_be_visible()

    shot = tmp_path / "report.png"
    page.screenshot(path=str(shot))
    page.screenshot(path=str(tmp_path / "report-full.png"), full_page=True)
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if keep := os.environ.get("VLMVAC_SCREENSHOT_DIR"):
        from PIL import Image

        Path(keep).mkdir(parents=True, exist_ok=True)
        small = Image.open(shot).convert("RGB").quantize(256, method=Image.Quantize.FASTOCTREE)
        small.save(Path(keep) / "report.png", optimize=True)
    page.close()
