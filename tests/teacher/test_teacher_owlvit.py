"""OwlViTGrounder on tiny randomly initialised OWL-ViT / OWLv2 models saved to a temp dir."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from owl_tiny import frame, tiny_owl

from vlmvac.config import RunConfig
from vlmvac.pipeline.backends import GROUNDERS
from vlmvac.teacher import GrounderError, SimulatedVLM, query_frames
from vlmvac.teacher.owlvit import OwlViTGrounder

torch.set_num_threads(1)
transformers = pytest.importorskip("transformers")


@pytest.mark.parametrize("kind", ["owlvit", "owlv2"])
def test_tiny_owl_model_grounds_boxes_in_the_right_format(tmp_path, kind: str) -> None:
    path = tiny_owl(tmp_path, kind)
    g = OwlViTGrounder(path)
    assert g.kind == kind and kind in repr(g)
    f = frame()
    for count in (1, 3):
        boxes, scores = g.ground(f, "nails", count)
        assert boxes.dtype == np.float32 and boxes.shape == (count, 4)  # 16 patches >= count
        assert scores.shape == (count,) and np.all(np.diff(scores) <= 0)
        assert np.all((scores >= 0) & (scores <= 1))
        assert (
            np.all(boxes >= 0) and np.all(boxes[:, [0, 2]] <= 56) and np.all(boxes[:, [1, 3]] <= 40)
        )
        assert np.all(boxes[:, 2] > boxes[:, 0]) and np.all(boxes[:, 3] > boxes[:, 1])
    # the zero box head predicts a 4x4 grid of patch boxes: OWL-ViT's are relative to the
    # stretched frame, OWLv2's to the frame padded to a square (56x56), cut at its bottom edge
    boxes, _ = g.ground(f, "nails", 16)
    side = 56 if kind == "owlv2" else 40
    top = boxes[boxes[:, 1] == boxes[:, 1].min()]
    assert len(top) == 4 and np.allclose(top[:, 3] - top[:, 1], side / 4, atol=0.01)
    assert np.allclose(np.sort(top[:, 0]), [7, 21, 35, 49], atol=0.02)
    assert len(boxes) == (12 if kind == "owlv2" else 16)
    assert g.ground(f, "NONE", 2)[0].shape == (0, 4)
    assert len(OwlViTGrounder(path, box_threshold=1.01).ground(f, "nails", 2)[0]) == 0
    grounder = GROUNDERS[kind](RunConfig.from_options(grounder=kind, grounder_model=str(path)))
    # a random tiny model scores its proposals near 0: threshold 0 keeps them
    res = query_frames([f], SimulatedVLM(error_rate=0.0), grounder, threshold=0.0)
    assert res[0].status == "ok" and 1 <= len(res[0].label.boxes) <= 2


def test_missing_weights_say_how_to_provide_them(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    for path in (str(tmp_path / "nothing-here"), "google/owlvit-base-patch32"):
        with pytest.raises(GrounderError) as info:
            OwlViTGrounder(path)
        msg = str(info.value)
        assert "huggingface-cli download google/owlvit-base-patch32" in msg
        assert "--grounder-model PATH" in msg and path in msg
    with pytest.raises(GrounderError, match="huggingface-cli"):
        GROUNDERS["owlvit"](RunConfig(grounder="owlvit"))  # the default hub id, not cached here


def test_a_non_owl_model_is_refused(tmp_path) -> None:
    cfg = transformers.CLIPConfig(
        text_config=dict(
            hidden_size=16,
            intermediate_size=16,
            num_hidden_layers=1,
            num_attention_heads=2,
            vocab_size=10,
        ),
        vision_config=dict(
            hidden_size=16,
            intermediate_size=16,
            num_hidden_layers=1,
            num_attention_heads=2,
            image_size=16,
            patch_size=8,
        ),
    )
    cfg.save_pretrained(tmp_path)
    with pytest.raises(GrounderError, match="'clip' model"):
        OwlViTGrounder(str(tmp_path))
