"""Clustering scores on constructed clusterings with known answers, and the study's plumbing."""

import json

import cv2
import numpy as np
import pytest

from vlmvac.analysis.cluster_eval import (
    ari,
    cluster_scores,
    language_features,
    nmi,
    purity,
    run_cluster_eval,
    save_cluster_mosaic,
    study_frames,
    teacher_texts,
    true_class,
    weighted_purity,
)
from vlmvac.embed import answer_text, make_embedder
from vlmvac.replay import kmeans_labels
from vlmvac.teacher import ParsedAnswer, TeacherReply


def test_perfect_clustering_scores_one_whatever_the_ids():
    truth = ["a", "a", "b", "b", "c", "c"]
    pred = [7, 7, 3, 3, 5, 5]
    assert cluster_scores(truth, pred) == {
        "purity": 1.0,
        "weighted_purity": 1.0,
        "nmi": 1.0,
        "ari": 1.0,
    }


def test_mixed_clustering_by_hand():
    truth = [0, 0, 0, 1, 1, 2]
    pred = [0, 0, 1, 1, 1, 1]
    # cluster 0 = {0, 0}: 1.0; cluster 1 = {0, 1, 1, 2}: 2/4. Mean 0.75; weighted (2 + 2) / 6.
    assert purity(truth, pred) == pytest.approx(0.75)
    assert weighted_purity(truth, pred) == pytest.approx(4 / 6)


def test_independent_clustering_nmi_zero_ari_negative():
    truth, pred = [0, 0, 1, 1], [0, 1, 0, 1]
    # Contingency all ones: sum C(n_ij, 2) = 0, expected index = 2 * 2 / C(4, 2) = 2/3, max = 2.
    assert ari(truth, pred) == pytest.approx((0 - 2 / 3) / (2 - 2 / 3))  # -0.5
    assert nmi(truth, pred) == pytest.approx(0.0, abs=1e-12)
    assert purity(truth, pred) == pytest.approx(0.5)
    # One cluster holding everything: purity is the largest class share.
    assert purity([0, 0, 0, 1], [0, 0, 0, 0]) == pytest.approx(0.75)


def test_bad_inputs():
    with pytest.raises(ValueError, match="true labels"):
        purity([0, 1], [0])
    with pytest.raises(ValueError, match="1-D"):
        purity([(0, 1), (1, 0)], [0, 1])


def test_study_frames_balanced_by_room_with_all_categories():
    frames = study_frames(0, 10, image_size=32)
    rooms = [f.room for f in frames]
    assert [rooms.count(r) for r in dict.fromkeys(rooms)] == [4, 3, 3]
    assert len({f.frame_id for f in frames}) == 10
    assert true_class(frames[0]) == f"{frames[0].truth.item} | {frames[0].truth.floor}"
    items = {f.truth.item for f in study_frames(0, 84, image_size=32)}
    assert len(items) == 12


class _Garbled:
    def ask(self, frame):
        return TeacherReply("I'm sorry, I can't tell.", 0.0)


def test_unparseable_answers_kept_as_raw_text():
    frames = study_frames(0, 3, image_size=32)
    assert teacher_texts(frames, 0, teacher=_Garbled()) == ["I'm sorry, I can't tell."] * 3
    parsed = teacher_texts(frames, 0)
    assert all(isinstance(a, ParsedAnswer) for a in parsed)


def test_language_features_cluster_consistent_answers_perfectly():
    kinds = [
        ParsedAnswer("crumbs", "suck", 1, "gray carpet"),
        ParsedAnswer("nails", "avoid", 2, "wooden floor"),
        ParsedAnswer("lego", "avoid", 1, "zigzag carpet"),
    ]
    answers = [kinds[i % 3] for i in range(12)] + ["garbled reply"]
    truth = [i % 3 for i in range(12)] + [3]
    x = language_features(answers, make_embedder("tfidf"))
    assert x.shape == (13, 512)
    assert np.allclose(x[0], x[3]) and not np.allclose(x[0], x[1])
    assert purity(truth, kmeans_labels(x, 4, 0)) == 1.0
    fields = language_features(answers, make_embedder("tfidf"), "fields")
    assert fields.shape == (13, 1024)
    assert np.allclose(np.linalg.norm(fields, axis=1), 1.0, atol=1e-5)
    with pytest.raises(ValueError, match="unknown variant"):
        language_features(answers, make_embedder("tfidf"), "words")


def test_language_features_are_what_the_replay_embeds():
    # The study's `language` takes embed_day's path (answer_text, then make_embedder().embed),
    # and a bare model passed in is wrapped the same way.
    answers = [ParsedAnswer("paper clips", "avoid", 2, "hardwood"), "garbled reply"]
    texts = [answer_text("paper clips", "avoid", 2, "hardwood"), "garbled reply"]
    want = make_embedder("tfidf").embed(texts)
    np.testing.assert_allclose(language_features(answers, make_embedder("tfidf")), want)
    bare = make_embedder("tfidf", fields=False)
    np.testing.assert_allclose(language_features(answers, bare), want)
    np.testing.assert_allclose(language_features(answers, bare, "line"), bare.embed(texts))


def test_count_and_wording_do_not_split_a_class():
    # One (item, floor) said with different counts, actions' case and plural: one point.
    answers = [
        ParsedAnswer("nails", "avoid", 1, "wooden floor"),
        ParsedAnswer("nail", "avoid", 3, "wooden floor"),
        ParsedAnswer("crumbs", "suck", 1, "gray carpet"),
        ParsedAnswer("crumb", "suck", 2, "gray carpet"),
    ]
    x = language_features(answers, make_embedder("tfidf"))
    assert np.allclose(x[0], x[1]) and np.allclose(x[2], x[3])
    line = language_features(answers, make_embedder("tfidf"), "line")
    assert not np.allclose(line[0], line[1])  # the paper's whole line keeps them apart


def test_kmeans_labels_dedupes_rows_with_the_same_result():
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(5, 6)) * 5
    x = np.repeat(centres + rng.normal(size=(5, 6)) * 0.1, [30, 1, 7, 12, 2], axis=0)
    labels = kmeans_labels(x, 5, 0)
    assert labels.shape == (52,) and len(set(labels.tolist())) == 5
    assert purity(np.repeat(np.arange(5), [30, 1, 7, 12, 2]), labels) == 1.0
    assert kmeans_labels(x, 20, 0).max() == 4  # never more clusters than distinct rows
    assert kmeans_labels(np.zeros((0, 6)), 5, 0).shape == (0,)


def test_run_cluster_eval_tiny_json_shape(tmp_path):
    out = run_cluster_eval(
        frames=42,
        clusters=6,
        seed=0,
        features=["language", "colour"],
        embedder="tfidf",
        mosaic_dir=tmp_path,
    )
    json.dumps(out)
    assert (out["frames"], out["clusters"], out["seed"]) == (42, 6, 0)
    # the default teacher profile: the oracle's row beside the language feature's
    assert set(out["features"]) == {"language", "language_oracle", "colour"}
    for scores in out["features"].values():
        assert {"purity", "weighted_purity", "nmi", "ari", "seconds"} <= set(scores)
        assert 0.0 < scores["purity"] <= 1.0 and 0.0 < scores["weighted_purity"] <= 1.0
    assert out["features"]["language"]["embedder"] == "tfidf"
    assert out["features"]["language"]["text"] == "answer"
    assert (tmp_path / "clusters_language.png").is_file()


def test_run_cluster_eval_with_given_student_and_resnet_needs_weights():
    from vlmvac.student import BuiltinStudent

    out = run_cluster_eval(
        frames=9, clusters=3, features=["student"], student=BuiltinStudent(image_size=32, seed=0)
    )
    assert out["features"]["student"]["dim"] == 32 + 64 + 128
    assert "train_seconds" not in out["features"]["student"]
    with pytest.raises(ValueError, match="resnet50_weights"):
        run_cluster_eval(frames=9, clusters=3, features=["resnet50"])
    with pytest.raises(ValueError, match="unknown features"):
        run_cluster_eval(frames=9, clusters=3, features=["pixels"])


def test_mosaic_rows_and_size(tmp_path):
    frames = study_frames(0, 12, image_size=32)
    labels = [0] * 6 + [1] * 4 + [2] * 2
    path = save_cluster_mosaic(
        frames, labels, tmp_path / "m.png", clusters_shown=2, per_cluster=3, tile=40
    )
    img = cv2.imread(str(path))
    assert img.shape == (2 * (18 + 40 + 12), 3 * 40, 3)
    with pytest.raises(ValueError):
        save_cluster_mosaic(frames, labels[:-1], tmp_path / "x.png")


def test_language_rows_ask_the_profiled_teacher_and_the_oracle_row_is_its_ceiling(tmp_path):
    kw = dict(frames=42, clusters=6, seed=0, features=["language"], embedder="tfidf")
    out = run_cluster_eval(**kw, mosaic_dir=tmp_path)
    oracle = run_cluster_eval(**kw, teacher_profile="oracle")
    assert set(oracle["features"]) == {"language"}  # the oracle has no ceiling row of its own
    assert oracle["teacher"] == {"profile": "oracle", "error_scale": 1.0, "model": "simulated-vlm"}
    assert out["teacher"]["profile"] == "default"
    assert out["teacher"]["model"].startswith("simulated-vlm+defaultx1-")
    assert out["features"]["language"]["teacher_profile"] == "default"
    assert out["features"]["language_oracle"]["teacher_profile"] == "oracle"
    scores = ("purity", "weighted_purity", "nmi", "ari")
    for k in scores:
        assert out["features"]["language_oracle"][k] == oracle["features"]["language"][k]
    assert (tmp_path / "clusters_language_oracle.png").is_file()
    # the default profile's answers are not the oracle's (free words, look-alikes, drift)
    frames = study_frames(0, 42, 128)
    default = teacher_texts(frames, 0, profile="default")
    assert (
        default
        != teacher_texts(frames, 0)
        == teacher_texts(frames, 0, profile="default", error_scale=0.0)
    )
    zero = run_cluster_eval(**kw, teacher_profile="default", teacher_error_scale=0.0)
    assert zero["features"]["language"]["purity"] == oracle["features"]["language"]["purity"]


def test_cli_cluster_eval_takes_the_teacher_profile(tmp_path, capsys, monkeypatch):
    import vlmvac.embed
    from flows.cli import main
    from vlmvac.pool import Pool

    real = vlmvac.embed.make_embedder
    monkeypatch.setattr(vlmvac.embed, "make_embedder", lambda name="minilm", **kw: real("tfidf"))
    args = ["cluster-eval", "--frames", "24", "--clusters", "3", "--features", "language,colour"]
    assert main([*args, "--format", "json", "--storage", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out["features"]) == ["language", "language_oracle", "colour"]
    assert set(out["features"]["language"]) == {"purity", "nmi", "ari"}  # the shape it had
    assert out["teacher"]["profile"] == "default" and out["teacher"]["error_scale"] == 1.0
    stored = Pool(tmp_path).read("cluster_eval").to_pylist()
    assert [r["feature"] for r in stored] == list(out["features"])
    assert (
        main(
            [
                *args,
                "--teacher-profile",
                "oracle",
                "--teacher-error-scale",
                "0.5",
                "--storage",
                str(tmp_path),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "language_oracle" not in text and "teacher profile oracle x0.5" in text
    with pytest.raises(SystemExit):
        main([*args, "--teacher-profile", "perfect"])
    with pytest.raises(SystemExit):
        main([*args, "--teacher-error-scale", "-1"])
