"""The ways a VLM names the paper world's items and floors: canonical name first."""

from __future__ import annotations

from vlmvac.sources.world.tables import names

ITEM_SYNONYMS = names("paper", "item names")
FLOOR_SYNONYMS = names("paper", "floor names")
