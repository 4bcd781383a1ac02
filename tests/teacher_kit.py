"""What the teacher tests share: the `vlm` grounder and an OpenAI-compatible teacher on the loopback
stub, a few noise frames, and the simulated teacher's paper frames and one-knob profiles
(tests/teacher/, tests/faults/)."""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np
from openai_stub import OpenAIStub

from vlmvac.sources.world import make_day
from vlmvac.teacher import OpenAIVLM, VLMGrounder
from vlmvac.teacher.profile import TeacherProfile, make_profile
from vlmvac.types import Frame

KEY = "sk-test-Zq8v3NnW1rTy5uIo9pAs"
RATE = 0.25  # each knob's rate in the rate tests: large enough to see, small enough to count


@lru_cache(maxsize=1)
def paper_frames() -> tuple:
    """Days 1-3 of world seed 0 at 64 px: 832 frames over the three rooms."""
    return tuple(f for d in (1, 2, 3) for f in make_day(0, d, image_size=64))


def stub_vlm(stub, sleeps: list[float] | None = None, **kw) -> OpenAIVLM:
    """An OpenAI-compatible teacher on `stub` (an OpenAIStub or a base URL) whose backoff sleeps
    are appended to `sleeps` instead of slept."""
    sleep = sleeps.append if sleeps is not None else lambda s: None
    url = stub if isinstance(stub, str) else stub.base_url
    return OpenAIVLM(base_url=url, api_key="sk-test", sleep=sleep, **kw)


def noise_frames(n: int) -> list[Frame]:
    """n frames of 16 x 16 random pixels (seed 0), day 1."""
    rng = np.random.default_rng(0)
    return [Frame(f"f{i}", rng.integers(0, 255, (16, 16, 3), np.uint8), 1) for i in range(n)]


def vlm_grounder(stub: OpenAIStub, box_format: str = "pixels", **kw) -> VLMGrounder:
    """The `vlm` grounder: a qwen2.5-vl on the stub, asked for boxes in `box_format`."""
    vlm = OpenAIVLM("qwen2.5-vl", base_url=stub.base_url, api_key=KEY, timeout_s=5.0, **kw)
    return VLMGrounder(vlm, box_format=box_format)


def only(knob: str, rate: float = RATE, consistency: float = 0.0) -> TeacherProfile:
    """A profile with one knob at `rate`, every other rate at 0, errors independent per frame
    unless `consistency` says otherwise."""
    changes = {knob: rate, "consistency": consistency}
    return dataclasses.replace(make_profile("oracle"), name="test", **changes)
