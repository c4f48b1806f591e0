"""Every `interagent` subcommand answers --help; errors are clear and exit with status 2."""

import argparse
import json
import subprocess
import sys

import pytest

from interagent.cli import _parser, main


def _leaf_commands(parser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _leaf_commands(sub, prefix + (name,))
            return
    yield prefix


COMMANDS = list(_leaf_commands(_parser()))


def test_the_expected_commands_exist():
    assert {("world",), ("bench", "physics"), ("motions", "build"), ("motions", "list"), ("motions", "show")} <= set(COMMANDS)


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
