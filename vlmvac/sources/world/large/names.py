"""The ways a VLM names the large world's items and floors: more names for the paper's, and names
for the new ones (a VLM names one thing many ways, and the clusters have to cope with it)."""

from __future__ import annotations

from vlmvac.sources.world.paper.names import ITEM_SYNONYMS

LARGE_ITEM_SYNONYMS: dict[str, tuple[str, ...]] = {
    **ITEM_SYNONYMS,
    "crumbs": ("crumbs", "food crumbs", "bread crumbs", "crumb", "cookie crumbs"),
    "pet feces": ("pet feces", "dog poop", "pet waste", "animal droppings"),
    "ring": ("ring", "gold ring", "metal ring", "wedding ring"),
    "socks": ("socks", "sock", "stocking"),
    "lego": ("lego", "lego brick", "toy brick", "building block"),
    "dust": ("dust", "dust bunnies", "lint", "dust balls"),
    "hair": ("hair", "hairs", "strands of hair", "pet hair"),
    "rice": ("rice", "rice grains", "grains of rice"),
    "coffee grounds": ("coffee grounds", "ground coffee", "coffee"),
    "glitter": ("glitter", "sparkles", "glitter flakes"),
    "cereal": ("cereal", "cheerios", "oat rings", "breakfast cereal"),
    "sand": ("sand", "grit", "dirt"),
    "earring": ("earring", "stud earring", "hoop earring", "jewelry"),
    "thumbtack": ("thumbtack", "push pin", "drawing pin", "tack"),
    "pill": ("pill", "tablet", "capsule", "medicine"),
    "safety pin": ("safety pin", "pin", "clasp pin"),
    "glass bead": ("glass bead", "bead", "glass beads"),
    "earbud": ("earbud", "earphone", "wireless earbud", "airpod"),
    "shoe": ("shoe", "sneaker", "slipper", "shoes"),
    "phone": ("phone", "smartphone", "cell phone", "mobile phone"),
    "book": ("book", "notebook", "paperback"),
    "liquid spill": ("liquid spill", "water spill", "puddle", "spilled liquid"),
    "pet vomit": ("pet vomit", "cat vomit", "dog vomit", "pet sick"),
    "glass shards": ("glass shards", "broken glass", "glass pieces"),
    "towel": ("towel", "cloth", "rag", "dish towel"),
    "toy ball": ("toy ball", "ball", "rubber ball", "bouncy ball"),
}
LARGE_FLOOR_SYNONYMS: dict[str, tuple[str, ...]] = {
    "gray carpet": ("gray carpet", "grey carpet", "gray rug", "charcoal carpet"),
    "wooden floor": ("wooden floor", "hardwood", "wood floor", "oak floor"),
    "zigzag carpet": ("zigzag carpet", "blue and orange chevron carpet", "patterned carpet"),
    "beige carpet": ("beige carpet", "tan carpet", "cream carpet", "light carpet"),
    "dark walnut": ("dark walnut", "dark wood floor", "dark hardwood", "walnut floor"),
    "herringbone parquet": ("herringbone parquet", "parquet", "herringbone wood floor"),
    "hexagon tiles": ("hexagon tiles", "hexagonal tiles", "white hex tile", "honeycomb tiles"),
    "speckled linoleum": ("speckled linoleum", "linoleum", "vinyl floor", "speckled tile"),
    "persian rug": ("persian rug", "oriental rug", "red patterned rug", "ornate rug"),
    "polka dot rug": ("polka dot rug", "dotted rug", "spotty rug", "colorful dot carpet"),
    "cork floor": ("cork floor", "cork", "cork tiles"),
    "polished concrete": ("polished concrete", "concrete floor", "gray concrete", "cement floor"),
}
