"""The adversarial set of issues 11 and 20: bad input and faults against tmp storage and a
loopback teacher.

python bench/faults.py   # one line per case, then one JSON line of counts
python bench/faults.py frame_folder_cases command_lines   # only these sections

Each case is a CLI call in a subprocess, a library call in a thread, or one of the batch of
command lines that one subprocess runs through `main()` in turn (`--batch`: one torch import for
them all, each with its own alarm), with a time limit. It is `clean` when it gives the clear
error or the recorded state it should, `traceback` when a traceback shows, `silent` when it
succeeds wrongly (exit 0, a wrong count, a message that does not name the bad option), `lost`
when data that should be in the pool is not, `hung` when it runs past its limit, and `leak` when
the API key shows in what it printed or wrote.

Cases come in sections (`SECTIONS`, each a function of the temp root giving its cases); a new
section goes at the end of that list.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from fault_cases import batch, days, round3, round3_cli, teacher
from fault_cases.common import Cases, run_case  # first: it puts the tests' stand-ins on sys.path

# In order; a new section goes at the end.
SECTIONS: list[Callable[[Path], Cases]] = [
    batch.command_lines,
    days.frame_folder_cases,
    days.day_and_pool_cases,
    teacher.teacher_cases,
    teacher.deadline_cases,
    round3_cli.issue32_command_lines,
    round3.issue32_cases,
]


def cases(tmp_root: Path, only: list[str] | None = None) -> Cases:
    """Every case of every section (or of the sections named in `only`), in order."""
    return [c for sec in SECTIONS if not only or sec.__name__ in only for c in sec(tmp_root)]


def main() -> int:
    if sys.argv[1:] == ["--batch"]:
        return batch.batch_main()
    if {"-h", "--help"} & set(sys.argv[1:]):
        print(__doc__.strip() + "\n\nsections: " + " ".join(s.__name__ for s in SECTIONS))
        return 0
    unknown = set(sys.argv[1:]) - {s.__name__ for s in SECTIONS}
    if unknown:
        names = ", ".join(s.__name__ for s in SECTIONS)
        print(
            f"faults.py: no section {', '.join(sorted(unknown))}; choose from {names}",
            file=sys.stderr,
        )
        return 2
    counts = dict.fromkeys(("tried", "clean", "traceback", "silent", "lost", "hung", "leak"), 0)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="vlmvac-faults-") as d:
        root = Path(d)
        for i, (name, fn, limit) in enumerate(cases(root, sys.argv[1:])):
            tmp = root / f"case-{i}"
            tmp.mkdir()
            verdict, why = run_case(fn, tmp, limit)
            counts["tried"] += 1
            counts[verdict] += 1
            print(f"{verdict:9s} {name}" + (f": {why}" if why else ""), flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    print(json.dumps(counts))
    return 0 if counts["clean"] == counts["tried"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
