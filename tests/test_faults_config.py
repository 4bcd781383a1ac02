"""RunConfig refuses what no run can use (issue 20): non-finite numbers, integers past the pool's
int64 columns, endpoints that are not http(s) and an empty storage."""

from __future__ import annotations

from dataclasses import fields

import pytest

from vlmvac.config import INT64_MAX, ConfigError, RunConfig, default_storage, url_problem

FLOATS = [f.name for f in fields(RunConfig) if "float" in str(f.type)]


def test_every_float_field_is_covered() -> None:
    assert {"teacher_timeout_s", "gate_threshold", "max_teacher_failures"} <= set(FLOATS)


@pytest.mark.parametrize("name", FLOATS)
@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
def test_no_float_field_takes_nan_or_inf(name: str, value: float, tmp_path) -> None:
    with pytest.raises(ConfigError, match="finite") as e:
        RunConfig(storage=tmp_path, **{name: value})
    assert e.value.field == name


@pytest.mark.parametrize("seed", [INT64_MAX + 1, 99999999999999999999999])
def test_a_seed_past_int64_is_refused(seed: int, tmp_path) -> None:
    with pytest.raises(ConfigError, match="64-bit") as e:
        RunConfig(storage=tmp_path, seed=seed)
    assert e.value.field == "seed"
    assert RunConfig(storage=tmp_path, seed=INT64_MAX).seed == INT64_MAX


@pytest.mark.parametrize(
    "url", ["not a url", "ftp://example.com/v1", "localhost:11434", "http://", "", "http://h:x/"]
)
def test_a_teacher_base_url_must_be_http(url: str, tmp_path) -> None:
    with pytest.raises(ConfigError) as e:
        RunConfig(storage=tmp_path, teacher_base_url=url)
    assert e.value.field == "teacher_base_url" and "http" in str(e.value)


def test_a_user_or_password_in_the_base_url_is_refused_unseen(tmp_path) -> None:
    with pytest.raises(ConfigError, match="OPENAI_API_KEY") as e:
        RunConfig(storage=tmp_path, teacher_base_url="https://u:sk-secret99@api.example.com/v1")
    assert e.value.field == "teacher_base_url" and "secret99" not in str(e.value)
    assert url_problem("http://h:1/v1?from=a@b") == "" and url_problem("http://h/x//a@b") == ""


@pytest.mark.parametrize("url", ["http://127.0.0.1:11434/v1", "https://api.example.com/v1"])
def test_http_urls_are_taken(url: str) -> None:
    assert url_problem(url) == ""


def test_an_empty_storage_variable_means_the_default(monkeypatch) -> None:
    monkeypatch.setenv("VLMVAC_STORAGE", "")
    assert str(default_storage()) == "storage"


@pytest.mark.parametrize("box_format", ["qwen2.5", "Gemini", "pixel", ""])
def test_an_unknown_grounder_box_format_is_refused_naming_the_formats(box_format, tmp_path) -> None:
    with pytest.raises(ConfigError, match="qwen2.5-vl, gemini, florence-2, gpt-4o") as e:
        RunConfig(storage=tmp_path, grounder_box_format=box_format)
    assert e.value.field == "grounder_box_format"
