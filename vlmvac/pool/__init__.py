"""The experience pool: Parquet tables per (run, day), content-addressed images, DuckDB views."""

from .catalog import (
    DamagedPartitionError,
    QueryStopped,
    ReadOnlyQueryError,
    StorageError,
    check_storage,
    format_result,
    query_readonly,
    refresh_catalog,
)
from .images import CorruptImageError, ImageStore, ImageTooLargeError, decode_image_file, image_sha
from .schema import TABLES, SchemaError, list_column_to_numpy, to_table
from .store import Pool, migrate_layout

__all__ = [
    "TABLES",
    "CorruptImageError",
    "DamagedPartitionError",
    "ImageStore",
    "ImageTooLargeError",
    "Pool",
    "QueryStopped",
    "ReadOnlyQueryError",
    "SchemaError",
    "StorageError",
    "check_storage",
    "decode_image_file",
    "format_result",
    "image_sha",
    "list_column_to_numpy",
    "migrate_layout",
    "query_readonly",
    "refresh_catalog",
    "to_table",
]
