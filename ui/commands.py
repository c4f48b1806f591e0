"""The studio's commands of the `interagent` command line, registered through the entry point
group `interagent.commands` (pyproject.toml): `interagent bench studio` and `bench soak`."""

from __future__ import annotations

import argparse

from interagent.cli import flags
from interagent.cli.common import add_command
from interagent.rules import INFERENCE_PATHS


def cmd_bench_studio(args: argparse.Namespace) -> dict:
    from ui.bench import bench_studio

    return bench_studio(args.variant, args.seconds, compare=args.compare, threads=args.threads, inference=args.inference)


def cmd_bench_soak(args: argparse.Namespace) -> dict:
    from ui.soak import soak

    return soak(args.minutes, args.tabs, args.variant, args.every, args.seed, args.threads, log=(lambda *_: None) if args.json else print)


def add_commands(groups: dict) -> None:
    """Add the studio's commands to the `interagent` command groups."""
    sp = add_command(groups["bench"], "studio", cmd_bench_studio, "frames per second delivered to one client and the server's CPU share, live")
    sp.add_argument("--variant", default="sig3")
    sp.add_argument("--compare", default=None, help="a second variant side by side")
    sp.add_argument("--inference", choices=INFERENCE_PATHS, default="fast", help="the controllers' inference path (the studio's default: fast)")
    sp.add_argument("--seconds", type=flags.wall_seconds, default=10.0)
    sp.add_argument("--threads", type=flags.threads, default=1, help="torch threads for sampling (the studio's default: 1)")
    sp = add_command(groups["bench"], "soak", cmd_bench_soak,
                     "the studio live for M minutes while K websocket clients come and go and prompts, pushes and resets happen: memory, frames, errors")  # fmt: skip
    sp.add_argument("--minutes", type=flags.finite_float(0.0, 24 * 60.0, above=True, unit="minutes"), default=30.0)
    sp.add_argument("--tabs", type=flags.whole(1, 64), default=5, help="browser-like clients at once")
    sp.add_argument("--variant", default="sig3")
    sp.add_argument("--every", type=flags.finite_float(0.5, 600.0, unit="seconds"), default=4.0, help="seconds between the user's actions (on average)")
    sp.add_argument("--seed", type=flags.seed, default=0)
    sp.add_argument("--threads", type=flags.threads, default=2)
