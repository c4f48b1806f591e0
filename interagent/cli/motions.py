"""The `interagent motions` group: the two-person motion library."""

from __future__ import annotations

import argparse

from interagent.cli import flags
from interagent.cli.common import add_command


def cmd_motions_build(args: argparse.Namespace) -> dict:
    from interagent.motion.library import build_dataset

    return build_dataset(args.out, n_clips=args.clips, seed=args.seed, workers=args.workers, progress=not args.json,
                         **({"version": args.version} if args.version else {}))  # fmt: skip


def cmd_motions_list(args: argparse.Namespace) -> dict:
    return _library(args.path).summary()


def cmd_motions_show(args: argparse.Namespace) -> dict:
    return _library(args.path).get(args.clip_id).summary()


def _library(path: str | None):
    from interagent.motion.library import MotionLibrary

    return MotionLibrary.open(path) if path else MotionLibrary.open_default()


def add_motions_commands(motions) -> None:
    sp = add_command(motions, "build", cmd_motions_build, "generate the procedural library with splits")
    sp.add_argument("--out", default=None, help="output folder (default: data/motions/<version>)")
    sp.add_argument("--clips", type=flags.count, default=1200, help="number of clips")
    sp.add_argument("--seed", type=flags.seed, default=0)
    sp.add_argument("--workers", type=flags.count, default=2, help="processes")
    sp.add_argument("--version", type=flags.count, default=None,
                    help="generator version (default: the newest; 1 is the library the shipped Inter-DiT rollouts came from)")
    for name, fn, text in [("list", cmd_motions_list, "counts per kind and split"),
                           ("show", cmd_motions_show, "one clip's texts and parameters")]:  # fmt: skip
        sp = add_command(motions, name, fn, text)
        sp.add_argument("--path", default=None, help="library folder (default: the newest under data/motions)")
        if name == "show":
            sp.add_argument("clip_id")
