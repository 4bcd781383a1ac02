"""A backend's own settings sit in nested groups, and every one is still an option by its flat name."""

from __future__ import annotations

import dataclasses
import json

import pytest

from vlmvac.config import ConfigError, RunConfig, run_options
from vlmvac.settings import EndpointSettings, SimulatedSettings, YoloSettings

GROUPED = {
    "teacher_model": ("endpoint", "model"),
    "teacher_base_url": ("endpoint", "base_url"),
    "teacher_timeout_s": ("endpoint", "timeout_s"),
    "teacher_api_key_secret": ("endpoint", "api_key_secret"),
    "embedder_model": ("embedding", "model"),
    "teacher_error_rate": ("simulated", "error_rate"),
    "teacher_profile": ("simulated", "profile"),
    "teacher_error_scale": ("simulated", "error_scale"),
    "grounder_model": ("grounding", "model"),
    "grounder_box_format": ("grounding", "box_format"),
    "yolo_recipe": ("yolo", "recipe"),
    "device": ("yolo", "device"),
}


def test_each_backend_setting_is_an_option_of_its_group() -> None:
    opts = run_options()
    assert {name: (where, f.name) for name, (where, f) in opts.items() if where} == GROUPED
    groups = {"endpoint", "simulated", "grounding", "embedding", "yolo"}
    assert not groups & set(opts)  # a group is no option


def test_a_flat_config_as_older_runs_stored_it_reads_into_the_groups(tmp_path) -> None:
    flat = {**RunConfig(storage=tmp_path).to_dict(), "teacher_profile": "oracle", "device": "cuda"}
    flat["teacher_base_url"] = "http://127.0.0.1:9/v1"
    cfg = RunConfig.from_dict(json.loads(json.dumps(flat)))
    assert cfg.simulated.profile == "oracle" and cfg.yolo.device == "cuda"
    assert cfg.endpoint.base_url == "http://127.0.0.1:9/v1"
    assert cfg.to_dict() == flat  # stored as it was read: one key per option, no nesting
    assert set(flat) == set(run_options())


def test_groups_may_be_given_nested_or_as_objects(tmp_path) -> None:
    nested = RunConfig.from_dict({"storage": str(tmp_path), "simulated": {"profile": "paper"}})
    given = RunConfig(storage=tmp_path, simulated=SimulatedSettings(profile="paper"))
    as_dict = RunConfig(storage=tmp_path, simulated={"profile": "paper"})
    assert nested.simulated == given.simulated == as_dict.simulated
    assert given.simulated.error_scale == 1.0  # the group's other fields keep their defaults
    # a flat key beside its nested group: the flat option wins, as the CLI's flag would
    both = RunConfig.from_dict({"simulated": {"profile": "paper"}, "teacher_profile": "oracle"})
    assert both.simulated.profile == "oracle"
    with pytest.raises(TypeError, match="must be a SimulatedSettings, got a YoloSettings"):
        RunConfig(storage=tmp_path, simulated=YoloSettings())


def test_a_group_is_frozen_so_copies_of_a_config_never_share_a_change(tmp_path) -> None:
    a = RunConfig(storage=tmp_path)
    b = dataclasses.replace(a, run_id="other")
    with pytest.raises(dataclasses.FrozenInstanceError):
        b.simulated.profile = "oracle"  # type: ignore[misc]
    assert a.simulated is b.simulated and a.simulated.profile == "default"


def test_a_bad_value_in_a_group_names_its_option() -> None:
    with pytest.raises(ConfigError) as e:
        YoloSettings(device="tpu")
    assert e.value.field == "device" and "cpu, cuda" in str(e.value)
    with pytest.raises(ConfigError) as e:
        RunConfig.from_options(teacher_error_scale=-1.0)
    assert e.value.field == "teacher_error_scale"
    with pytest.raises(ConfigError) as e:
        EndpointSettings(base_url="ftp://x")
    assert e.value.field == "teacher_base_url"


def test_from_options_refuses_a_name_that_is_no_option() -> None:
    with pytest.raises(TypeError, match="'teacher_profil'"):
        RunConfig.from_options(teacher_profil="oracle")
    with pytest.raises(TypeError, match="'profile'"):
        RunConfig.from_options(profile="oracle")  # a group's field by its own name is not one
