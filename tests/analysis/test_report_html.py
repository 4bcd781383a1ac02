"""`vlmvac report --html`: one self-contained page with Table I, plots, heatmaps and galleries."""

import base64
import html
import re
from html.parser import HTMLParser

import cv2
import numpy as np
import pytest
from report_pool import EVIL_ITEM, f1_of, make_report_pool

from flows.cli import main
from vlmvac.analysis.html import build_html, thumbnail
from vlmvac.analysis.table1 import eval_window
from vlmvac.types import AVOID, SUCK


class _Page(HTMLParser):
    """Every tag with its attributes, and the text of each Table I cell by (method, class)."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.cells: dict[tuple[str, str], str] = {}
        self.text: list[str] = []
        self._method = self._cls = None
        self._in_t1 = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag == "table":
            self._in_t1 = a.get("id") == "table-one"
        if self._in_t1 and tag == "tr":
            self._method = a.get("data-method")
        if self._in_t1 and tag == "td":
            self._cls = a.get("class") or ""

    def handle_endtag(self, tag):
        if tag == "table":
            self._in_t1 = False
        if tag == "td":
            self._cls = None

    def handle_data(self, data):
        self.text.append(data)
        if self._in_t1 and self._cls is not None and self._method:
            for c in self._cls.split():
                self.cells[(self._method, c)] = self.cells.get((self._method, c), "") + data


def _parse(text: str) -> _Page:
    p = _Page()
    p.feed(text)
    return p


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    root = make_report_pool(tmp_path_factory.mktemp("pool"))
    text = build_html(root, per_cluster=3, per_run=60)
    return root, text, _parse(text)


def _png(src: str) -> np.ndarray:
    assert src.startswith("data:image/png;base64,"), src[:40]
    img = cv2.imdecode(np.frombuffer(base64.b64decode(src.split(",", 1)[1]), np.uint8), 1)
    assert img is not None
    return img


@pytest.mark.slow
def test_page_needs_no_network_and_every_image_is_an_inline_png(page):
    _, text, p = page
    assert not [t for t, _ in p.tags if t in ("script", "link", "iframe", "object", "embed")]
    assert "url(" not in text and "@import" not in text and "http" not in text.lower()
    imgs = [a["src"] for t, a in p.tags if t == "img"]
    # 4 plots, 4 heatmaps (one per run), 3 + 2 replay-s0 thumbnails, 2 + 1 naive-s0 ones
    assert len(imgs) == 4 + 4 + 5 + 3
    assert all(_png(s).shape[0] > 0 for s in imgs)


def test_table_one_shows_mean_std_across_seeds_and_the_papers_numbers(page):
    _, _, p = page
    # day 4 is the only day in 4-9: replay's seeds stored 0.54 and 0.64
    per_seed = [f1_of("replay", s, 4) for s in (0, 1)]
    want = f"{np.mean(per_seed):.3f} ± {np.std(per_seed, ddof=1):.3f}"
    assert p.cells[("replay", "f1")] == want == "0.590 ± 0.071"
    assert p.cells[("replay", "f1-paper")] == "0.490 ± 0.071"
    assert p.cells[("replay", "paper")] == "0.913" and p.cells[("naive", "paper")] == "0.239"
    assert p.cells[("naive", "f1")] == "0.200 ± 0.000"
    assert "days 4-9" in "".join(p.text)


def test_text_from_the_teacher_is_escaped(page):
    _, text, p = page
    assert "<script" not in text and "<img src=x" not in text
    assert html.escape(EVIL_ITEM) in text
    # the parser reads the answer back intact, as text and in the thumbnail's alt attribute
    assert any(EVIL_ITEM in t for t in p.text)
    assert any(t == "img" and EVIL_ITEM in a.get("alt", "") for t, a in p.tags)


@pytest.mark.slow
def test_galleries_group_by_cluster_with_a_cap_and_fall_back_to_items(page):
    root, text, _ = page
    assert "cluster 0 · 5 frames" in text and "cluster 1 · 2 frames" in text
    assert "7 frames in 2 groups, by cluster" in text
    assert "3 frames in 2 groups, by the teacher" in text  # naive-s0: no clusters
    assert "item crumbs · 2 frames" in text
    capped = build_html(root, per_cluster=3, per_run=3)
    assert "not shown: cluster 1 (2)" in capped
    assert len(re.findall(r"<img[^>]*data:image/png", capped)) == 4 + 4 + 3 + 3


def test_thumbnail_draws_the_teachers_boxes_in_their_class_colours():
    img = np.full((64, 64, 3), 120, np.uint8)
    png = thumbnail(img, [8, 8, 40, 40, 0, 0, 64, 64], [AVOID, SUCK], px=32)
    t = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), 1), cv2.COLOR_BGR2RGB)
    assert t.shape == (32, 32, 3)
    r, g, b = (int(v) for v in t[4, 10])  # the avoid box's top edge, scaled by 1/2
    assert r > 180 and g < 90 and b < 90
    r, g, b = (int(v) for v in t[0, 16])  # the full-frame suck box
    assert g > 160 and r < 90
    assert tuple(t[16, 2]) == (120, 120, 120)  # between the boxes the frame is untouched


def test_eval_window_falls_back_to_the_days_run_so_far():
    assert eval_window([{"day": d} for d in (1, 2, 3)]) == (1, 3)
    assert eval_window([{"day": d} for d in (1, 5)]) == (4, 9)
    # longer runs (the large world's 30 days) average days 4 to the last
    assert eval_window([{"day": d} for d in range(1, 31)]) == (4, 30)


@pytest.mark.slow
def test_cli_writes_the_page_and_an_empty_storage_says_so(tmp_path, capsys):
    out = tmp_path / "out" / "report.html"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["report", "--storage", str(empty), "--html", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert "no daily_metrics" in err and len(err.splitlines()) == 1 and not out.exists()
    # a storage that does not exist is a typo: one line, exit 2, no page
    assert main(["report", "--storage", str(tmp_path / "none"), "--html", str(out)]) == 2
    root = make_report_pool(tmp_path / "pool")
    assert main(["report", "--storage", str(root), "--no-plots", "--html", str(out)]) == 0
    assert 'id="table-one"' in out.read_text(encoding="utf-8")
    assert not (root / "report").exists()  # --no-plots still holds for the PNG files
