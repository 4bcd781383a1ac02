"""The ways a VLM names the paper world's items and floors: canonical name first."""

from __future__ import annotations

ITEM_SYNONYMS: dict[str, tuple[str, ...]] = {
    "crumbs": ("crumbs", "food crumbs", "bread crumbs", "crumb"),
    "sprinkles": ("sprinkles", "candy sprinkles", "colorful sprinkles"),
    "NONE": ("NONE", "nothing", "none"),
    "pet feces": ("pet feces", "dog poop", "pet waste"),
    "ring": ("ring", "gold ring", "metal ring"),
    "chair leg": ("chair leg", "table leg", "furniture leg"),
    "socks": ("socks", "sock"),
    "puzzle piece": ("puzzle piece", "jigsaw piece", "puzzle pieces"),
    "paperclip": ("paperclip", "paper clip", "paper clips"),
    "USB drive": ("USB drive", "flash drive", "usb stick"),
    "nails": ("nails", "screws", "nail"),
    "lego": ("lego", "lego brick", "toy brick"),
}
FLOOR_SYNONYMS: dict[str, tuple[str, ...]] = {
    "gray carpet": ("gray carpet", "grey carpet", "gray rug"),
    "wooden floor": ("wooden floor", "hardwood", "wood floor"),
    "zigzag carpet": ("zigzag carpet", "blue and orange chevron carpet", "patterned carpet"),
}
