"""The experience pool: Parquet tables per (run, day), content-addressed images, DuckDB views."""

from .catalog import ReadOnlyQueryError, format_result, query_readonly, refresh_catalog
from .images import CorruptImageError, ImageStore, decode_image_file, image_sha
from .schema import TABLES, SchemaError, list_column_to_numpy, to_table
from .store import Pool

__all__ = [
    "TABLES",
    "CorruptImageError",
    "ImageStore",
    "Pool",
    "ReadOnlyQueryError",
    "SchemaError",
    "decode_image_file",
    "format_result",
    "image_sha",
    "list_column_to_numpy",
    "query_readonly",
    "refresh_catalog",
    "to_table",
]
