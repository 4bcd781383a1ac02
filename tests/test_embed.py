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
