"""One CLI vocabulary: every option of every sub-command has help, a recording is ``--data`` everywhere (older
spellings are hidden aliases), and every list option takes the same comma-separated syntax."""

from __future__ import annotations

import argparse
import importlib

import pytest

from peers.cli import COMMANDS, OneLineParser


def parser_of(name: str) -> argparse.ArgumentParser:
    module_name, help_ = COMMANDS[name]
    parser = OneLineParser(prog=f"gazegrasp {name}", description=help_)
    importlib.import_module(module_name).add_arguments(parser)
    return parser


def visible_options(parser: argparse.ArgumentParser):
    return [a for a in parser._actions if a.help != argparse.SUPPRESS and not isinstance(a, argparse._HelpAction)]


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_option_has_help(name):
    missing = [a.option_strings[-1] if a.option_strings else a.dest for a in visible_options(parser_of(name))
               if not (a.help and a.help.strip())]
    assert not missing, f"gazegrasp {name}: options without help text: {missing}"


RECORDING_WORDS = ("--replay", "--recording", "--rec", "--input")


@pytest.mark.parametrize("name", list(COMMANDS))
def test_a_recording_is_named_data_everywhere(name):
    parser = parser_of(name)
    names = {s for a in visible_options(parser) for s in a.option_strings}
    assert not names & set(RECORDING_WORDS), f"gazegrasp {name}: a recording is --data"
    positional = [a.dest for a in visible_options(parser) if not a.option_strings]
    assert not {"recording", "path", "data"} & set(positional), f"gazegrasp {name}: a recording is --data"


@pytest.mark.parametrize("name, argv", [("armband", ["--replay", "."]), ("glasses", ["--replay", "."]),
                                        ("fixations", ["."]), ("show-fixation", [".", "--out", "x.png"]),
                                        ("vision-eval", ["."]), ("inspect", ["."])])
def test_old_spellings_of_the_recording_still_work_and_warn(name, argv, capsys):
    args = parser_of(name).parse_args(argv)
    assert str(args.data) == "."
    assert "deprecated, use --data" in capsys.readouterr().err
    assert "--replay" not in parser_of(name).format_help()


@pytest.mark.parametrize("name, flag, text, want", [
    ("demo", "--tasks", ["0,9,48"], [0, 9, 48]), ("demo", "--tasks", ["0", "9"], [0, 9]),
    ("synth", "--tasks", ["4,5"], [4, 5]), ("synth", "--tasks", ["4", "5,6"], [4, 5, 6]),
    ("protocol", "--tasks", ["0,9"], [0, 9]), ("protocol", "--wait-for", ["recorder,armband"], ["recorder", "armband"]),
    ("protocol", "--wait-for", ["recorder", "armband"], ["recorder", "armband"]),
    ("evaluate", "--subjects", ["S001,S002"], ["S001", "S002"]), ("train", "--repetitions", ["1,2,3"], [1, 2, 3]),
])
def test_every_list_option_is_comma_separated(name, flag, text, want):
    required = {"synth": ["--out", "o"], "evaluate": ["--data", ".", "--out", "o"],
                "train": ["--data", ".", "--out", "m.npz"]}.get(name, [])
    parser = parser_of(name)
    args = parser.parse_args([*required, flag, *text])
    assert getattr(args, flag.lstrip("-").replace("-", "_")) == want
    action = next(a for a in parser._actions if flag in a.option_strings)
    assert "comma-separated" in action.help


def test_a_bad_list_is_one_usage_line(capsys):
    with pytest.raises(SystemExit) as exc:
        parser_of("demo").parse_args(["--tasks", "0,x"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "comma-separated list of task indices" in err
