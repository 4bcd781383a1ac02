"""The ways a VLM names the large world's items and floors: more names for the paper's, and names
for the new ones (a VLM names one thing many ways, and the clusters have to cope with it)."""

from __future__ import annotations

from vlmvac.sources.world.paper.names import ITEM_SYNONYMS
from vlmvac.sources.world.tables import names

LARGE_ITEM_SYNONYMS = {**ITEM_SYNONYMS, **names("large", "more item names")}
LARGE_FLOOR_SYNONYMS = names("large", "floor names")
