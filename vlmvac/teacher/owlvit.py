"""The paper's grounder: OWL-ViT (or OWLv2) boxes for the item the VLM named, local weights only."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vlmvac.teacher.base import GrounderError
from vlmvac.teacher.parse import NONE_ITEM, normalise_item
from vlmvac.types import Frame, empty_boxes

if TYPE_CHECKING:
    from vlmvac.config import RunConfig

DEFAULT_MODEL = "google/owlvit-base-patch32"


def _not_found(model_path: str, why: str) -> str:
    return (
        f"OWL-ViT weights not found at {model_path!r} (looked in that folder and the local Hugging "
        f"Face cache, offline: {why}). Download them once on a machine with "
        f"internet, e.g. `huggingface-cli download {DEFAULT_MODEL} --local-dir owlvit` (or "
        "google/owlv2-base-patch16-ensemble), copy the folder here and pass it with "
        "--grounder-model PATH."
    )


def _missing(model_path: str, err: Exception) -> GrounderError:
    return GrounderError(_not_found(model_path, type(err).__name__))


def weights_problem(model_path: str) -> str:
    """Why no weights are at `model_path` without a download ("" when a folder there, or the
    local Hugging Face cache under that id, has the model's config.json)."""
    folder = Path(model_path).expanduser()
    if folder.is_dir():
        return (
            "" if (folder / "config.json").is_file() else _not_found(model_path, "no config.json")
        )
    try:
        from huggingface_hub import try_to_load_from_cache

        cached = try_to_load_from_cache(model_path, "config.json")
    except Exception:  # not a hub id (a path that is not there), or no huggingface_hub
        cached = None
    return (
        "" if isinstance(cached, str) else _not_found(model_path, "no such folder or cache entry")
    )


class OwlViTGrounder:
    """Text-queried open-vocabulary detection: top-N boxes for `item` (N = count, at least 1)."""

    name = "owlvit"

    def __init__(self, model_path: str, device: str = "cpu", box_threshold: float = 0.0):
        import transformers

        self.model_path = str(model_path)
        self.device = device
        self.box_threshold = float(box_threshold)
        try:
            config = transformers.AutoConfig.from_pretrained(self.model_path, local_files_only=True)
        except (OSError, ValueError) as e:
            raise _missing(self.model_path, e) from None
        kinds = {
            "owlvit": (transformers.OwlViTProcessor, transformers.OwlViTForObjectDetection),
            "owlv2": (transformers.Owlv2Processor, transformers.Owlv2ForObjectDetection),
        }
        if config.model_type not in kinds:
            raise GrounderError(
                f"{self.model_path!r} is a {config.model_type!r} model; the grounder needs OWL-ViT "
                "(owlvit) or OWLv2 (owlv2) weights"
            )
        self.kind = config.model_type
        processor_cls, model_cls = kinds[self.kind]
        try:
            self.processor = processor_cls.from_pretrained(self.model_path, local_files_only=True)
            model = model_cls.from_pretrained(self.model_path, local_files_only=True)
        except (OSError, ValueError) as e:
            raise _missing(self.model_path, e) from None
        self.model = model.to(device).eval()

    @classmethod
    def local_problem(cls, cfg: RunConfig) -> tuple[str, str] | None:
        """(field, why) when the run's weights are not on this machine, else None."""
        why = weights_problem(cfg.grounding.model or DEFAULT_MODEL)
        return ("grounder_model" if cfg.grounding.model else "grounder", why) if why else None

    def __repr__(self) -> str:
        return f"OwlViTGrounder({self.model_path!r}, kind={self.kind!r}, device={self.device!r})"

    def ground(self, frame: Frame, item: str, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Boxes (N, 4) float32 pixel xyxy in the original frame and their scores, best first."""
        import torch

        if normalise_item(item) == NONE_ITEM or not item.strip():
            return empty_boxes(), np.zeros((0,), np.float32)
        h, w = frame.image.shape[:2]
        inputs = self.processor(text=[[item]], images=[frame.image], return_tensors="pt")
        inputs = {k: v.to(self.device) for k, v in inputs.items()}
        with torch.inference_mode():
            out = self.model(**inputs)
        scores = torch.sigmoid(out.logits[0, :, 0]).float().cpu().numpy()
        cx, cy, bw, bh = out.pred_boxes[0].float().cpu().numpy().T
        # OWLv2 pads the image to a square at the bottom/right before resizing: boxes are
        # relative to that square. OWL-ViT stretches the image, so boxes are relative to it.
        sx, sy = (max(h, w), max(h, w)) if self.kind == "owlv2" else (w, h)
        boxes = np.stack(
            [(cx - bw / 2) * sx, (cy - bh / 2) * sy, (cx + bw / 2) * sx, (cy + bh / 2) * sy], axis=1
        )
        boxes = np.clip(boxes, 0, np.array([w, h, w, h], np.float32))
        # Drop boxes that are empty inside the frame (e.g. in OWLv2's padding) or under threshold.
        keep = (
            (scores >= self.box_threshold)
            & (boxes[:, 2] > boxes[:, 0])
            & (boxes[:, 3] > boxes[:, 1])
        )
        boxes, scores = boxes[keep], scores[keep]
        order = np.argsort(-scores, kind="stable")[: max(int(count), 1)]
        return boxes[order].astype(np.float32), scores[order].astype(np.float32)
