import numpy as np
import pytest

from vlmvac.embed import (
    AnswerEmbedder,
    TfidfEmbedder,
    answer_text,
    cluster_fields,
    make_embedder,
    singular,
)


def test_answer_text_is_the_papers_line():
    assert answer_text("nails", "avoid", 2, "wooden floor") == "nails, avoid, 2, wooden floor"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["tfidf", "minilm"])
def test_embedder_similarity_follows_meaning(name):
    e = make_embedder(name)
    v = e.embed(
        [
            "screws, avoid, 3, wooden floor",
            "nails, avoid, 2, wood floor",
            "crumbs, suck, 1, gray carpet",
        ]
    )
    assert v.shape == (3, e.dim) and v.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, rtol=1e-5)
    assert v[0] @ v[1] > v[0] @ v[2] + 0.1


def test_singular_takes_the_last_word_only():
    assert singular("puzzle pieces") == "puzzle piece"
    assert [singular(w) for w in ("nails", "screws", "crumbs", "batteries", "boxes")] == [
        "nail",
        "screw",
        "crumb",
        "battery",
        "box",
    ]
    assert [singular(w) for w in ("pet feces", "glass", "NONE", "lego", "gas")] == [
        "pet feces",
        "glass",
        "NONE",
        "lego",
        "gas",
    ]
    assert cluster_fields("paper clips", "wood floor") == ("paper clip", "the floor is wood floor")


def test_answer_embedder_ignores_count_and_action_and_keeps_dim():
    e = make_embedder("tfidf")
    assert isinstance(e, AnswerEmbedder) and e.dim == 512 and e.name == "tfidf"
    v = e.embed(
        [
            "nails, avoid, 1, wooden floor",
            "Nails, AVOID, three, wooden floor.",
            "nail, suck, 2, wooden floor",
            "I'm sorry, I can't tell.",
        ]
    )
    assert v.shape == (4, 512) and v.dtype == np.float32
    np.testing.assert_allclose(v[0], v[1], atol=1e-6)
    np.testing.assert_allclose(v[0], v[2], atol=1e-6)  # singular item, count and action dropped
    bare = make_embedder("tfidf", fields=False)
    assert bare is e.base and not isinstance(bare, AnswerEmbedder)
    np.testing.assert_allclose(v[3], bare.embed(["I'm sorry, I can't tell."])[0], atol=1e-6)
    assert e.embed([]).shape == (0, 512)


def test_answer_embedder_is_a_weighted_sum_of_item_and_floor():
    bare = make_embedder("tfidf", fields=False)
    item, floor = bare.embed(["gold ring", "the floor is gray rug"])
    want = item + 1.5 * floor
    got = AnswerEmbedder(bare, floor_weight=1.5).embed(["gold ring, avoid, 2, gray rug"])[0]
    np.testing.assert_allclose(got, want / np.linalg.norm(want), rtol=1e-5)


def test_minilm_answers_synonyms_closer_than_other_items_on_the_same_floor():
    e = make_embedder("minilm")
    for answer, synonym, other in [
        (
            "nails, avoid, 2, wooden floor",
            "nail, avoid, 1, wood floor",
            "puzzle pieces, avoid, 2, wooden floor",
        ),
        (
            "socks, avoid, 2, gray carpet",
            "sock, avoid, 1, gray rug",
            "chair leg, avoid, 2, gray carpet",
        ),
        (
            "crumbs, suck, 1, gray carpet",
            "bread crumbs, suck, 1, grey carpet",
            "sprinkles, suck, 1, gray carpet",
        ),
        (
            "pet feces, avoid, 1, gray carpet",
            "dog poop, avoid, 2, gray rug",
            "socks, avoid, 1, gray carpet",
        ),
    ]:
        v = e.embed([answer, synonym, other])
        assert v[0] @ v[1] > v[0] @ v[2] + 0.05, (answer, synonym, other)


def test_minilm_answers_keep_floors_apart_where_the_whole_line_does_not():
    e = make_embedder("minilm")
    texts = [
        "ring, avoid, 1, gray carpet",
        "gold ring, avoid, 2, grey carpet",
        "metal ring, avoid, 3, gray rug",
        "ring, avoid, 1, zigzag carpet",
    ]
    v, line = e.embed(texts), e.base.embed(texts)
    # Another wording of the same (item, floor) beats the same item on another floor...
    assert min(v[0] @ v[1], v[0] @ v[2]) > v[0] @ v[3] + 0.02
    # ...which the paper's whole line gets the other way round (the floor is drowned).
    assert max(line[0] @ line[1], line[0] @ line[2]) < line[0] @ line[3]


def test_empty_input_and_unknown_name():
    assert TfidfEmbedder().embed([]).shape == (0, 512)
    with pytest.raises(
        ValueError, match="unknown embedder 'nope'; choose from minilm, tfidf, openai"
    ):
        make_embedder("nope")


def test_make_embedder_loads_once():
    assert make_embedder("tfidf") is make_embedder("tfidf")
    assert make_embedder("tfidf").base is make_embedder("tfidf", fields=False)


def test_openai_embeddings_are_cached_per_text(tmp_path):
    from openai_stub import OpenAIStub, stub_vector

    from vlmvac.embed import OpenAIEmbedder

    with OpenAIStub() as stub:
        e = OpenAIEmbedder(base_url=stub.base_url, api_key="sk-x", cache_dir=tmp_path)
        texts = [
            "nails, avoid, 2, wooden floor",
            "crumbs, suck, 1, gray carpet",
            "nails, avoid, 2, wooden floor",
        ]
        v = e.embed(texts)
        assert v.shape == (3, 8) and len(stub.requests) == 1
        assert stub.requests[0].body["input"] == texts[:2]  # each distinct text asked once
        want = np.asarray(stub_vector(texts[1]), np.float32)
        np.testing.assert_allclose(v[1], want / np.linalg.norm(want), rtol=1e-6)
        again = OpenAIEmbedder(base_url=stub.base_url, api_key="sk-x", cache_dir=tmp_path).embed(
            texts
        )
        assert len(stub.requests) == 1  # a new process finds every vector on disk
        np.testing.assert_allclose(again, v)
