"""The `interagent baseline` group: train, export and check the baselines that need training
(InterGen++, InterMask++; CLoSD runs on InterGen++'s file); retrieval + tracker needs only the
shipped tracker."""

from __future__ import annotations

import argparse

from interagent.cli import flags
from interagent.cli.common import CliError, add_command, quiet_log


def cmd_baseline_train(args: argparse.Namespace) -> dict:
    import torch

    from interagent.model.text import make_text_encoder
    from interagent.motion.library import MotionLibrary

    torch.set_num_threads(args.threads)
    lib = MotionLibrary.open(args.motions) if args.motions else MotionLibrary.open_default()
    run = args.run or f"runs/{args.method}"
    size = {k: v for k, v in (("width", args.width), ("depth", args.depth)) if v is not None}
    if args.method == "intergen":
        from interagent.baselines.kinematic import KinematicConfig, KinematicTrainConfig, train

        cfg = KinematicTrainConfig(iterations=args.iterations, batch=args.batch, lr=args.lr, seed=args.seed)
        last = train(lib, make_text_encoder("minilm"), run, KinematicConfig(**size), cfg, hours=args.hours, log=quiet_log(args))
    else:
        from interagent.baselines.masked import MaskedConfig, MaskedTrainConfig, train

        cfg = MaskedTrainConfig(vq_iterations=args.vq_iterations, iterations=args.iterations, batch=args.batch, lr=args.lr, seed=args.seed)
        last = train(lib, make_text_encoder("minilm"), run, MaskedConfig(**size), cfg, hours=args.hours, log=quiet_log(args))
    return {"method": args.method, "run": run, "checkpoint": str(last)}


def cmd_baseline_export(args: argparse.Namespace) -> dict:
    import json

    from interagent.baselines import kinematic, masked
    from interagent.checkpoint import read_kind

    quality = json.loads(open(args.quality).read()) if args.quality else None
    kind = read_kind(args.run)
    if kind not in (kinematic.KIND, masked.KIND):
        raise CliError(f"--run: {args.run} is no kinematic baseline's run (its kind: {kind!r})")
    out = args.out or f"checkpoints/{kind}.safetensors"
    (kinematic if kind == kinematic.KIND else masked).export(args.run, out, quality, guidance=args.guidance, smooth_s=args.smooth_s)
    return {"out": out, "kind": kind}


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
    sp.add_argument("method", choices=("intergen", "intermask"),
                    help="intergen: InterGen++ (a two-person kinematic diffusion model); intermask: InterMask++ (VQ tokens, masked transformer)")
    sp.add_argument("--run", default=None, help="run folder (default: runs/<method>); an existing one is resumed")
    sp.add_argument("--iterations", type=flags.count, default=4000, help="steps of the diffusion model, or of InterMask++'s transformer")
    sp.add_argument("--vq-iterations", type=flags.count, default=3000, help="intermask: steps of the tokeniser, before the transformer's")
    sp.add_argument("--batch", type=flags.count, default=32)
    sp.add_argument("--lr", type=flags.positive, default=2e-4)
    sp.add_argument("--width", type=flags.count, default=None, help="model width (default: intergen 96, intermask 128)")
    sp.add_argument("--depth", type=flags.count, default=None, help="blocks (default: intergen 3, intermask 4)")
    sp.add_argument("--hours", type=flags.hours, default=None, help="stop after this wall time (resumable)")
    sp.add_argument("--motions", default=None, help="motion library folder (default: the newest)")
    sp.add_argument("--threads", type=flags.threads, default=2)
    sp.add_argument("--seed", type=flags.seed, default=0)

    sp = add_command(group, "export", cmd_baseline_export, "write a kinematic baseline's run for shipping (checkpoints/<method>.safetensors)")
    sp.add_argument("--run", required=True, help="the run's last.safetensors")
    sp.add_argument("--out", default=None, type=flags.checkpoint_file,
                    help="default: checkpoints/intergen.safetensors or checkpoints/intermask.safetensors, by the run's kind")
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
