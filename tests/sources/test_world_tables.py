"""The worlds' tables: palettes and names read from data/*.json, and each category's drawer and
each floor's builder the one function named after it."""

from __future__ import annotations

import numpy as np
import pytest

from vlmvac.registry import Registry
from vlmvac.sources.world import WORLDS
from vlmvac.sources.world.large.names import LARGE_ITEM_SYNONYMS
from vlmvac.sources.world.paper.floors import PAPER_FLOORS
from vlmvac.sources.world.paper.names import ITEM_SYNONYMS
from vlmvac.sources.world.pretrain import PRETRAIN_CATEGORIES, PRETRAIN_FLOORS
from vlmvac.sources.world.pretrain.floors import pretrain_floor_view
from vlmvac.sources.world.pretrain.items import BATTERY, PRETRAIN_DRAWERS
from vlmvac.sources.world.tables import names, palettes


def test_every_world_draws_exactly_its_categories_on_exactly_its_floors():
    views = [(w.floor_view, w.floors) for w in WORLDS.values()]
    views.append((pretrain_floor_view, PRETRAIN_FLOORS))
    for view, floors in views:
        for floor in floors:
            assert view(np.random.default_rng(0), floor, 16).shape == (16, 16, 3)
    for world in WORLDS.values():
        assert list(world.drawers) == list(world.categories)
    assert list(PRETRAIN_DRAWERS) == list(PRETRAIN_CATEGORIES)


def test_a_drawer_or_floor_builder_is_the_one_function_named_after_it():
    def _usb_drive():
        return "drawn"

    reg = Registry.of_functions("widget", ["USB drive"], {"_usb_drive": _usb_drive, "x": 1})
    assert reg["USB drive"]() == "drawn" and list(reg) == ["USB drive"]
    with pytest.raises(ValueError, match="widget 'USB drive': 0 functions _usb_drive, not one"):
        Registry.of_functions("widget", ["USB drive"], {"_usb": _usb_drive})
    with pytest.raises(ValueError, match="widget 'lego': 2 functions _lego, not one"):
        Registry.of_functions("widget", ["lego"], {"_lego": 1}, {"_lego": 2})
    with pytest.raises(ValueError, match="unknown room 'marble'; choose from gray carpet"):
        PAPER_FLOORS.texture("marble", 16)


def test_palettes_and_names_come_from_the_data_files_as_tuples():
    (lego,) = palettes("paper", "lego")
    assert lego[0] == (200, 30, 30) and all(type(c) is tuple for c in lego)
    lego.append((0, 0, 0))  # each call hands out its own list: no caller changes the table
    assert palettes("paper", "lego")[0] == lego[:-1]
    assert BATTERY[0] == ((30, 30, 32), (190, 120, 60))  # (body, end band)
    assert ITEM_SYNONYMS["ring"] == ("ring", "gold ring", "metal ring")
    # The large world's names: the paper's, in its order, some with more names, then the new.
    assert list(LARGE_ITEM_SYNONYMS)[:12] == list(ITEM_SYNONYMS)
    assert LARGE_ITEM_SYNONYMS["sprinkles"] == ITEM_SYNONYMS["sprinkles"]
    assert "wedding ring" in LARGE_ITEM_SYNONYMS["ring"]
    assert names("large", "floor names")["cork floor"] == ("cork floor", "cork", "cork tiles")
    with pytest.raises(KeyError):
        palettes("paper", "no such palette")
