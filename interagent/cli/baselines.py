"""The `interagent baseline` group: train, export and check the baselines that need training
(InterGen++); retrieval + tracker needs only the shipped tracker."""

from __future__ import annotations

import argparse

from interagent.cli import flags
from interagent.cli.common import add_command, quiet_log


def cmd_baseline_train(args: argparse.Namespace) -> dict:
    import torch

    from interagent.baselines.kinematic import KinematicConfig, KinematicTrainConfig, train
    from interagent.model.text import make_text_encoder
    from interagent.motion.library import MotionLibrary

    torch.set_num_threads(args.threads)
    lib = MotionLibrary.open(args.motions) if args.motions else MotionLibrary.open_default()
    cfg = KinematicTrainConfig(iterations=args.iterations, batch=args.batch, lr=args.lr, seed=args.seed)
    last = train(lib, make_text_encoder("minilm"), args.run, KinematicConfig(width=args.width, depth=args.depth), cfg,
                 hours=args.hours, log=quiet_log(args))  # fmt: skip
    return {"method": args.method, "run": args.run, "checkpoint": str(last)}


def cmd_baseline_export(args: argparse.Namespace) -> dict:
    import json

    from interagent.baselines.kinematic import export

    quality = json.loads(open(args.quality).read()) if args.quality else None
    export(args.run, args.out, quality, guidance=args.guidance, smooth_s=args.smooth_s)
    return {"out": args.out}


def cmd_baseline_check(args: argparse.Namespace) -> dict:
    """The kinematic motion alone, before any tracking: the share of texts whose generated motion
    passes its kind's interaction test (a quick check of a run, and the guidance's choice)."""
    import torch

    from interagent.baselines.kinematic import kinematic_check
    from interagent.motion.library import MotionLibrary

    torch.set_num_threads(args.threads)
    lib = MotionLibrary.open(args.motions) if args.motions else MotionLibrary.open_default()
    return kinematic_check(args.checkpoint, lib, split=args.split, per_kind=args.per_kind, guidance=args.guidance, seed=args.seed)


def add_baseline_commands(group) -> None:
    sp = add_command(group, "train", cmd_baseline_train, "train (or resume) a kinematic baseline on the library's train clips")
    sp.add_argument("method", choices=("intergen",), help="intergen: InterGen++ (a two-person kinematic diffusion model)")
    sp.add_argument("--run", default="runs/intergen", help="run folder; an existing one is resumed")
    sp.add_argument("--iterations", type=flags.count, default=4000)
    sp.add_argument("--batch", type=flags.count, default=32)
    sp.add_argument("--lr", type=flags.positive, default=2e-4)
    sp.add_argument("--width", type=flags.count, default=96)
    sp.add_argument("--depth", type=flags.count, default=3)
    sp.add_argument("--hours", type=flags.hours, default=None, help="stop after this wall time (resumable)")
    sp.add_argument("--motions", default=None, help="motion library folder (default: the newest)")
    sp.add_argument("--threads", type=flags.threads, default=2)
    sp.add_argument("--seed", type=flags.seed, default=0)

    sp = add_command(group, "export", cmd_baseline_export, "write a kinematic baseline's run for shipping (checkpoints/intergen.safetensors)")
    sp.add_argument("--run", required=True, help="the run's last.safetensors")
    sp.add_argument("--out", default="checkpoints/intergen.safetensors")
    sp.add_argument("--quality", default=None, help="a JSON file of measured figures to store")
    sp.add_argument("--guidance", type=flags.guidance, default=None, help="the guidance scale it samples with by default (else the run's)")
    sp.add_argument("--smooth-s", type=flags.finite_float(0.0, 1.0, unit="seconds"), default=None,
                    help="std of the Gaussian smoothing in time of its motion before tracking (else the run's, 0)")

    sp = add_command(group, "check", cmd_baseline_check, "kinematic motions alone: the share that passes its kind's interaction test")
    sp.add_argument("--checkpoint", default="checkpoints/intergen.safetensors")
    sp.add_argument("--split", choices=("train", "val", "test"), default="val")
    sp.add_argument("--per-kind", type=flags.count, default=3, help="texts per kind (the first text of that many clips)")
    sp.add_argument("--guidance", type=flags.guidance, default=None, help="guidance scale (default: the checkpoint's)")
    sp.add_argument("--motions", default=None)
    sp.add_argument("--threads", type=flags.threads, default=2)
    sp.add_argument("--seed", type=flags.seed, default=0)
