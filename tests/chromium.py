"""A headless Chromium for the page tests (tests/analysis/test_browser.py and
tests/flows/test_prefect_ui.py): the system's binary (never a downloaded one), the `browser`
fixture, and pages opened offline."""

from __future__ import annotations

import os
import shutil
from urllib.parse import urlparse

import pytest

_LOOPBACK = {"127.0.0.1", "localhost", "::1", "[::1]"}


def chromium_binary() -> str | None:
    """The system Chromium (VLMVAC_CHROMIUM, else chromium/chromium-browser on PATH), or None."""
    if os.environ.get("VLMVAC_CHROMIUM"):
        return os.environ["VLMVAC_CHROMIUM"]
    for name in ("chromium", "chromium-browser", "google-chrome-stable", "google-chrome"):
        if path := shutil.which(name):
            return path
    return None


CHROMIUM = chromium_binary()


def leaves_loopback(url: str) -> bool:
    u = urlparse(url)
    if u.scheme in ("file", "data", "about", "blob"):
        return False
    return u.hostname not in _LOOPBACK


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(
            executable_path=CHROMIUM,
            args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run"],
        )
        yield b
        b.close()


def open_offline(
    browser, url: str, width: int = 1400, height: int = 1000, allow_loopback: bool = False
):
    """A page at url whose every other request is recorded and refused: (page, requests).

    With allow_loopback, requests to loopback go through (a local server's page and its API);
    every other one is still recorded and refused.
    """
    context = browser.new_context(viewport={"width": width, "height": height})
    requests: list[str] = []
    page = context.new_page()
    page.on("request", lambda r: requests.append(r.url))

    def guard(route):
        u = route.request.url
        if u == url or (allow_loopback and not leaves_loopback(u)):
            route.continue_()
        else:
            route.abort()  # recorded by the request listener above

    context.route("**/*", guard)
    page.goto(url, wait_until="load")
    page.wait_for_function("[...document.images].every(i => i.complete)")
    return page, [u for u in requests if u != url]
