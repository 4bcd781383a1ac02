"""The synthetic worlds' data tables (JSON), read by `vlmvac.sources.world.tables`."""
