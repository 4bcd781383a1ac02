"""The registries: each backend by name from a RunConfig, and every bad name or range refused."""

import pytest
from openai_stub import OpenAIStub, Reply

from vlmvac.config import ConfigError, RunConfig, run_options
from vlmvac.embed import make_embedder
from vlmvac.pipeline.backends import (
    REGISTRIES,
    STRATEGIES,
    TEACHERS,
    audit_share,
    build_backends,
    check,
    has_truth,
    resolve,
    validate,
)
from vlmvac.registry import Registry, UnknownName, builds
from vlmvac.sources.world import make_frames
from vlmvac.teacher import CachedTeacher, OpenAIVLM, SimulatedGrounder, SimulatedVLM


@pytest.mark.slow
def test_backends_are_built_from_the_config(tmp_path):
    cfg = RunConfig.from_options(storage=tmp_path, seed=3, teacher_error_rate=0.1, embedder="tfidf")
    b = build_backends(cfg)
    assert isinstance(b.teacher, SimulatedVLM) and (b.teacher.seed, b.teacher.error_rate) == (
        3,
        0.1,
    )
    assert isinstance(b.grounder, SimulatedGrounder) and b.grounder.seed == 3
    assert b.strategy.name == "replay" and b.student.__name__ == "BuiltinStudent"
    assert b.embedder is make_embedder("tfidf")  # loaded once per process
    assert b.pool.root == tmp_path and b.source.spec == "world"
    fake = object()
    assert build_backends(cfg, teacher=fake).teacher is fake
    with pytest.raises(TypeError, match="no tutor"):
        build_backends(cfg, tutor=fake)


def test_openai_teacher_sits_behind_the_reply_cache(tmp_path):
    frame = make_frames(0, "gray carpet", 1, 64)[0]
    with OpenAIStub([Reply("nails, avoid, 2, wooden floor")]) as stub:
        cfg = RunConfig.from_options(
            storage=tmp_path,
            teacher="openai",
            teacher_base_url=stub.base_url,
            teacher_model="gpt-4o-mini",
            teacher_timeout_s=7.0,
        )
        t = TEACHERS["openai"](cfg, "sk-test-from-a-secret")
        assert isinstance(t, CachedTeacher) and t.cache.root == tmp_path / "teacher_cache"
        assert isinstance(t.teacher, OpenAIVLM) and t.teacher.timeout_s == 7.0
        assert t.ask(frame).raw == "nails, avoid, 2, wooden floor" and t.ask(frame).cached
        assert len(stub.requests) == 1 and stub.requests[0].body["model"] == "gpt-4o-mini"
        assert stub.requests[0].headers["authorization"].endswith("sk-test-from-a-secret")


def test_every_registry_checks_a_config_field():
    assert set(REGISTRIES) <= set(run_options())
    cfg = check(RunConfig(method="vision-replay", grounder="owlv2", student="yolov8n", seed=2))
    assert RunConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    "field, value, says",
    [
        ("method", "magic", "replay, naive, cumulative, random, balanced, vision-replay"),
        ("teacher", "gpt5", "choose from simulated, openai"),
        ("grounder", "yolo", "choose from simulated, owlvit, owlv2"),
        ("embedder", "word2vec", "choose from minilm, tfidf, openai"),
        ("student", "resnet", "choose from builtin, yolov8n"),
        ("image_features", "sift", "choose from colour, student"),
        ("source", "s3://bucket", "world, folder:PATH, video:PATH[@K] or rosbag:PATH"),
        ("source", "rosbag:x.bag@0", "must be >= 1"),
        ("ood_gate", "always", "choose from familiarity, none"),
        ("device", "tpu", "choose from cpu, cuda"),
        ("frames_per_day", 0, "frames_per_day must be >= 1 and <= 100000, got 0"),
        ("gate_threshold", 1.5, "must be >= 0.0 and <= 1.0"),
        ("teacher_error_rate", 0.9, "<= 0.8"),
        ("max_train_seconds", 0.0, "must be > 0.0"),
        ("audit_fraction", -0.1, "must be >= 0.0"),
        ("seed", -1, "must be >= 0"),
        ("run_id", "../elsewhere", "letters, digits"),
    ],
)
def test_a_bad_name_or_range_is_refused_in_one_line_naming_the_valid_values(field, value, says):
    with pytest.raises(ConfigError) as e:
        check(RunConfig.from_options(**{field: value}))
    assert e.value.field == field and says in str(e.value) and "\n" not in str(e.value)


def test_a_config_names_its_backends_unchecked_until_check():
    cfg = RunConfig(method="magic", teacher="openai")  # a leaf: no registry is consulted here
    assert cfg.grounder is None
    with pytest.raises(ConfigError, match="unknown method 'magic'"):
        check(cfg)
    good = RunConfig(teacher="openai")
    done = check(good)
    assert done.grounder == "vlm" and good.grounder is None  # the teacher's own, in a new config
    assert check(done) is done  # complete: nothing to fill in


def test_validate_checks_a_complete_config_and_resolve_completes_it():
    with pytest.raises(ConfigError, match="grounder"):
        validate(RunConfig(teacher="openai"))  # not resolved: no grounder named
    cfg = resolve(RunConfig(teacher="openai", student="yolov8n"))
    validate(cfg)
    assert (cfg.grounder, cfg.student) == ("vlm", "yolov8n")
    assert check(RunConfig(teacher="openai", grounder="owlv2")).grounder == "owlv2"


def test_the_builtin_student_refuses_cuda_and_says_so():
    with pytest.raises(ConfigError, match="runs on the CPU") as e:
        check(RunConfig.from_options(device="cuda"))
    assert e.value.field == "device"


def test_one_registry_helper_answers_for_every_kind():
    assert all(isinstance(r, Registry) for r in REGISTRIES.values())
    reg = Registry("widget", a=1)
    reg.register("b", 2)
    assert reg.names() == ["a", "b"] and reg["b"] == 2 and "c" not in reg
    with pytest.raises(UnknownName) as e:
        reg["c"]
    assert str(e.value) == "unknown widget 'c'; choose from a, b"
    assert isinstance(e.value, ValueError) and isinstance(e.value, KeyError)

    class Thing:
        needs_truth = True

    reg.register("t", builds(Thing)(lambda: Thing()))
    assert reg.trait("t", "needs_truth") is True and reg.trait("a", "needs_truth", False) is False
    assert reg.trait("nope", "needs_truth", "x") == "x"
    assert STRATEGIES.names()[:3] == ["replay", "naive", "cumulative"]


def test_components_answer_for_themselves_not_by_name():
    assert audit_share(RunConfig()) == 1.0 and audit_share(RunConfig(teacher="openai")) == 0.05
    assert audit_share(RunConfig(teacher="openai", audit_fraction=0.2)) == 0.2
    assert has_truth(RunConfig()) and not has_truth(RunConfig(source="folder:/data/frames"))


def test_a_config_may_leave_optional_values_unset():
    cfg = RunConfig(max_queries_per_day=None, audit_fraction=None, max_train_seconds=None)
    assert audit_share(cfg) == 1.0 and audit_share(RunConfig(teacher="openai")) == 0.05
