"""No code outside a registry decides by a backend's or a world's name (issue 35).

What a backend or world is says itself through its registry (`Registry.trait`, a `World`'s
fields); a comparison such as `cfg.teacher == "simulated"` elsewhere is a second place that
knows the name, and breaks when a backend is added or renamed.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The config fields that name a registered backend or world.
NAMED = "method|teacher|grounder|embedder|image_features|student|label_check|world|source"
COMPARED = re.compile(
    rf"\b(?:\w+\.)?(?:{NAMED})\s*(?:==|!=|\bin\b|\bnot in\b)\s*[\(\[{{]?\s*[\"'][a-z]"
)
# The registries themselves, where names belong (the energy meter's `source` is its own list of
# meters, nvml / rapl / estimate, not a frame source).
REGISTRIES = {"vlmvac/registry.py", "vlmvac/pipeline/backends.py", "vlmvac/metrics/energy.py"}


def _comparisons() -> list[tuple[str, int, str]]:
    found = []
    for folder in ("vlmvac", "flows"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel in REGISTRIES:
                continue
            for n, line in enumerate(path.read_text().splitlines(), 1):
                code = line.split("#", 1)[0]
                if COMPARED.search(code):
                    found.append((rel, n, line.strip()))
    return found


def test_no_backend_or_world_name_is_compared_outside_its_registry() -> None:
    assert _comparisons() == []


def test_the_check_finds_a_comparison(tmp_path: Path) -> None:
    for line in (
        'if cfg.teacher == "simulated":',
        "x = world != 'paper'",
        'if c.method in ("replay",):',
    ):
        assert COMPARED.search(line), line
    for line in ('if cfg.calibration == "anchored":', "name = cfg.teacher", "teacher_f1 == 0.5"):
        assert not COMPARED.search(line), line
