"""The large world's catalogue: the paper's 12 categories plus 21 more, each with its action,
size class and finish, and the drawer of each.

None of the new items is a pretraining object (`pretrain/items.py`). Size classes: `small` items'
longest side is under about 0.2 of the frame (debris, jewellery, office bits), `large` ones over
it (shoes, towels, spills), and socks and chair legs count as large, as garments and furniture.
NONE (a clean floor) has no size. Some items are translucent (a spill, glass, a bead): the floor
shows through them, so their look changes with the floor.
"""

from __future__ import annotations

from vlmvac.registry import Registry
from vlmvac.sources.world.large import debris, objects
from vlmvac.sources.world.paper import items as paper_items
from vlmvac.sources.world.sprites import Drawer

# (category, action, size class, finish); the paper's 12 first, in its order.
CATALOGUE: tuple[tuple[str, str, str | None, str], ...] = (
    ("crumbs", "suck", "small", "dull"),
    ("sprinkles", "suck", "small", "dull"),
    ("NONE", "suck", None, "dull"),
    ("pet feces", "avoid", "small", "dull"),
    ("ring", "avoid", "small", "shiny"),
    ("chair leg", "avoid", "large", "dull"),
    ("socks", "avoid", "large", "dull"),
    ("puzzle piece", "avoid", "small", "dull"),
    ("paperclip", "avoid", "small", "shiny"),
    ("USB drive", "avoid", "small", "shiny"),
    ("nails", "avoid", "small", "shiny"),
    ("lego", "avoid", "small", "dull"),
    # suck: debris the robot may vacuum
    ("dust", "suck", "small", "dull"),
    ("hair", "suck", "small", "dull"),
    ("rice", "suck", "small", "dull"),
    ("coffee grounds", "suck", "small", "dull"),
    ("glitter", "suck", "small", "shiny"),
    ("cereal", "suck", "small", "dull"),
    ("sand", "suck", "small", "dull"),
    # avoid, small
    ("earring", "avoid", "small", "shiny"),
    ("thumbtack", "avoid", "small", "shiny"),
    ("pill", "avoid", "small", "dull"),
    ("safety pin", "avoid", "small", "shiny"),
    ("glass bead", "avoid", "small", "shiny"),
    ("earbud", "avoid", "small", "shiny"),
    # avoid, large
    ("shoe", "avoid", "large", "dull"),
    ("phone", "avoid", "large", "shiny"),
    ("book", "avoid", "large", "dull"),
    ("liquid spill", "avoid", "large", "shiny"),
    ("pet vomit", "avoid", "large", "dull"),
    ("glass shards", "avoid", "large", "shiny"),
    ("towel", "avoid", "large", "dull"),
    ("toy ball", "avoid", "large", "shiny"),
)
LARGE_CATEGORIES = tuple(c for c, *_ in CATALOGUE)
LARGE_ACTION = {c: a for c, a, _, _ in CATALOGUE}
LARGE_SIZE = {c: z for c, _, z, _ in CATALOGUE}
LARGE_FINISH = {c: f for c, _, _, f in CATALOGUE}
TRANSLUCENT = frozenset({"liquid spill", "glass shards", "glass bead", "dust"})

# The paper's drawers, and the new categories' drawers in debris.py and objects.py.
LARGE_DRAWERS: Registry[Drawer] = Registry.of_functions(
    "large-world drawer", LARGE_CATEGORIES, vars(paper_items), vars(debris), vars(objects)
)
LARGE_FULL_FRAME = frozenset({c for c, a in LARGE_ACTION.items() if a == "suck"} | {"chair leg"})
