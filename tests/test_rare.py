"""Rare items: the categories in at most 2 rooms of a home."""

from vlmvac.sources.world import Home, home_for, rare_categories


def _home(items: dict[str, tuple[str, ...]], common: tuple[str, ...] = ("dust",)) -> Home:
    return Home("r", 1, tuple(items), tuple(items.items()), common, (4, 2, 1), "large")


def test_rare_categories_are_in_at_most_two_rooms():
    home = _home(
        {
            "oak": ("ring", "sock", "shoe", "dust"),  # a common category listed in a room too
            "tile": ("sock", "shoe"),
            "rug": ("shoe", "cable"),
        }
    )
    assert rare_categories(home) == {"ring", "sock", "cable"}  # shoe is in 3 rooms
    assert rare_categories(home, max_rooms=1) == {"ring", "cable"}
    assert rare_categories(_home({"oak": ("shoe",), "tile": ("shoe",), "rug": ("shoe",)})) == set()


def test_large_world_homes_have_rare_categories():
    # 12 rooms x 6 categories dealt from 30: every category is in 2 or 3 rooms
    for seed in (0, 1, 2):
        home = home_for(seed=seed, world="large")
        rare = rare_categories(home)
        rooms = {c: sum(c in items for _, items in home.items) for c in rare}
        assert len(rare) == 18 and set(rooms.values()) == {2}
        assert not rare & set(home.common)
