"""Every `interagent` subcommand answers --help; errors are clear and exit with status 2."""

import argparse
import json
import subprocess
import sys

import pytest

from interagent.cli import build_parser, main
from interagent.rules import GAP_RANGE, MAX_EPISODE_S


def _leaf_commands(parser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _leaf_commands(sub, prefix + (name,))
            return
    yield prefix


COMMANDS = list(_leaf_commands(build_parser()))


def test_the_expected_commands_exist():
    assert {("world",), ("bench", "physics"), ("motions", "build"), ("motions", "list"), ("motions", "show")} <= set(COMMANDS)


def test_the_studio_registers_its_command_through_the_entry_point():
    assert ("bench", "studio") in COMMANDS  # ui.commands, through the interagent.commands entry points


REFUSED = [
    (["generate", "--prompt", "hi", "--guidance", "nan"], "--guidance", "[0, 50]"),
    (["generate", "--prompt", "hi", "--guidance", "inf"], "--guidance", "[0, 50]"),
    (["generate", "--prompt", "hi", "--guidance", "-1"], "--guidance", "[0, 50]"),
    (["generate", "--prompt", "hi", "--steps", "0"], "--steps", "whole number in [1, 1000]"),
    (["generate", "--prompt", "hi", "--steps", "2.5"], "--steps", "whole number"),
    (["generate", "--prompt", "hi", "--seconds", "-5"], "--seconds", f"(0, {MAX_EPISODE_S:g}]"),
    (["generate", "--prompt", "hi", "--seconds", "1e9"], "--seconds", f"{MAX_EPISODE_S:g} s is the longest episode"),
    (["generate", "--prompt", "hi", "--seconds", "nan"], "--seconds", "number of seconds"),
    (["generate", "--prompt", "hi", "--start-gap", str(GAP_RANGE[1] + 1)], "--start-gap", f"[{GAP_RANGE[0]:g}, {GAP_RANGE[1]:g}]"),
    (["generate", "--prompt", "hi", "--start-gap", str(GAP_RANGE[0] / 2)], "--start-gap", "number of metres"),
    (["generate", "--prompt", "hi", "--rescale", "1.5"], "--rescale", "[0, 1]"),
    (["generate", "--prompt", "hi", "--guidance-interval", "0", "nan"], "--guidance-interval", "[0, 1]"),
    (["generate", "--prompt", "hi", "--execute", "0"], "--execute", ">= 1"),
    (["generate", "--prompt", "hi", "--threads", "0"], "--threads", "whole number"),
    (["generate", "--prompt", "hi", "--seed", "-1"], "--seed", "whole number"),
    (["dit", "eval", "--start-gap", "9"], "--start-gap", "or 'data'"),
    (["dit", "eval", "--start-gap", "far"], "--start-gap", "or 'data'"),
    (["dit", "eval", "--pairs", "0"], "--pairs", ">= 1"),
    (["dit", "eval", "--lead-in", "2.5"], "--lead-in", "lead-in's first seconds"),
    (["dit", "export", "--run", "r", "--out", "o", "--lead-in", "-1"], "--lead-in", "[0, 2]"),
    (["bench", "control", "--pairs", "-2"], "--pairs", ">= 0"),
    (["bench", "physics", "--seconds", "0"], "--seconds", "(0, 86400]"),
    (["track", "train", "--lr", "nan"], "--lr", "(0, 1]"),
    (["track", "train", "--hours", "-1"], "--hours", "number of hours in (0, 8760]"),
    (["track", "train", "--action-std", "0"], "--action-std", "(0, 2]"),
    (["dit", "train", "--hold-weight", "2"], "--hold-weight", "[0, 1]"),
    (["dit", "export", "--run", "r", "--out", "o", "--guidance", "1e3"], "--guidance", "[0, 50]"),
    (["collect", "--noise", "0.01", "-0.1"], "--noise", ">= 0"),
    (["collect", "--push-share", "1.5"], "--push-share", "[0, 1]"),
    (["collect", "--hold-until", "1e9"], "--hold-until", "longest episode"),
    (["eval", "--table", "main", "--seconds", "inf"], "--seconds", "number of seconds"),
    (["evaluator", "train", "--steps", "-3"], "--steps", ">= 1"),
    (["motions", "build", "--clips", "0"], "--clips", ">= 1"),
    (["world", "--distance", "0"], "--distance", "number of metres"),
    (["bench", "studio", "--threads", "0"], "--threads", "whole number"),
]


@pytest.mark.parametrize("argv, flag, says", REFUSED, ids=[" ".join(a) for a, _, _ in REFUSED])
def test_a_numeric_flag_refuses_a_value_outside_its_range_by_name(argv, flag, says, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}: must be" in err and says in err and f"got {argv[-1]!r}" in err  # the value refused is the last


def test_every_numeric_flag_is_checked():
    """No numeric flag takes argparse's bare int or float: each has a range."""
    for command in COMMANDS:
        parser = build_parser()
        for name in command:
            parser = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
        plain = [a.dest for a in parser._actions if a.type in (int, float)]
        assert not plain, f"{' '.join(command)}: {plain}"


def test_an_empty_or_over_long_prompt_is_a_clear_error(capsys):
    assert main(["generate", "--prompt", "   ", "--json"]) == 2
    assert "--prompt: the prompt is empty" in capsys.readouterr().err
    assert main(["generate", "--prompt", "x" * 400, "--json"]) == 2
    assert "--prompt: the prompt has 400 characters" in capsys.readouterr().err


@pytest.mark.parametrize("command", COMMANDS, ids=" ".join)
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([*command, "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "usage: interagent" in out and "--json" in out


def test_module_entry_point_prints_json_last():
    out = subprocess.run([sys.executable, "-m", "interagent", "world", "--json"], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1])["agents"] == 2


def test_missing_library_is_a_clear_error(tmp_path, capsys):
    assert main(["motions", "list", "--path", str(tmp_path / "none"), "--json"]) == 2
    err = capsys.readouterr().err
    assert "no motion library" in err and "interagent motions build" in err


def test_metadata_paths_are_relative_to_the_repository(tmp_path):
    from interagent import paths

    assert paths.shown(paths.REPO_ROOT / "data" / "rollouts" / "v2") == "data/rollouts/v2"
    assert paths.shown(tmp_path / "x") == str(tmp_path / "x")  # outside: as given
    for meta in (paths.REPO_ROOT / "checkpoints").glob("*.json"):
        assert str(paths.REPO_ROOT) not in meta.read_text(), f"{meta.name} records this machine's path"
