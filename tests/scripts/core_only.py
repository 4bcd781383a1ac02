"""Run the default paths of demo (backfill at --workers 2), reproduce and serve at tiny settings, with
every module that vlmvac's core requirements do not provide made unimportable, as on a plain
`pip install vlmvac`. The core set is read from the installed metadata, never from what happens
to be installed; an optional import that falls back (pynvml, zstd) still falls back.

python tests/scripts/core_only.py STORAGE    # exit 0: the default path needs no extra
"""

import sys
from importlib.abc import Loader
from importlib.machinery import ModuleSpec
from importlib.metadata import PackageNotFoundError, packages_distributions, requires

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name


def core_closure() -> set[str]:
    """Every distribution the core install brings: vlmvac's requirements without extras, theirs."""
    seen: set[tuple[str, frozenset]] = set()
    todo = [("vlmvac", frozenset())]
    while todo:
        name, extras = todo.pop()
        if (canonicalize_name(name), extras) in seen:
            continue
        seen.add((canonicalize_name(name), extras))
        try:
            reqs = requires(name) or []
        except PackageNotFoundError:  # an optional requirement of a dependency, not installed
            continue
        for req in map(Requirement, reqs):
            wanted = {""} | set(extras)
            if req.marker is None or any(req.marker.evaluate({"extra": e}) for e in wanted):
                todo.append((req.name, frozenset(req.extras)))
    return {name for name, _ in seen}


class CoreOnly:
    """A meta-path finder that refuses top-level modules of distributions outside the core."""

    def __init__(self) -> None:
        core, providers = core_closure(), packages_distributions()
        self.blocked = {
            m
            for m, dists in providers.items()
            if not {canonicalize_name(d) for d in dists} & core and m not in sys.stdlib_module_names
        }
        self.refused: set[str] = set()

    def find_spec(self, name, path=None, target=None):
        top = name.split(".")[0]
        if top in self.blocked:
            # a spec with no origin whose loading fails: `import` raises ModuleNotFoundError, and
            # a probe such as torch._dynamo's `find_spec(...).origin` sees nothing to skip
            return ModuleSpec(name, _Refused(self), origin=None)
        return None


class _Refused(Loader):
    """Loads nothing: importing a refused module raises ModuleNotFoundError."""

    def __init__(self, guard: CoreOnly) -> None:
        self.guard = guard

    def create_module(self, spec):
        self.guard.refused.add(spec.name.split(".")[0])
        raise ModuleNotFoundError(
            f"No module named {spec.name!r} (not a core requirement)", name=spec.name
        )

    def exec_module(self, module) -> None:  # never reached: create_module raises
        raise ModuleNotFoundError(module.__name__)


if __name__ == "__main__":
    storage = sys.argv[1]
    guard = CoreOnly()
    sys.meta_path.insert(0, guard)
    try:
        import moto  # noqa: F401  (a dev requirement: the guard must refuse it)
    except ModuleNotFoundError:
        pass
    else:
        sys.exit("the guard let a dev-only package through")

    from prefect import Flow
    from vlmvac_flows.cli import main

    tiny = ["--frames-per-day", "6", "--image-size", "64", "--epochs", "1", "--embedder", "tfidf"]
    tiny += ["--pretrain-frames", "12", "--pretrain-epochs", "1", "--holdout-frames", "0"]
    tiny += ["--energy-idle-s", "0"]
    # the demo is backfill's default path: 9 days x 3 methods on its default --workers (Dask)
    assert main(["demo", *tiny, "--no-plots", "--storage", f"{storage}/b"]) == 0
    reproduce = ["reproduce", "--days", "1", "--seeds", "0", "--methods", "replay"]
    assert main([*reproduce, *tiny, "--storage", f"{storage}/r"]) == 0

    def _deployment_only(self, name, limit=None, **kw):
        """serve as far as its deployment: the runner (and its `limit`) would wait for the cron."""
        self.to_deployment(name=name, **kw)

    Flow.serve = _deployment_only
    assert main(["serve", "--no-server", *tiny, "--storage", f"{storage}/s"]) == 0
    print("refused (optional, fell back):", " ".join(sorted(guard.refused)) or "none")
