"""RunConfig refuses what no run can use (issues 20, 32): non-finite numbers, numbers past each
field's ceiling or the pool's int64 columns, endpoints that are not http(s) and an empty storage."""

from __future__ import annotations

import pytest

from vlmvac.config import INT64_MAX, ConfigError, RunConfig, default_storage, run_options
from vlmvac.endpoints import url_problem
from vlmvac.settings import MAX_ERROR_SCALE

OPTIONS = {name: f for name, (_, f) in run_options().items()}  # grouped settings included
FLOATS = [name for name, f in OPTIONS.items() if "float" in str(f.type)]
NUMBERS = [
    (name, f) for name, f in OPTIONS.items() if "float" in str(f.type) or "int" in str(f.type)
]


def test_every_float_field_is_covered() -> None:
    assert {"teacher_timeout_s", "gate_threshold", "max_teacher_failures"} <= set(FLOATS)


@pytest.mark.parametrize("name", FLOATS)
@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
def test_no_float_field_takes_nan_or_inf(name: str, value: float, tmp_path) -> None:
    with pytest.raises(ConfigError, match="finite") as e:
        RunConfig.from_options(storage=tmp_path, **{name: value})
    assert e.value.field == name


def test_every_numeric_field_has_both_bounds() -> None:
    assert len(NUMBERS) > 20 and "teacher_error_scale" in dict(NUMBERS)
    for name, f in NUMBERS:
        low = f.metadata.get("ge", f.metadata.get("gt"))
        assert low is not None and "le" in f.metadata, name
        assert low < f.metadata["le"] <= INT64_MAX, name
        assert f.default is None or low <= f.default <= f.metadata["le"], name


@pytest.mark.parametrize(("name", "f"), NUMBERS, ids=[name for name, _ in NUMBERS])
def test_every_numeric_field_refuses_past_its_ceiling_and_below_its_floor(
    name, f, tmp_path
) -> None:
    kind = float if "float" in str(f.type) else int
    low = f.metadata.get("ge", f.metadata.get("gt"))
    past = [kind(f.metadata["le"]) + kind(1), 1e308 if kind is float else INT64_MAX]
    below = [kind(low) - kind(1)] + ([kind(low)] if "gt" in f.metadata else [])
    for value in past[: 1 if f.metadata["le"] == INT64_MAX else 2] + below:
        with pytest.raises(ConfigError) as e:
            RunConfig.from_options(storage=tmp_path, **{name: value})
        assert e.value.field == name and "must" in str(e.value), value
    RunConfig.from_options(storage=tmp_path, **{name: kind(f.metadata["le"])})  # the ceiling


def test_the_error_scale_ceiling_keeps_every_rate_a_probability() -> None:
    from vlmvac.teacher.profile import PROFILES, make_profile, rates

    for name in PROFILES:
        top = make_profile(name, MAX_ERROR_SCALE)
        assert all(getattr(top, k) < 1 for k in rates()), name  # none clipped
    # the ceiling is the default profile's largest rate's reciprocal, rounded down
    assert int(1 / max(getattr(make_profile("default"), k) for k in rates())) == MAX_ERROR_SCALE
    with pytest.raises(ConfigError, match="<= 3"):
        RunConfig.from_options(teacher_error_scale=1e6)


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
        RunConfig.from_options(storage=tmp_path, teacher_base_url=url)
    assert e.value.field == "teacher_base_url" and "http" in str(e.value)


def test_a_user_or_password_in_the_base_url_is_refused_unseen(tmp_path) -> None:
    with pytest.raises(ConfigError, match="OPENAI_API_KEY") as e:
        RunConfig.from_options(
            storage=tmp_path, teacher_base_url="https://u:sk-secret99@api.example.com/v1"
        )
    assert e.value.field == "teacher_base_url" and "secret99" not in str(e.value)
    assert "user or password" not in url_problem("http://h:1/v1?from=a@b")
    assert url_problem("http://h/x//a@b") == ""


@pytest.mark.parametrize(
    "url",
    [
        "http://127.0.0.1:8000/v1?api-key=sk-q-Hh7Jd2",
        "https://gw.example.com/openai/v1?key=sk-q-Hh7Jd2&x=1",
        "http://127.0.0.1:8000/v1#sk-q-Hh7Jd2",
        "http://127.0.0.1:8000/v1?",
    ],
)
def test_a_query_or_fragment_in_the_base_url_is_refused_unseen(url: str, tmp_path) -> None:
    with pytest.raises(ConfigError, match="query or fragment") as e:
        RunConfig.from_options(storage=tmp_path, teacher_base_url=url)
    assert e.value.field == "teacher_base_url" and "Hh7Jd2" not in str(e.value)
    assert "OPENAI_API_KEY" in str(e.value) and url.split("?")[0].split("#")[0] in str(e.value)


@pytest.mark.parametrize("url", ["http://127.0.0.1:11434/v1", "https://api.example.com/v1"])
def test_http_urls_are_taken(url: str) -> None:
    assert url_problem(url) == ""


@pytest.mark.parametrize("name", ["My_Key", "openai key", "a/b", "key\x1b[2J"])
def test_a_secret_block_name_prefect_refuses_is_refused(name: str, tmp_path) -> None:
    with pytest.raises(ConfigError, match="lowercase") as e:
        RunConfig.from_options(storage=tmp_path, teacher_api_key_secret=name)
    assert e.value.field == "teacher_api_key_secret" and "\x1b" not in str(e.value)
    for ok in ("openai-key-2", ""):  # "": no Secret block, as unset
        cfg = RunConfig.from_options(storage=tmp_path, teacher_api_key_secret=ok)
        assert cfg.endpoint.api_key_secret == ok


def test_an_empty_storage_variable_means_the_default(monkeypatch) -> None:
    monkeypatch.setenv("VLMVAC_STORAGE", "")
    assert str(default_storage()) == "storage"


@pytest.mark.parametrize("box_format", ["qwen2.5", "Gemini", "pixel", ""])
def test_an_unknown_grounder_box_format_is_refused_naming_the_formats(box_format, tmp_path) -> None:
    with pytest.raises(ConfigError, match="qwen2.5-vl, gemini, florence-2, gpt-4o") as e:
        RunConfig.from_options(storage=tmp_path, grounder_box_format=box_format)
    assert e.value.field == "grounder_box_format"
