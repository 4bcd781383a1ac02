"""The worlds' data tables, read once from `data/<world>.json`: palettes and the names a VLM gives
items and floors (`shared.json` holds the palettes of more than one world)."""

from __future__ import annotations

import json
from functools import cache
from importlib.resources import files
from typing import Any


@cache
def _table(world: str) -> dict[str, Any]:
    text = (files("vlmvac.sources.world") / "data" / f"{world}.json").read_text(encoding="utf-8")
    return json.loads(text)


def _tuples(value: Any) -> Any:
    """JSON arrays as tuples, nested ones too: a colour is a tuple, as drawing code expects."""
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def palettes(world: str, *names: str) -> tuple[list[Any], ...]:
    """The world's palettes `names`, each a new list of RGB tuples (or of tuples of them)."""
    table = _table(world)["palettes"]
    return tuple([_tuples(c) for c in table[name]] for name in names)


def names(world: str, table: str) -> dict[str, tuple[str, ...]]:
    """The world's name table `table` (e.g. "item names"): each key's names, canonical first."""
    return {key: tuple(ways) for key, ways in _table(world)[table].items()}
