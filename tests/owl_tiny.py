"""Tiny randomly initialised OWL-ViT / OWLv2 models saved to a folder, and a frame to ground on:
shared by tests/teacher/ and tests/sources/test_real_sources.py. Importing it skips the importing
module where transformers is not installed."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from vlmvac.types import AVOID, Frame, Label

torch.set_num_threads(1)  # as the OWL tests always ran, whichever module imports this first
transformers = pytest.importorskip("transformers")


def tiny_owl(root, kind: str) -> str:
    """Save a ~100 k-parameter random OWL model + processor (a 54-token CLIP vocab) under root."""
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    letters = "abcdefghijklmnopqrstuvwxyz"
    vocab.update({c: len(vocab) for c in letters})
    vocab.update({c + "</w>": len(vocab) for c in letters})
    (root / "vocab.json").write_text(json.dumps(vocab))
    (root / "merges.txt").write_text("#version: 0.2\n")
    tok = transformers.CLIPTokenizer(
        vocab=str(root / "vocab.json"), merges=str(root / "merges.txt")
    )
    tower = dict(hidden_size=32, intermediate_size=37, num_hidden_layers=1, num_attention_heads=2)
    text = dict(
        tower,
        vocab_size=len(vocab),
        max_position_embeddings=16,
        bos_token_id=0,
        eos_token_id=1,
        pad_token_id=1,
    )
    vision = dict(tower, image_size=32, patch_size=8)
    if kind == "owlv2":
        cfg = transformers.Owlv2Config(text_config=text, vision_config=vision, projection_dim=32)
        model = transformers.Owlv2ForObjectDetection(cfg)
        image_proc = transformers.Owlv2ImageProcessorPil(size={"height": 32, "width": 32})
        proc = transformers.Owlv2Processor(image_processor=image_proc, tokenizer=tok)
    else:
        cfg = transformers.OwlViTConfig(text_config=text, vision_config=vision, projection_dim=32)
        model = transformers.OwlViTForObjectDetection(cfg)
        image_proc = transformers.OwlViTImageProcessorPil(
            size={"height": 32, "width": 32}, crop_size={"height": 32, "width": 32}
        )
        proc = transformers.OwlViTProcessor(image_processor=image_proc, tokenizer=tok)
    with torch.no_grad():  # a zero box head leaves the grid prior: one patch-sized box per patch
        model.box_head.dense2.weight.zero_()
        model.box_head.dense2.bias.zero_()
    out = root / kind
    model.save_pretrained(out)
    proc.save_pretrained(out)
    return str(out)


def frame(h: int = 40, w: int = 56) -> Frame:
    img = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    truth = Label(
        "nails",
        "avoid",
        2,
        "wooden floor",
        np.array([[2, 2, 9, 9], [20, 5, 30, 15]], np.float32),
        np.full(2, AVOID),
    )
    return Frame("o1", img, 1, "wooden floor", truth)
