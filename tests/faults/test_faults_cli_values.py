"""The command line under bad input (issues 11, 20, 32): one line and exit 2 before Prefect starts,
every numeric option bounded, names Prefect refuses refused first; escaped output, wide tables."""

from __future__ import annotations

from pathlib import Path

import pytest
from fixtures.faults import BAD_COMMAND_LINES, bad_argv

from flows.cli import build_parser, main

# ---------------------------------------------------------------- the CLI: one line, exit 2


@pytest.mark.slow
@pytest.mark.parametrize(
    ("argv", "says"), BAD_COMMAND_LINES, ids=[" ".join(a) for a, _ in BAD_COMMAND_LINES]
)
def test_every_bad_value_is_one_line_naming_it_and_exit_2(
    argv: list[str], says: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    argv = bad_argv(argv, tmp_path)
    says = bad_argv([says], tmp_path)[0]
    with pytest.raises(SystemExit) as e:
        code = main(argv)
        raise SystemExit(code)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert says in err, err
    assert not (tmp_path / "store" / "pool").exists()  # refused before anything was written


@pytest.mark.parametrize("userinfo", ["me:sk-url-Zq8v3NnW1rTy", "sk-url-Zq8v3NnW1rTy", ":pw"])
def test_a_key_in_the_base_url_is_refused_without_showing_it(
    userinfo: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    import flows.backfill

    def never(*a, **k):
        raise AssertionError("the backfill flow started")

    monkeypatch.setattr(flows.backfill, "backfill", never)
    url = f"http://{userinfo}@127.0.0.1:9/v1"
    argv = ["backfill", "--teacher", "openai", "--teacher-base-url", url]
    with pytest.raises(SystemExit) as e:
        main([*argv, "--storage", str(tmp_path / "store")])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1, err
    assert "--teacher-base-url" in err and "OPENAI_API_KEY" in err and "***@127.0.0.1" in err
    assert userinfo.lstrip(":") not in err and "Zq8v3" not in err
    assert not (tmp_path / "store").exists()


# ---------------------------------------------------------------- numbers and names (issue 32)

# The least each command needs besides the option under test.
_BASE = {
    "fleet": ["--robots", "1"],
    "day": ["--day", "1"],
    "predict": ["x.png", "--run", "r", "--day", "1"],
    "export": ["out", "--run", "r", "--day", "1"],
    "sql": ["SELECT 1"],
    "deploy": ["--pool", "p"],
}
# Option types that convert text to something other than a number.
_NOT_NUMBERS = {"str", "Path", "csv_list", "memory_size", "method_list", "not_a_file"}
_NOT_NUMBERS |= {"pool_url", "storage_root", "prefect_name", "feature_list", "weights_file"}


def _numeric_options() -> list[tuple[str, str, object, object]]:
    """(command, option, its Number, its action) for every numeric option of every subcommand."""
    from flows.argtypes import Numbers

    sub = next(a for a in _PARSER._actions if a.dest == "command")
    out = []
    for command, p in sub.choices.items():
        for a in p._actions:
            if a.type is None or getattr(a.type, "__name__", "") in _NOT_NUMBERS:
                continue
            number = a.type.number if isinstance(a.type, Numbers) else a.type
            out.append((command, a.option_strings[-1], number, a))
    return out


_PARSER = build_parser()  # parse_args leaves it as it is: one for every case
NUMERIC = _numeric_options()


def test_every_numeric_option_is_a_bounded_number_said_in_its_help() -> None:
    from flows.argtypes import Number

    options = {(c, o) for c, o, _, _ in NUMERIC}
    assert ("sql", "--timeout") in options and ("deploy", "--robots") in options
    assert ("cluster-eval", "--teacher-error-scale") in options and (
        "reproduce",
        "--seeds",
    ) in options
    for command, option, number, action in NUMERIC:
        assert isinstance(number, Number), (command, option, action.type)
        assert number.high < 2**63 and number.span in action.help, (command, option)
        default = action.default
        for d in default if isinstance(default, list) else [default]:
            assert d is None or number.low <= d <= number.high, (command, option)


@pytest.mark.parametrize(
    ("command", "option", "number"),
    [(c, o, n) for c, o, n, _ in NUMERIC],
    ids=[f"{c} {o}" for c, o, _, _ in NUMERIC],
)
def test_every_numeric_option_refuses_what_is_past_its_bounds(
    command: str, option: str, number, capsys
) -> None:
    refused = ["inf", "-inf", "nan", "1e308", "-1e308", f"{number.high}1", str(number.high + 1)]
    taken = [str(number.high)]
    for value in ("0", "-1"):
        low_ok = float(value) > number.low if number.above else float(value) >= number.low
        (taken if low_ok else refused).append(value)
    for value in refused:
        with pytest.raises(SystemExit) as e:
            _PARSER.parse_args([command, *_BASE.get(command, []), f"{option}={value}"])
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and len(err.splitlines()) == 1, (value, err)
        assert f"argument {option}" in err, (value, err)
    for value in taken:
        _PARSER.parse_args([command, *_BASE.get(command, []), f"{option}={value}"])


def _refused_before_prefect(argv: list[str], capsys, monkeypatch, *says: str) -> str:
    """main(argv) exits 2 with one line holding each of `says`, no command started: the line."""
    import flows.cli

    def never(*a, **k):
        raise AssertionError("the command started")

    for name in ("cmd_backfill", "cmd_serve", "cmd_deploy", "cmd_day"):
        monkeypatch.setattr(flows.cli, name, never)
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert all(s in err for s in says), err
    return err


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["serve", "--name", ""], "empty"),
        (["serve", "--name", "a/b"], "/"),
        (["serve", "--name", "night\x1b[2J"], "control character"),
        (["serve", "--name", "a%20b"], "%"),
        (["deploy", "--pool", "a/b"], "/"),
        (["deploy", "--pool", " "], "empty"),
    ],
)
def test_a_deployment_or_pool_name_prefect_refuses_is_refused_first(
    argv: list[str], says: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    option = "--name" if argv[0] == "serve" else "--pool"
    argv = [*argv, "--storage", str(tmp_path)]
    err = _refused_before_prefect(argv, capsys, monkeypatch, f"argument {option}", says)
    assert "\x1b" not in err


def test_a_prefect_name_takes_printable_names() -> None:
    from flows.argtypes import prefect_name

    assert prefect_name("vlmvac-nightly") == "vlmvac-nightly"
    assert prefect_name("robot café 2") == "robot café 2"


@pytest.mark.parametrize("device", ["cuda", "mps"])
def test_a_device_torch_does_not_see_is_refused_first(
    device: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    argv = ["backfill", "--student", "yolov8n", "--device", device, "--storage", str(tmp_path)]
    _refused_before_prefect(argv, capsys, monkeypatch, "argument --device")
    assert not (tmp_path / "pool").exists()


def test_a_device_torch_sees_is_taken(tmp_path: Path, monkeypatch) -> None:
    import torch

    from vlmvac.config import RunConfig
    from vlmvac.pipeline.backends import local_problems

    cfg = RunConfig.from_options(storage=tmp_path, student="yolov8n", device="cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert local_problems(cfg) == []
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert local_problems(cfg)[0][0] == "device"


def test_owl_weights_not_here_are_refused_first(tmp_path: Path, capsys, monkeypatch) -> None:
    import huggingface_hub

    empty = tmp_path / "owl"
    empty.mkdir()
    for argv, option in (
        (["--grounder", "owlvit", "--grounder-model", str(tmp_path / "nope")], "--grounder-model"),
        (["--grounder", "owlv2", "--grounder-model", str(empty)], "--grounder-model"),
    ):
        argv = ["backfill", *argv, "--storage", str(tmp_path / "store")]
        _refused_before_prefect(argv, capsys, monkeypatch, f"argument {option}", "--grounder-model")
    # the default hub id, not in the cache
    monkeypatch.setattr(huggingface_hub, "try_to_load_from_cache", lambda *a, **k: None)
    argv = ["backfill", "--grounder", "owlvit", "--storage", str(tmp_path / "store")]
    _refused_before_prefect(argv, capsys, monkeypatch, "argument --grounder:", "google/owlvit")
    assert not (tmp_path / "store").exists()


def test_owl_weights_in_a_folder_or_the_cache_are_taken(tmp_path: Path, monkeypatch) -> None:
    import huggingface_hub

    from vlmvac.teacher.owlvit import weights_problem

    (tmp_path / "config.json").write_text("{}")
    assert weights_problem(str(tmp_path)) == ""
    cached = str(tmp_path / "config.json")
    monkeypatch.setattr(huggingface_hub, "try_to_load_from_cache", lambda *a, **k: cached)
    assert weights_problem("google/owlvit-base-patch32") == ""


@pytest.mark.parametrize(
    "extra", [["--teacher", "openai"], ["--embedder", "openai"]], ids=["teacher", "embedder"]
)
def test_a_non_ascii_api_key_is_refused_first_unshown(
    extra: list[str], tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.setenv("OPENAI_API_KEY", "sk-\u201cZq8v3\u201d")
    argv = ["backfill", *extra, "--storage", str(tmp_path)]
    err = _refused_before_prefect(argv, capsys, monkeypatch, "OPENAI_API_KEY", "non-ASCII")
    assert "Zq8v3" not in err


def test_a_non_ascii_api_key_no_backend_sends_is_left_alone(tmp_path: Path, monkeypatch) -> None:
    from flows.options import checked_config

    monkeypatch.setenv("OPENAI_API_KEY", "sk-\u201cZq8v3\u201d")
    args = build_parser().parse_args(["backfill", "--storage", str(tmp_path)])
    checked_config(args)  # the simulated teacher and MiniLM never send it
    assert args.config.teacher == "simulated"


def test_serve_on_a_port_another_server_holds_is_refused_first(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    import socket

    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        argv = ["serve", "--port", str(port), "--storage", str(tmp_path)]
        _refused_before_prefect(argv, capsys, monkeypatch, "argument --port", str(port))
    from flows.argtypes import port_taken

    assert port_taken(port) is None  # free again once the other server is gone


# ---------------------------------------------------------------- report


def test_report_on_read_only_storage_prints_the_tables(storage: Path) -> None:
    from vlmvac.analysis import report

    def no_writes(*a, **k):
        raise PermissionError(13, "Permission denied")

    with pytest.MonkeyPatch.context() as m:
        m.setattr(report, "plot", no_writes)
        text = report.render(storage)
    assert "plots not written" in text and "Permission denied" in text and "replay" in text


# ---------------------------------------------------------------- escaped output (issue 20)

NASTY = "nail\x00\x1b[31mred\x1b[0m\x07\x9b2J\u202eevil\ttab\nnl"


def _clean(text: str) -> None:
    from vlmvac.printable import _CONTROLS

    assert not _CONTROLS.search(text.replace("\n", "")), repr(text)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["table", "csv", "json"])
def test_vlmvac_sql_escapes_control_characters(fmt: str, storage: Path, capsys) -> None:
    query = f"SELECT '{NASTY}' AS \"col\x1b[1m\", 1 AS n"
    assert main(["sql", query, "--storage", str(storage), "--format", fmt]) == 0
    out = capsys.readouterr().out
    _clean(out)
    assert "\\x1b[31mred" in out or "\\u001b[31mred" in out, out


def test_rich_tables_escape_control_characters_and_markup(capsys) -> None:
    from flows.terminal import print_rich_table

    print_rich_table(["item\x1b[2J"], [[NASTY], ["[red]not markup[/red]"]], "title")
    out = capsys.readouterr().out
    _clean(out)
    assert "\\x1b[31mred" in out and "[red]not markup[/red]" in out


def test_report_tables_escape_control_characters() -> None:
    from vlmvac.analysis import report

    text = report.format_table(["run\x1b[0m", "f1"], [[NASTY, 0.5]])
    _clean(text.replace("\n", ""))
    assert "\\x00" in text and "\\x1b[31m" in text and "\\u202e" in text


def test_clear_errors_are_printed_escaped(tmp_path: Path, capsys) -> None:
    argv = ["export", str(tmp_path / "out"), "--run", "nope\x1b[31m", "--day", "1"]
    assert main([*argv, "--storage", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    _clean(err.strip())
    assert "\\x1b[31m" in err


def test_escape_controls_keeps_printable_text() -> None:
    from vlmvac.printable import escape_controls

    assert escape_controls("crumbs, suck, 1, café floor Ω") == "crumbs, suck, 1, café floor Ω"
    every = "".join(map(chr, [*range(0x20), *range(0x7F, 0xA0)]))
    assert all(32 <= ord(c) < 127 for c in escape_controls(every))


# ---------------------------------------------------------------- tables wider than the terminal


@pytest.mark.parametrize(
    ("header", "row"),
    [
        (["long", "n"], ["ab" * 70, 1]),  # one value wider than the terminal
        (["id", "note"], ["r-" * 50, "x" * 90]),  # the first column and another, both too wide
        (["only"], ["z" * 200]),
    ],
)
def test_a_value_wider_than_the_terminal_folds_whole_in_its_cell(
    header: list[str], row: list, capsys, monkeypatch
) -> None:
    from flows.terminal import print_rich_table

    monkeypatch.setenv("COLUMNS", "80")
    print_rich_table(header, [row])
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert max(len(line) for line in lines) <= 80 and "…" not in out, out
    for i, value in enumerate(row):  # each cell's pieces, line by line, give the value whole
        pieces = [line.split("│")[i + 1].strip() for line in lines if line.count("│") > len(row)]
        assert "".join(pieces) == str(value), (value, out)
