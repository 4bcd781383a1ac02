"""Arrow schemas of the experience-pool tables and a validating row-to-table converter."""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence

import numpy as np
import pyarrow as pa


def _f(name: str, typ: pa.DataType, nullable: bool = True) -> pa.Field:
    return pa.field(name, typ, nullable=nullable)


_STR, _I64, _F64, _BOOL = pa.string(), pa.int64(), pa.float64(), pa.bool_()
_TS = pa.timestamp("us", tz="UTC")
_KEY = [
    _f("robot_id", _STR, False),  # the robot whose run it is (robot-0 for a single robot)
    _f("run_id", _STR, False),
    _f("method", _STR, False),
    _f("seed", _I64, False),
    _f("day", _I64, False),
]

FRAMES = pa.schema(
    _KEY
    + [
        _f("frame_id", _STR, False),
        _f("image_sha", _STR),  # null for a frame file that could not be decoded
        _f("height", _I64, False),
        _f("width", _I64, False),
        _f("room", _STR),
        _f("source", _STR, False),
        _f("gate_score", _F64, False),  # what the gate compared with its threshold
        _f("conf_score", _F64),  # the student's top confidence alone (what metrics see)
        _f("ood_factor", _F64),  # familiarity in (0, 1]; the gate used it when ood_gate is on
        # The student's detections at the gate, so a finished run can be re-scored offline.
        _f("pred_boxes", pa.list_(pa.float32())),
        _f("pred_scores", pa.list_(pa.float32())),
        _f("pred_classes", pa.list_(_I64)),
        _f("queried", _BOOL, False),
        _f("deferred", _BOOL, False),
        _f("error", _STR),  # why the frame was skipped (unreadable file), else null
    ]
)

EXPERIENCES = pa.schema(
    _KEY
    + [
        _f("frame_id", _STR, False),
        _f("image_sha", _STR, False),
        _f("status", _STR, False),
        _f("raw_answer", _STR),
        _f("error", _STR),
        _f("item", _STR),
        _f("action", _STR),
        _f("count", _I64),
        _f("floor", _STR),
        _f("boxes", pa.list_(pa.float32())),
        _f("classes", pa.list_(_I64)),
        _f("embedding", pa.list_(pa.float32())),
        _f("model", _STR),
        _f("prompt_version", _STR),
        _f("latency_s", _F64),
        _f("prompt_tokens", _I64),
        _f("completion_tokens", _I64),
        _f("cached", _BOOL),
        _f("audit", _BOOL),  # asked only to score the student (never trained on)
    ]
)

BUFFER = pa.schema(
    _KEY
    + [
        _f("frame_id", _STR, False),
        _f("image_sha", _STR, False),
        _f("cluster", _I64),
        _f("source_day", _I64, False),
    ]
)

DAILY_METRICS = pa.schema(
    _KEY
    + [
        _f("room", _STR),
        _f("f1", _F64),
        _f("precision", _F64),
        _f("recall", _F64),
        _f("f1_teacher", _F64),
        _f("precision_teacher", _F64),
        _f("recall_teacher", _F64),
        # The paper's F1: P and R averaged over the two classes vs the teacher, conf 0.9, IoU 0.5.
        _f("f1_paper", _F64),
        _f("precision_paper", _F64),
        _f("recall_paper", _F64),
        # The teacher's own labels vs the truth (vlmvac.metrics.teacher); null without truth.
        _f("teacher_f1", _F64),
        _f("teacher_box_iou", _F64),
        _f("teacher_naming_inconsistency", _F64),
        _f("teacher_hallucination", _F64),
        _f("failed", _I64),  # teacher requests that failed (the day is then not done)
        _f("frames", _I64, False),
        _f("queries", _I64, False),
        _f("deferred", _I64, False),
        _f("audits", _I64),  # confident frames also asked, to score the student vs the teacher
        _f("parse_errors", _I64, False),
        # Avoid answers the grounder found no box for (never trained on); null in older days.
        _f("ungrounded", _I64),
        _f("skipped", _I64),  # unreadable frame files
        _f("train_samples", _I64, False),
        _f("train_steps", _I64, False),
        _f("train_sample_steps", _I64, False),
        _f("train_seconds", _F64, False),
        _f("train_threads", _I64),  # torch threads the fit ran on; null in older days
        _f("energy_j", _F64, False),
        _f("energy_source", _STR, False),
        _f("wall_seconds", _F64, False),
        _f("stage_seconds", _STR),
        _f("created_at", _TS, False),
    ]
)

HOLDOUT_METRICS = pa.schema(
    _KEY
    + [
        _f("room", _STR, False),
        _f("frames", _I64, False),
        _f("f1", _F64),
        _f("precision", _F64),
        _f("recall", _F64),
    ]
)

CLUSTER_EVAL = pa.schema(
    _KEY
    + [
        _f("feature", _STR, False),
        _f("frames", _I64, False),
        _f("clusters", _I64, False),
        _f("purity", _F64),
        _f("weighted_purity", _F64),
        _f("nmi", _F64),
        _f("ari", _F64),
        _f("seconds", _F64),
        _f("created_at", _TS, False),
    ]
)

RUNS = pa.schema(_KEY + [_f("config_json", _STR, False), _f("created_at", _TS, False)])

TABLES: dict[str, pa.Schema] = {
    "frames": FRAMES,
    "experiences": EXPERIENCES,
    "buffer": BUFFER,
    "daily_metrics": DAILY_METRICS,
    "runs": RUNS,
    "holdout_metrics": HOLDOUT_METRICS,
    "cluster_eval": CLUSTER_EVAL,
}


class SchemaError(ValueError):
    """Rows that do not fit a pool table's schema; the message names the table and column."""


def schema_for(name: str) -> pa.Schema:
    """The schema of table `name`, with a clear error for an unknown table."""
    try:
        return TABLES[name]
    except KeyError:
        raise SchemaError(f"unknown pool table {name!r}; tables: {', '.join(TABLES)}") from None


def _now() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


def _flatten_arrays(values: Sequence[object]) -> list[object]:
    # numpy arrays (e.g. (n, 4) boxes) go into list columns flattened
    return [v.ravel() if isinstance(v, np.ndarray) else v for v in values]


def _column(table: str, field: pa.Field, values: Sequence[object]) -> pa.Array:
    if pa.types.is_list(field.type):
        values = _flatten_arrays(values)
    try:
        arr = pa.array(values, type=field.type)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError, OverflowError) as e:
        for i, v in enumerate(values):
            try:
                pa.array([v], type=field.type)
            except Exception:  # noqa: BLE001 - locate the first bad row for the message
                raise SchemaError(
                    f"{table}: column {field.name!r} expects {field.type}, "
                    f"got {v!r} ({type(v).__name__}) in row {i}"
                ) from e
        raise SchemaError(f"{table}: column {field.name!r} expects {field.type}: {e}") from e
    return arr


def _check_nulls(table: str, field: pa.Field, arr: pa.Array | pa.ChunkedArray) -> None:
    if not field.nullable and arr.null_count:
        row = arr.is_null().to_pylist().index(True)
        raise SchemaError(f"{table}: column {field.name!r} must not be null (row {row})")


def to_table(name: str, rows: list[dict] | pa.Table) -> pa.Table:
    """Validate rows (dicts or an Arrow table) and cast them to table `name`'s schema.

    Missing nullable columns become null; a missing `created_at` is filled with now (UTC).
    Unknown columns, missing required columns, nulls in required columns and values that do not
    convert raise SchemaError naming the table and the column.
    """
    schema = schema_for(name)
    if isinstance(rows, pa.Table):
        return _cast_table(name, schema, rows)
    n = len(rows)
    present: set[str] = set()
    for i, row in enumerate(rows):
        unknown = set(row) - set(schema.names)
        if unknown:
            raise SchemaError(
                f"{name}: unknown column(s) {sorted(unknown)} in row {i}; "
                f"columns: {', '.join(schema.names)}"
            )
        present.update(row)
    arrays = []
    for field in schema:
        if field.name not in present:
            arrays.append(_missing(name, field, n))
            continue
        arr = _column(name, field, [row.get(field.name) for row in rows])
        _check_nulls(name, field, arr)
        arrays.append(arr)
    return pa.Table.from_arrays(arrays, schema=schema)


def _missing(table: str, field: pa.Field, n: int) -> pa.Array:
    if field.name == "created_at":
        return pa.array([_now()] * n, type=field.type)
    if not field.nullable and n:
        raise SchemaError(f"{table}: missing required column {field.name!r}")
    return pa.nulls(n, type=field.type)


def _cast_table(name: str, schema: pa.Schema, table: pa.Table) -> pa.Table:
    unknown = set(table.column_names) - set(schema.names)
    if unknown:
        raise SchemaError(f"{name}: unknown column(s) {sorted(unknown)}")
    arrays = []
    for field in schema:
        if field.name not in table.column_names:
            arrays.append(_missing(name, field, table.num_rows))
            continue
        col = table.column(field.name)
        try:
            col = col.cast(field.type)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError, pa.ArrowTypeError) as e:
            raise SchemaError(
                f"{name}: column {field.name!r} expects {field.type}, has {col.type}: {e}"
            ) from e
        _check_nulls(name, field, col)
        arrays.append(col)
    return pa.Table.from_arrays(arrays, schema=schema)


def list_column_to_numpy(table: pa.Table, column: str, width: int | None = None) -> np.ndarray:
    """A list<float> column as an (n, width) numpy array (rows must be non-null, equal length)."""
    col = table.column(column).combine_chunks()
    if col.null_count:
        raise ValueError(f"column {column!r} has {col.null_count} null row(s)")
    flat = col.flatten().to_numpy(zero_copy_only=False)
    n = len(col)
    if width is None:
        width = len(flat) // n if n else 0
    if len(flat) != n * width:
        raise ValueError(f"column {column!r} rows are not all of length {width}")
    return flat.reshape(n, width)
