import numpy as np
import pytest

from vlmvac.embed import TfidfEmbedder, answer_text, make_embedder


def test_answer_text_is_the_papers_line():
    assert answer_text("nails", "avoid", 2, "wooden floor") == "nails, avoid, 2, wooden floor"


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


def test_empty_input_and_unknown_name():
    assert TfidfEmbedder().embed([]).shape == (0, 512)
    with pytest.raises(ValueError, match="unknown embedder"):
        make_embedder("nope")


def test_make_embedder_loads_once():
    assert make_embedder("tfidf") is make_embedder("tfidf")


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
