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


def tiny_config(storage, **kw) -> RunConfig:
    """A tiny run under `storage`; keyword arguments override `TINY`."""
    return RunConfig(storage=storage, **{**TINY, **kw})
