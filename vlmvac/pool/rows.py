"""Rows of the pool tables as the day writes them, and labels and detections read back.

Columns left out are null (or, for `created_at`, now): see `schema.py` for every column.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict
from typing import Any

import numpy as np

from vlmvac.config import DEFAULT_ROBOT
from vlmvac.types import Detections, Frame, Label


def run_keys(run_id: str, method: str, seed: int, day: int, robot_id: str = DEFAULT_ROBOT) -> dict:
    """The key columns every table starts with."""
    return {"robot_id": robot_id, "run_id": run_id, "method": method, "seed": seed, "day": day}


def frame_row(
    keys: dict,
    frame: Frame,
    sha: str,
    source: str,
    gate: tuple[float, float, float],
    dets: Detections,
    queried: bool,
    status: str | None,
) -> dict:
    """A gated frame; gate: (score, confidence, familiarity), status: the answer's (None: none)."""
    gate_score, conf, ood = gate
    return {
        **keys,
        "frame_id": frame.frame_id,
        "image_sha": sha,
        "height": int(frame.image.shape[0]),
        "width": int(frame.image.shape[1]),
        "room": frame.room,
        "source": source,
        "gate_score": float(gate_score),
        "conf_score": float(conf),
        "ood_factor": float(ood),
        "pred_boxes": np.asarray(dets.boxes, np.float32).reshape(-1).tolist(),
        "pred_scores": np.asarray(dets.scores, np.float32).reshape(-1).tolist(),
        "pred_classes": np.asarray(dets.classes, np.int64).reshape(-1).tolist(),
        "queried": queried and status != "deferred",
        "deferred": status == "deferred",
        "error": None,
    }


def skipped_frame_row(keys: dict, name: str, source: str, reason: str) -> dict:
    """A frame file that could not be read: recorded, not lost silently."""
    return {
        **keys,
        "frame_id": name,
        "image_sha": None,
        "height": 0,
        "width": 0,
        "room": None,
        "source": source,
        "gate_score": float("nan"),
        "queried": False,
        "deferred": False,
        "error": reason,
    }


def experience_row(
    keys: dict, result: Any, sha: str, audit: bool, embedding: np.ndarray | None
) -> dict:
    """One teacher answer (a `TeacherResult`) with its label and, when answered, its embedding."""
    lab = result.label
    return {
        **keys,
        "frame_id": result.frame_id,
        "image_sha": sha,
        "status": result.status,
        "raw_answer": capped(result.raw),
        "error": result.error_text,
        "item": lab.item if lab else None,
        "action": lab.action if lab else None,
        "count": int(lab.count) if lab else None,
        "floor": lab.floor if lab else None,
        "boxes": lab.boxes.astype(np.float32).reshape(-1).tolist() if lab else [],
        "classes": lab.classes.astype(np.int64).tolist() if lab else [],
        "embedding": None if embedding is None else embedding.tolist(),
        "model": result.model,
        "prompt_version": result.prompt_version,
        "latency_s": float(result.latency_s),
        "prompt_tokens": int(result.prompt_tokens),
        "completion_tokens": int(result.completion_tokens),
        "cached": bool(result.cached),
        "audit": audit,
    }


RAW_ANSWER_MAX = 4000  # the parser's own limit: anything longer is a parse error anyway


def capped(raw: str) -> str:
    """`raw` cut to RAW_ANSWER_MAX characters, saying how long it was."""
    if len(raw) <= RAW_ANSWER_MAX:
        return raw
    return f"{raw[:RAW_ANSWER_MAX]}... [cut: {len(raw)} characters]"


def label_from_row(row: dict) -> Label:
    """The teacher's label stored in an experience row."""
    boxes = np.asarray(row["boxes"] or [], np.float32).reshape(-1, 4)
    classes = np.asarray(row["classes"] or [], np.int64)
    return Label(row["item"], row["action"], int(row["count"] or 0), row["floor"], boxes, classes)


def detections_from_row(row: Mapping) -> Detections:
    """The gating student's detections stored with a frame (`frames.pred_*`)."""
    boxes = np.asarray(row.get("pred_boxes") or [], np.float32).reshape(-1, 4)
    scores = np.asarray(row.get("pred_scores") or [], np.float32)
    classes = np.asarray(row.get("pred_classes") or [], np.int64)
    return Detections(boxes, scores, classes)


def buffer_row(keys: dict, frame_id: str, sha: str, cluster: int | None, source_day: int) -> dict:
    """One frame of tonight's replay buffer."""
    return {
        **keys,
        "frame_id": frame_id,
        "image_sha": sha,
        "cluster": None if cluster is None else int(cluster),
        "source_day": int(source_day),
    }


def holdout_row(keys: dict, room: str, frames: int, m: Any) -> dict:
    """Tonight's student on the held-out frames of one room (`m`: precision, recall, f1)."""
    return {
        **keys,
        "room": room,
        "frames": frames,
        "f1": m.f1,
        "precision": m.precision,
        "recall": m.recall,
    }


def metrics_row(
    keys: dict, room: str | None, counts: Any, scores: Any, trained: Any, seconds: dict
) -> dict:
    """The day's `daily_metrics` row from its `Counts`, `Scores`, `Trained` and stage seconds."""
    return {
        **keys,
        "room": room,
        **asdict(scores),
        **asdict(counts),
        "train_samples": trained.samples,
        "train_steps": trained.steps,
        "train_sample_steps": trained.sample_steps,
        "train_seconds": trained.seconds,
        "train_threads": trained.threads,
        "energy_j": trained.energy_j,
        "energy_source": trained.energy_source,
        "wall_seconds": float(sum(seconds.values())),
        "stage_seconds": json.dumps({k: round(v, 3) for k, v in seconds.items()}),
    }


def run_row(keys: dict, config: dict) -> dict:
    """A run's registration: its configuration as JSON."""
    return {**keys, "config_json": json.dumps(config)}


def cluster_eval_rows(keys: dict, result: dict) -> list[dict]:
    """One row per feature space of a `run_cluster_eval` result."""
    cols = ("purity", "weighted_purity", "nmi", "ari", "seconds")
    return [
        {
            **keys,
            "feature": name,
            "frames": result["frames"],
            "clusters": result["clusters"],
            **{k: m.get(k) for k in cols},
        }
        for name, m in result["features"].items()
    ]
