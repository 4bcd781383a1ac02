"""The run configuration as a pydantic model, generated from RunConfig's fields and help.

It types the flows' `config` parameter, so the Prefect UI shows a form with each field's help,
and a run with an unknown key or a value out of range is refused before it starts.
"""

from __future__ import annotations

from dataclasses import MISSING
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model, model_validator

from vlmvac.config import ConfigError, RunConfig, option_hints, run_options
from vlmvac.pipeline.backends import check
from vlmvac.storage import RemotePath, StoragePath

_HINTS = option_hints()


def _field(name: str, f: Any) -> tuple[Any, Any]:
    """The pydantic (type, Field) of one RunConfig option: its help, bounds and choices."""
    hint = str if _HINTS[name] in (Path, StoragePath) else _HINTS[name]
    meta = f.metadata
    if meta.get("choices"):
        hint = Literal[tuple(meta["choices"])]
    bounds = {k: meta[k] for k in ("ge", "gt", "le") if k in meta}
    if f.default is MISSING:  # a factory such as default_storage(): evaluated at each run
        factory = f.default_factory

        def default() -> Any:
            v = factory()
            return str(v) if isinstance(v, (Path, RemotePath)) else v

        return hint, Field(default_factory=default, description=meta["help"], **bounds)
    return hint, Field(default=f.default, description=meta["help"], **bounds)


class _Base(BaseModel):
    model_config = ConfigDict(extra="forbid", title="RunConfig")

    @model_validator(mode="after")
    def _registered(self) -> _Base:
        """Backend names and the run id as RunConfig checks them."""
        try:
            check(RunConfig.from_dict(self.model_dump()))
        except ConfigError as e:
            raise ValueError(f"{e.field}: {e}") from None
        return self


RunConfigModel = create_model(
    "RunConfigModel",
    __base__=_Base,
    __doc__="Everything that determines one run (one method, one seed) of the operating day.",
    **{name: _field(name, f) for name, (_, f) in run_options().items()},
)


def config_dict(config: BaseModel | dict) -> dict:
    """A flow's `config` parameter (the model, or a plain dict from older callers) as a dict."""
    return config.model_dump() if isinstance(config, BaseModel) else dict(config)


def run_config(config: BaseModel | dict) -> RunConfig:
    """A flow's `config` parameter as a RunConfig."""
    return RunConfig.from_dict(config_dict(config))
