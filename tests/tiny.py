"""The smallest run that still goes through every step, for the tests that run days."""

from vlmvac.config import RunConfig

TINY = dict(
    frames_per_day=14,
    image_size=96,
    epochs=1,
    max_train_seconds=3.0,
    embedder="tfidf",
    threads=1,
    pretrain_frames=24,
    pretrain_epochs=1,
)


# The same run as command-line options, from scratch and without the holdout or the idle wait.
CLI_TINY = [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items()]
CLI_TINY += ["--base", "scratch", "--holdout-frames", "0", "--energy-idle-s", "0"]


def tiny_config(storage, **kw) -> RunConfig:
    """A tiny run under `storage`; keyword arguments override `TINY`."""
    return RunConfig.from_options(storage=storage, **{**TINY, **kw})


def teacher_cfg(tmp_path, url: str, **kw) -> RunConfig:
    """A tiny naive run that asks the OpenAI-compatible endpoint at `url` about every frame."""
    base = dict(
        method="naive",
        frames_per_day=6,
        holdout_frames=0,
        teacher="openai",
        teacher_base_url=url,
        grounder="simulated",  # world frames: boxes from the truth, only the teacher is asked
        gate_threshold=1.0,  # every frame goes to the teacher
        audit_fraction=0.0,
        base="scratch",
    )
    return tiny_config(tmp_path / "store", **{**base, **kw})
