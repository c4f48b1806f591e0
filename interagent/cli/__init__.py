"""The `interagent` command. Each subcommand has --help; with --json it prints one JSON object
as its last line of output."""

from __future__ import annotations

import argparse
import json
import sys
import warnings

from interagent.cli import baselines, dit, evaluation, media, motions, tracking, world
from interagent.cli.common import CliError

__all__ = ["CliError", "build_parser", "main"]

PLUGIN_GROUP = "interagent.commands"
"""Entry point group of the functions that add commands from other packages (the studio's
`bench studio`): each is called with the command groups, {"bench": subparsers, ..., "": the
top level}, once the commands of this package are in place."""


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command, those of other packages' plugins included."""
    p = argparse.ArgumentParser(prog="interagent", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    groups = {"": sub}
    world.add_world_command(sub)
    for name, help in (("bench", "benchmarks that print figures"), ("track", "the interaction tracking policy"), ("dit", "the Inter-DiT diffusion policy")):
        groups[name] = _group(sub, name, help)
    world.add_bench_commands(groups["bench"])
    tracking.add_track_commands(groups["track"])
    dit.add_dit_commands(groups["dit"])
    evaluation.add_eval_command(sub)
    groups["evaluator"] = _group(sub, "evaluator", "the text-motion evaluator")
    evaluation.add_evaluator_commands(groups["evaluator"])
    dit.add_generate_command(sub)
    tracking.add_collect_command(sub)
    groups["motions"] = _group(sub, "motions", "the two-person motion library")
    motions.add_motions_commands(groups["motions"])
    media.add_media_commands(sub)
    groups["baseline"] = _group(sub, "baseline", "the baselines that need training (InterGen++)")
    baselines.add_baseline_commands(groups["baseline"])
    for add in plugins():
        add(groups)
    return p


def _group(sub, name: str, help: str):
    return sub.add_parser(name, help=help).add_subparsers(dest="what", required=True)


def plugins() -> list:
    """The command-adding functions registered under PLUGIN_GROUP by the installed packages;
    one that cannot be imported is skipped with a warning."""
    from importlib.metadata import entry_points

    found = []
    for ep in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name):
        try:
            found.append(ep.load())
        except ImportError as err:
            warnings.warn(f"the {ep.name} commands ({ep.value}) cannot be loaded: {err}", RuntimeWarning, stacklevel=2)
    return found


def emit(args: argparse.Namespace, result: dict, text: str | None = None) -> None:
    """Print a command's result: one JSON line with --json, else `text` or indented JSON."""
    if getattr(args, "json", False):
        print(json.dumps(result))
    else:
        print(text if text is not None else json.dumps(result, indent=2))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        result = args.fn(args)
    except (CliError, FileNotFoundError, KeyError, ValueError) as err:
        msg = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"interagent: error: {msg}", file=sys.stderr)
        return 2
    emit(args, result, result.pop("_text", None) if isinstance(result, dict) else None)
    return 0
