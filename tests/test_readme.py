"""The README's examples run as written."""

import tempfile
from pathlib import Path

from vlmvac.backends import TEACHERS
from vlmvac.pool import Pool

README = Path(__file__).resolve().parents[1] / "README.md"


def test_extending_example_adds_a_teacher_with_one_class_and_one_line(
    tmp_path, monkeypatch, capsys
):
    section = README.read_text().split("## Extending vlmvac", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # its storage goes under tmp_path
    saved = dict(TEACHERS)
    try:
        exec(compile(code, str(README), "exec"), {"__name__": "readme"})
    finally:
        TEACHERS.clear()
        TEACHERS.update(saved)
    assert capsys.readouterr().out.strip() == "8 of 8 frames asked the crumbs teacher"
    (storage,) = [p.parent for p in tmp_path.glob("*/pool")]
    items = Pool(storage).read("experiences").column("item").to_pylist()
    assert items == ["crumbs"] * 8
