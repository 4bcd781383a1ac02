"""The `vlm` grounder: the teacher's own model asked for boxes, against the loopback stub; every
box convention parsed."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from openai_stub import OpenAIStub, Reply, is_ground_request, request_image, request_text
from teacher_kit import KEY, vlm_grounder

from vlmvac.settings import GROUNDER_BOX_FORMATS
from vlmvac.teacher import (
    BOX_FORMATS,
    AmbiguousBoxFormat,
    NoBox,
    OpenAIVLM,
    ReplyCache,
    TeacherTimeout,
    VLMGrounder,
    parse_boxes,
    query_frames,
)
from vlmvac.teacher.vlm_ground import GROUND_PROMPT_VERSION, BoxParseError, smart_resize
from vlmvac.types import Frame

W, H = 200, 100


def frame(i: int = 0, w: int = W, h: int = H) -> Frame:
    img = np.random.default_rng(i).integers(0, 255, (h, w, 3), dtype=np.uint8)
    return Frame(f"f{i}", img, 1)


# ------------------------------------------------------------------ parsing, every convention

PIXEL = [[10.0, 20.0, 50.0, 60.0]]


@pytest.mark.parametrize(
    "answer",
    [
        '{"boxes": [[10, 20, 50, 60]]}',  # what the prompt asks for
        'Sure!\n```json\n{"boxes": [[10, 20, 50, 60]]}\n```\nHope it helps.',
        '[{"bbox_2d": [10, 20, 50, 60], "label": "nail"}]',
        '{"objects": [{"x1": 10, "y1": 20, "x2": 50, "y2": 60}]}',
        '[{"xmin": 10, "ymin": 20, "xmax": 50, "ymax": 60}]',
        '[{"x": 10, "y": 20, "width": 40, "height": 40}]',  # top-left and size, by name
        "{'boxes': [[10, 20, 50, 60]]} and [[10, 20, 50, 60]]",  # not JSON, then JSON
        '<think>maybe [0, 0, 5, 5]?</think>\n{"boxes": [[10, 20, 50, 60]]}',  # reasoning first
        "the nail (10,20),(50,60)",
    ],
)
def test_boxes_are_found_in_any_wrapping_and_read_as_declared(answer: str) -> None:
    assert parse_boxes(answer, W, H, box_format="pixels").tolist() == PIXEL


# Each family's documented answer for one box, on a 640 x 480 frame: pixels [160, 120, 320, 360].
FW, FH = 640, 480
TRUE = [160.0, 120.0, 320.0, 360.0]
FAMILIES = [
    # Qwen2-VL: box tokens on 0-1000 (vLLM drops the special tokens unless asked to keep them)
    (
        "qwen2-vl",
        "<|object_ref_start|>nail<|object_ref_end|><|box_start|>(250,250),(500,750)<|box_end|>",
    ),
    ("qwen2-vl", "nail(250,250),(500,750)"),
    # Qwen2.5-VL: JSON bbox_2d in pixels of its input, resized to 644 x 476 (smart_resize)
    ("qwen2.5-vl", '```json\n[\n\t{"bbox_2d": [161, 119, 322, 357], "label": "nail"}\n]\n```'),
    ("resized", '[{"bbox_2d": [161, 119, 322, 357], "label": "nail"}]'),
    # Gemini: box_2d as [ymin, xmin, ymax, xmax] on 0-1000
    ("gemini", '```json\n[\n  {"box_2d": [250, 250, 750, 500], "label": "nail"}\n]\n```'),
    ("auto", '[{"box_2d": [250, 250, 750, 500], "label": "nail"}]'),  # only Gemini's key
    # GPT-4o: pixels of the image sent, as the prompt asks
    ("gpt-4o", '{"boxes": [[160, 120, 320, 360]]}'),
    ("pixels", '```json\n{"boxes": [[160, 120, 320, 360]]}\n```'),
    ("0-1000", '{"boxes": [[250, 250, 500, 750]]}'),
    ("0-1", '{"boxes": [[0.25, 0.25, 0.5, 0.75]]}'),
    ("auto", '{"boxes": [[0.25, 0.25, 0.5, 0.75]]}'),  # pixels under 1.25 are no box
]


@pytest.mark.parametrize(("box_format", "answer"), FAMILIES, ids=[f for f, _ in FAMILIES])
def test_each_familys_documented_answer_lands_on_the_frames_pixels(box_format, answer) -> None:
    assert parse_boxes(answer, FW, FH, box_format=box_format).tolist() == [TRUE]


@pytest.mark.parametrize("box_format", ["florence-2", "auto"])
def test_florence_2_location_bins_are_read_at_their_centre(box_format: str) -> None:
    # Florence-2's <OD> answer: x1 y1 x2 y2 as bins of 1/1000 of the side (floor of x / 0.64)
    answer = "</s><s>nail<loc_250><loc_250><loc_500><loc_750></s>"
    boxes = parse_boxes(answer, FW, FH, box_format=box_format)
    assert boxes[0].tolist() == pytest.approx([160.32, 120.24, 320.32, 360.24], abs=1e-3)
    assert np.abs(boxes[0] - TRUE).max() < 0.65  # within one bin (0.64 px) of the truth


def test_qwen2_5_vl_boxes_are_rescaled_from_its_resized_input() -> None:
    """Past max_pixels its input is far smaller than the frame: 5000 x 5000 -> 3556 x 3556."""
    assert smart_resize(5000, 5000) == (3556, 3556)
    answer = '[{"bbox_2d": [889, 1778, 1778, 3556], "label": "nail"}]'
    boxes = parse_boxes(answer, 5000, 5000, box_format="qwen2.5-vl")
    assert boxes.tolist() == [[1250, 2500, 2500, 5000]]
    assert parse_boxes(answer, 5000, 5000, box_format="pixels").tolist() == [
        [889, 1778, 1778, 3556]
    ]


@pytest.mark.parametrize(
    ("h", "w"),
    [(480, 640), (100, 200), (28, 28), (3000, 4000), (5000, 5000), (30, 6000), (4480, 28)],
)
def test_smart_resize_is_the_qwen_processors(h: int, w: int) -> None:
    ref = pytest.importorskip("transformers.models.qwen2_vl.image_processing_qwen2_vl")
    assert smart_resize(h, w) == tuple(ref.smart_resize(h, w, 28, 3136, 12845056))


@pytest.mark.parametrize(
    ("answer", "w", "h", "declared", "box"),
    [
        # Qwen2-VL's 0-1000 tokens on a 640 x 480 frame, whose pixels they fit too
        ("nail(250,250),(500,500)", 640, 480, "qwen2-vl", [160, 120, 320, 240]),
        # 0-1000 under a plain key on a frame of 800 px or more
        ('{"boxes": [[250, 250, 500, 750]]}', 1024, 768, "0-1000", [256, 192, 512, 576]),
        # Qwen2.5-VL's bbox_2d: its resized input or 0-1000 (Qwen3-VL's) are both on the frame
        ('[{"bbox_2d": [161, 119, 322, 357]}]', 640, 480, "qwen2.5-vl", TRUE),
        # under bbox: corners, or COCO's [x, y, w, h]
        ('[{"bbox": [160, 120, 320, 360]}]', 640, 480, "gpt-4o", TRUE),
        # what GPT-4o answers, which 0-1000 reads too
        ('{"boxes": [[160, 120, 320, 360]]}', 640, 480, "gpt-4o", TRUE),
    ],
)
def test_auto_gives_no_box_for_an_answer_that_could_be_either(answer, w, h, declared, box):
    with pytest.raises(AmbiguousBoxFormat, match="--grounder-box-format") as e:
        parse_boxes(answer, w, h)
    assert isinstance(e.value, NoBox) and len(e.value.readings) >= 2
    assert parse_boxes(answer, w, h, box_format=declared).tolist() == [box]


@pytest.mark.parametrize(
    ("answer", "w", "h", "box"),
    [
        ('{"boxes": [[50, 200, 250, 600]]}', W, H, PIXEL[0]),  # past the frame: not pixels
        ('{"boxes": [[1300, 500, 1500, 700]]}', 1920, 1080, [1300, 500, 1500, 700]),  # past 1000
        ('{"boxes": [[100, 100, 500, 500]]}', 1000, 1000, [100, 100, 500, 500]),  # the same
    ],
)
def test_auto_reads_what_the_numbers_settle(answer: str, w: int, h: int, box: list) -> None:
    assert parse_boxes(answer, w, h).tolist() == [box]


def test_every_box_format_is_a_config_choice_and_says_what_it_reads() -> None:
    with pytest.raises(ValueError, match="unknown box format 'qwen'"):
        VLMGrounder(object(), box_format="qwen")
    assert tuple(BOX_FORMATS) == GROUNDER_BOX_FORMATS
    assert all(fmt.says for fmt in BOX_FORMATS.values())
    doc = (Path(__file__).parents[2] / "docs" / "real-teachers.md").read_text()
    for name in BOX_FORMATS:  # one line each
        assert doc.count(f"    - `{name}`") == 1, name
    assert BOX_FORMATS["gemini"].yx and not any(
        f.yx for n, f in BOX_FORMATS.items() if n != "gemini"
    )
    families = ("qwen2-vl", "qwen2.5-vl", "gemini", "florence-2", "gpt-4o")
    assert [BOX_FORMATS[n].space for n in families] == [
        "0-1000",
        "resized",
        "0-1000",
        "bins",
        "pixels",
    ]


@pytest.mark.parametrize(
    "answer",
    [
        "I cannot see any nail in this image.",
        '{"boxes": []}',
        "",
        "{not json at all [[[",
        '{"boxes": [[10, 20, 50]]}',  # wrong arity
        '{"boxes": [[10, 20, 50, 60, 70]]}',
        '{"boxes": [["10", "20", "50", "60"], [true, 20, 50, 60], [null, 1, 2, 3]]}',
        '{"boxes": [[50, 60, 10, 20]]}',  # corners reversed
        '{"boxes": [[10, 20, 10.5, 60]]}',  # under a pixel wide
        '{"boxes": [[205, 102, 240, 120]]}',  # pixels wholly outside a 200 x 100 image
        '{"boxes": [[-50, -40, -10, -5]]}',
        '{"boxes": "10, 20, 50, 60"}',
        "[" * 5000,
        "<think> the box is [10, 20, 50, 60] ...",  # reasoning cut at max_tokens: no answer
        "<think> so (10,20),(50,60) or <loc_50><loc_200><loc_250><loc_600>",
    ],
)
def test_answers_without_a_usable_box_give_none(answer: str) -> None:
    boxes = parse_boxes(answer, W, H, box_format="pixels")
    assert boxes.shape == (0, 4) and boxes.dtype == np.float32


def test_reasoning_whose_opening_tag_was_in_the_prompt_is_not_read() -> None:
    answer = 'maybe [0, 0, 5, 5]?</think>\n{"boxes": [[10, 20, 50, 60]]}'
    assert parse_boxes(answer, W, H, box_format="pixels").tolist() == PIXEL


HUGE = "1" + "0" * 400  # past float range: float() of it raises OverflowError


@pytest.mark.parametrize(
    "answer",
    [
        f'{{"boxes": [[{HUGE}, 20, 50, 60]]}}',
        '{"boxes": [[10, 20, 1e400, 60]]}',
        '{"boxes": [[NaN, 20, 50, 60]]}',
        '{"boxes": [[10, 20, 50, 60], [10, Infinity, 50, 60]]}',  # one broken box breaks the reply
        f'[{{"x1": 10, "y1": 20, "x2": {HUGE}, "y2": 60}}]',
        f"(10,20),({HUGE},60)",
        f"<loc_50><loc_{HUGE}><loc_250><loc_600>",
    ],
)
def test_a_box_number_past_float_range_is_a_parse_error(answer: str) -> None:
    with pytest.raises(BoxParseError, match="no coordinate"):
        parse_boxes(answer, W, H)


def test_boxes_are_clipped_deduplicated_and_capped_in_the_models_order() -> None:
    answer = (
        '{"boxes": [[-5, -3, 210, 60], [120, 10, 150, 40], '
        "[120, 10, 150, 40], [30, 30, 60, 90], [1, 1, 20, 20]]}"
    )
    boxes = parse_boxes(answer, W, H, limit=3, box_format="pixels")
    assert boxes.tolist() == [[0, 0, 200, 60], [120, 10, 150, 40], [30, 30, 60, 90]]
    assert np.isfinite(boxes).all() and (boxes[:, 2:] <= [W, H]).all()


# ------------------------------------------------------------------ the grounder on the stub


def test_ground_asks_the_same_model_for_json_boxes_and_returns_them() -> None:
    with OpenAIStub(ground=[Reply('{"boxes": [[10, 20, 50, 60], [100, 10, 150, 90]]}')]) as stub:
        f = frame()
        boxes, scores = vlm_grounder(stub).ground(f, "nail", 2)
    assert boxes.tolist() == [[10, 20, 50, 60], [100, 10, 150, 90]] and scores.tolist() == [1, 1]
    (req,) = stub.requests
    assert is_ground_request(req.body) and req.body["model"] == "qwen2.5-vl"
    assert req.headers["authorization"] == f"Bearer {KEY}" and req.body["temperature"] == 0
    text = request_text(req.body)
    assert "nail" in text and "200 pixels wide" in text and "100 pixels high" in text
    assert "at most 2" in text
    assert np.array_equal(request_image(req.body), f.image)


def test_no_box_answer_raises_nobox_naming_what_the_model_said() -> None:
    with (
        OpenAIStub(ground=[Reply("There is no nail here.")]) as stub,
        pytest.raises(NoBox, match="There is no nail here"),
    ):
        vlm_grounder(stub).ground(frame(), "nail", 1)


def test_none_item_is_never_asked() -> None:
    with OpenAIStub() as stub:
        boxes, _ = vlm_grounder(stub).ground(frame(), "NONE", 1)
    assert boxes.shape == (0, 4) and not stub.requests


def test_transport_failure_is_the_teachers_error() -> None:
    from openai_stub import Hang

    with OpenAIStub(ground_default=Hang(3.0)) as stub:
        vlm = OpenAIVLM("m", base_url=stub.base_url, timeout_s=0.3, max_transport_retries=0)
        with pytest.raises(TeacherTimeout):
            VLMGrounder(vlm).ground(frame(), "nail", 1)


def test_grounding_replies_are_cached_per_item_and_count(tmp_path) -> None:
    cache = ReplyCache(tmp_path / "cache")
    with OpenAIStub(ground_default=Reply('{"boxes": [[10, 20, 50, 60]]}')) as stub:
        vlm = OpenAIVLM("m", base_url=stub.base_url, timeout_s=5.0)
        g = VLMGrounder(vlm, cache, box_format="pixels")
        f = frame()
        for _ in range(2):
            assert g.ground(f, "nail", 1)[0].tolist() == PIXEL
        assert len(stub.ground_requests) == 1
        g.ground(f, "ring", 1)
        g.ground(f, "nail", 2)
        assert len(stub.ground_requests) == 3
    assert vlm.prompt_version != GROUND_PROMPT_VERSION  # the teacher's client is left as it was


def test_query_frames_records_no_box_and_never_invents_one() -> None:
    """Teacher answers, then the grounder's: boxes, none, garbage, broken boxes."""
    ground = {
        0: '{"boxes": [[10, 20, 50, 60]]}',
        1: '{"boxes": []}',
        2: "I'm not sure what you mean.",
        3: '{"boxes": [[10, 20], [90, 90, 10, 10]]}',
    }

    def answer(_: int, body: dict) -> Reply:
        i = int(request_image(body)[0, 0, 0] // 50)  # which frame: its first pixel
        return Reply(ground[i])

    frames = []
    for i in range(5):
        f = frame(i)
        f.image[0, 0, 0] = 50 * i
        frames.append(f)
    teacher = ["nail, avoid, 1, wooden floor"] * 4 + ["crumbs, suck, 1, gray carpet"]
    with OpenAIStub(script=[Reply(t) for t in teacher], ground=answer) as stub:
        vlm = OpenAIVLM("m", base_url=stub.base_url, timeout_s=5.0)
        res = query_frames(frames, vlm, VLMGrounder(vlm, box_format="pixels"), concurrency=1)
        assert len(stub.ground_requests) == 4  # a suck answer is never grounded
    assert [r.status for r in res] == ["ok", "no_box", "no_box", "no_box", "ok"]
    assert res[0].label.boxes.tolist() == PIXEL
    for r in res[1:4]:
        assert r.label.item == "nails" or r.label.item == "nail"
        assert len(r.label.boxes) == 0 and "no usable box" in r.error_text
    assert "not sure" in res[2].error_text
    assert res[4].label.boxes.tolist() == [[0, 0, W, H]]  # suck: the whole frame


def test_grounding_goes_out_concurrently_from_the_worker_threads() -> None:
    with OpenAIStub(
        default=Reply("nail, avoid, 1, wooden floor"),
        ground_default=Reply('{"boxes": [[10, 20, 50, 60]]}'),
        latency_s=0.3,
    ) as stub:
        vlm = OpenAIVLM("m", base_url=stub.base_url, timeout_s=5.0)
        res = query_frames(
            [frame(i) for i in range(4)], vlm, VLMGrounder(vlm, box_format="gpt-4o"), concurrency=4
        )
        assert stub.max_in_flight >= 3  # grounding requests overlap, not one by one
    assert {r.status for r in res} == {"ok"}


def test_throttle_holds_each_grounding_request_under_the_cache(tmp_path) -> None:
    held: list[int] = []

    @contextmanager
    def slot():
        held.append(1)
        yield

    with OpenAIStub(ground_default=Reply('{"boxes": [[10, 20, 50, 60]]}')) as stub:
        vlm = OpenAIVLM("m", base_url=stub.base_url, timeout_s=5.0)
        g = VLMGrounder(vlm, ReplyCache(tmp_path / "c"), slot, box_format="pixels")
        g.ground(frame(), "nail", 1)
        g.ground(frame(), "nail", 1)  # a cache hit takes no slot
    assert len(held) == 1
