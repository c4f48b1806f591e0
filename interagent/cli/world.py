"""`interagent world` and the `interagent bench` group (figures printed, never asserted)."""

from __future__ import annotations

import argparse

from interagent.cli import flags
from interagent.cli.common import add_command, control_args, dit_checkpoint, sampling
from interagent.rules import REST_GAP


def cmd_world(args: argparse.Namespace) -> dict:
    from interagent.sim.scene import WorldConfig, build_world

    return build_world(WorldConfig(distance=args.distance)).facts()


def cmd_bench_physics(args: argparse.Namespace) -> dict:
    from interagent.bench import bench_physics

    return bench_physics(seconds=args.seconds)


def cmd_bench_env(args: argparse.Namespace) -> dict:
    from interagent.bench import bench_env

    return bench_env(num_envs=args.envs, seconds=args.seconds, compile=not args.eager)


def cmd_bench_attention(args: argparse.Namespace) -> dict:
    import torch

    from interagent.bench import bench_attention

    torch.set_num_threads(args.threads)
    return bench_attention(args.base, args.repeats, args.ratio)


def cmd_bench_control(args: argparse.Namespace) -> dict:
    """Closed-loop real-time factor and ms per denoising step on each inference path, and the
    batched loop's throughput; without the checkpoint (or with --width), an untrained model of
    the variant's size (or of that width). It measures the model's sampling, so it runs without
    the model's lead-in (whose seconds sample nothing) unless --lead-in is given."""
    import torch

    from interagent.bench import bench_checkpoint_control

    torch.set_num_threads(args.threads)
    settings = dict(sampling(args), lead_in=args.lead_in or 0.0)
    return bench_checkpoint_control(dit_checkpoint(args), args.variant, width=args.width, seed=args.seed, threads=args.threads, compile=args.compile,
                                    seconds=args.seconds, rounds=args.rounds, pairs=args.pairs, **settings)  # fmt: skip


def add_world_command(sub) -> None:
    sp = add_command(sub, "world", cmd_world, "build the two-humanoid world and print its facts")
    sp.add_argument("--distance", type=flags.start_gap, default=REST_GAP, help="pelvis-to-pelvis distance, metres")


def add_bench_commands(bench) -> None:
    sp = add_command(bench, "physics", cmd_bench_physics, "raw mj_step throughput of the pair on this machine")
    sp.add_argument("--seconds", type=flags.wall_seconds, default=3.0, help="wall time per measurement")
    sp = add_command(bench, "env", cmd_bench_env, "tracking env throughput (physics, features, reward) against bare mj_step")
    sp.add_argument("--envs", type=flags.count, default=128)
    sp.add_argument("--seconds", type=flags.wall_seconds, default=5.0)
    sp.add_argument("--eager", action="store_true", help="run the env's tensor work op by op, without torch.compile")

    sp = add_command(bench, "attention", cmd_bench_attention, "denoising step with sparse SIG against dense FIG attention, same width")
    sp.add_argument("--base", default="cpu", help="cpu or paper")
    sp.add_argument("--ratio", type=flags.finite_float(0.0, 1.0, above=True), default=0.5, help="SIG sparsity ratio")
    sp.add_argument("--repeats", type=flags.count, default=30)
    sp.add_argument("--threads", type=flags.threads, default=1)

    sp = add_command(bench, "control", cmd_bench_control, "closed-loop real-time factor and ms per denoising step of each inference path, and the batched loop")
    control_args(sp)
    sp.add_argument("--seconds", type=flags.episode_seconds, default=10.0, help="simulated seconds of each path (and of the batch)")
    sp.add_argument("--rounds", type=flags.count, default=4, help="interleaved slices of the paths")
    sp.add_argument("--pairs", type=flags.whole(0), default=0, help="also run N pairs in one batched closed loop")
    sp.add_argument("--compile", action="store_true", help="also the compiled path (torch.compile; a minute to compile the first time)")
    sp.add_argument("--width", type=flags.whole(8), default=None, help="an untrained model of this width instead of the checkpoint")
