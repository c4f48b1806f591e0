"""What the commands share: the user-facing error, adding a command, the sampling flags of
every command that drives the pair with Inter-DiT, and building its controller."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from interagent.baselines import FILES as BASELINES
from interagent.cli import flags
from interagent.rules import DEFAULT_FOLLOW_SHARE, EXECUTIONS


class CliError(Exception):
    """A user-facing error: printed without a traceback, exit status 2."""


def add_command(parent, name: str, fn: Callable, help: str) -> argparse.ArgumentParser:
    """A subcommand `name` of the subparsers `parent` that runs `fn(args)` (a dict to print),
    with --json."""
    sp = parent.add_parser(name, help=help, description=help)
    sp.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    sp.set_defaults(fn=fn)
    return sp


def quiet_log(args: argparse.Namespace):
    """A training run's log: print, or nothing with --json."""
    return (lambda *_: None) if args.json else print


def stop_after_s(args: argparse.Namespace) -> float | None:
    """--hours as seconds (None: no limit)."""
    return args.hours * 3600 if args.hours else None


def control_args(sp: argparse.ArgumentParser) -> None:
    """The flags of a command that drives the pair with a shipped Inter-DiT."""
    sp.add_argument("--variant", default="sig3", help="which shipped Inter-DiT (checkpoints/inter_dit_<variant>), or a baseline followed by the tracker: 'retrieval' (the library clip whose text is nearest), 'intergen' (InterGen++'s generated motion), 'closd' (InterGen++'s denoiser replanning every second from the simulation)")
    sp.add_argument("--checkpoint", default=None, help="an Inter-DiT checkpoint file instead; with a generating baseline (intergen, closd), its model file")
    sp.add_argument("--steps", type=flags.sample_steps, default=None, help="DDIM steps (default: the model's)")
    sp.add_argument("--guidance", type=flags.guidance, default=None, help="classifier-free guidance scale (default: the model's own: 9 for the main model, 7 for the other shipped ones, else 3.5)")
    sp.add_argument("--rescale", type=flags.share, default=None, help="guidance rescale phi in [0, 1] (default: the model's own, else 0)")
    sp.add_argument("--guidance-interval", type=flags.share, nargs=2, default=None, metavar=("LO", "HI"),
                    help="guide only the sampling steps of noise level t/T in [LO, HI] (default: the model's own, else 0 1: every step)")
    sp.add_argument("--last-level", type=flags.last_level, default=None,
                    help="noise level t/T in [0, 1) the last DDIM step predicts from (default: the model's own, else 0)")
    sp.add_argument("--onset-s", type=flags.onset_seconds, default=None,
                    help="seconds of a prompt's start whose samplings take the onset's steps and guidance (default: the model's own; 0: no onset)")
    sp.add_argument("--onset-steps", type=flags.sample_steps, default=None, help="DDIM steps of a sampling in the onset (default: the model's own)")
    sp.add_argument("--onset-guidance", type=flags.guidance, default=None, help="guidance scale of a sampling in the onset (default: the model's own)")
    sp.add_argument("--lead-in", type=flags.lead_in_seconds, default=None,
                    help="seconds of each prompt's start in which the tracker follows the training clip the prompt reads as (its kind, then the nearest text), Inter-DiT driving from there (default: the model's own; 0: none)")
    sp.add_argument("--lead-in-before-act", type=flags.lead_in_seconds, default=None, metavar="S",
                    help="with a lead-in: each one also ends S seconds before its clip's act first passes the kind's interaction test, so that the act is the model's")
    sp.add_argument("--execute", type=flags.count, default=2, help="predicted actions executed per sampling (1..m; the studio uses 2)")
    sp.add_argument("--temperature", type=flags.temperature, default=1.0,
                    help="scale of the sampler's starting noise (1: the model's distribution; 0: one deterministic window per history, whatever the seed)")
    sp.add_argument("--execution", choices=EXECUTIONS, default="actions",
                    help="how a sampled window drives the pair: its actions as PD targets (the paper), its predicted states followed by the tracker (tracker.safetensors beside the model, else the shipped one), or its actions with the legs' targets pulled towards the tracker's by --follow-share")
    sp.add_argument("--follow-share", type=flags.share, default=None,
                    help=f"the blended execution's share of the tracker in the legs' PD targets (default: the model's own, else {DEFAULT_FOLLOW_SHARE:g})")
    sp.add_argument("--text-snap", action="store_true",
                    help="read each prompt as the nearest training phrasing (cosine of the text embeddings) before the model sees it")
    sp.add_argument("--guard", action="store_true",
                    help="the balance guard: an agent about to fall (its capture point off its feet) is held standing by the balance policy (balance.safetensors, else the tracker) until steady")
    sp.add_argument("--threads", type=flags.threads, default=2)
    sp.add_argument("--seed", type=flags.seed, default=0)


def dit_checkpoint(args: argparse.Namespace) -> str:
    """The checkpoint --checkpoint names, else the shipped one of --variant."""
    from interagent import paths

    return args.checkpoint or str(paths.checkpoint_dir() / f"inter_dit_{args.variant}.safetensors")


def sampling(args: argparse.Namespace) -> dict:
    """The sampler's settings the flags give (None: the model's own)."""
    return {"steps": args.steps, "guidance": args.guidance, "execute": args.execute, "rescale": args.rescale, "guidance_interval": args.guidance_interval,
            "execution": args.execution, "temperature": args.temperature, "follow_share": args.follow_share, "last_level": args.last_level,
            "text_snap": args.text_snap, "guard": args.guard, "onset": onset(args), "lead_in": args.lead_in,
            "lead_in_before_act": args.lead_in_before_act}  # fmt: skip


def onset(args: argparse.Namespace) -> tuple:
    """The onset sampler's (seconds, steps, guidance) the --onset-* flags give (None: the model's own)."""
    return args.onset_s, args.onset_steps, args.onset_guidance


def build_controller(args: argparse.Namespace, pairs: int | None = None):
    """The checkpoint's closed loop with the sampling flags: a `Controller`, or a
    `BatchedController` of `pairs` pairs; a missing checkpoint's error names --variant."""
    from interagent.batched_control import BatchedController
    from interagent.control import Controller

    if args.variant in BASELINES:  # a baseline: no Inter-DiT, the shipped tracker on its clips (--checkpoint: another model file of it)
        from interagent import paths
        from interagent.baselines import tracked_controller

        try:
            return tracked_controller(args.variant, paths.checkpoint_dir(), seed=args.seed, generator=args.checkpoint)
        except ValueError as err:
            raise CliError(f"--checkpoint: {err}") from None
    path = dit_checkpoint(args)
    try:
        if pairs is None:
            return Controller.from_checkpoint(path, seed=args.seed, **sampling(args))
        return BatchedController.from_checkpoint(path, pairs=pairs, threads=args.threads, **sampling(args))
    except FileNotFoundError as err:
        if Path(path).is_file():
            raise
        raise FileNotFoundError(f"{err} --variant {args.variant}") from err
