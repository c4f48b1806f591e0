"""The `interagent track` group (the tracking policy) and `interagent collect` (its rollouts)."""

from __future__ import annotations

import argparse
from pathlib import Path

from interagent.cli import flags
from interagent.cli.common import CliError, add_command, quiet_log, stop_after_s
from interagent.rules import EXECUTIONS
from interagent.tracking.balance import DIRECTIONS, SPEEDS


def cmd_track_train(args: argparse.Namespace) -> dict:
    import torch

    from interagent.tracking.ppo import tracker_trainer

    torch.set_num_threads(args.threads)
    trainer = tracker_trainer(args.run, args.steps, envs=args.envs, threads=args.threads, seed=args.seed, clips=args.clips, motions=args.motions,
                              kinds=args.kinds, lr=args.lr, target_kl=args.target_kl, curriculum_floor=args.curriculum_floor,
                              snapshot_every=args.snapshot_every, init=args.init, init_other_library=args.init_other_library,
                              push_rate=args.push_rate, push_mps=args.push_mps, push_drift=args.push_drift,
                              critic_warmup=args.critic_warmup, standing=args.standing, settle=args.settle,
                              recovery_reward=True if args.recovery_reward else None, action_std=args.action_std, settle_caught=args.settle_caught)  # fmt: skip
    result = trainer.run(log=quiet_log(args), stop_after_s=stop_after_s(args), progress=not args.json)
    return {"run": args.run, "iteration": trainer.iteration, "env_steps": trainer.env_steps, **{k: v for k, v in result.items() if k.startswith("charts/")}}


def cmd_track_export(args: argparse.Namespace) -> dict:
    """Ship a run's policy (tracking.policy.export_tracker)."""
    from interagent.tracking.policy import export_tracker

    return export_tracker(args.run, args.out, quality=args.quality, average=args.average)


def cmd_track_eval(args: argparse.Namespace) -> dict:
    import torch

    from interagent.tracking.evaluate import evaluate_splits

    torch.set_num_threads(args.threads)
    return evaluate_splits(args.checkpoint, args.splits, clips=args.clips, motions=args.motions, kinds=args.kinds)


def cmd_track_balance(args: argparse.Namespace) -> dict:
    import torch

    from interagent.tracking.balance import balance_probe

    torch.set_num_threads(args.threads)
    if not Path(args.checkpoint).is_file():
        raise CliError(f"--checkpoint: no tracker at {args.checkpoint} (make one with `interagent track export`)")
    res = balance_probe(args.checkpoint, speeds=sorted(args.speeds), directions=args.directions)
    if not args.json:
        for d, r in res["directions"].items():
            print(f"{d:>9}: survives {r['survived_mps']:.2f} m/s; " + ", ".join(f"{s['mps']:g}: {'fell' if s['fell'] else 'up'}" for s in r["shoves"]))
    return res


def cmd_collect(args: argparse.Namespace) -> dict:
    from interagent import paths
    from interagent.tracking.collect import CollectConfig, collect

    cfg = CollectConfig(rollouts=args.rollouts, max_tries=args.max_tries, noise=tuple(args.noise), noise_rho=args.noise_rho,
                        hold_until_s=args.hold_until, clips_per_shard=args.clips_per_shard, envs=args.envs, seed=args.seed,
                        driver=args.driver or "", drive_s=tuple(args.drive_s), push_share=args.push_share, push_mps=tuple(args.push_mps),
                        failed_prefix_s=args.failed_prefix_s, driver_execution=args.driver_execution, driver_follow_share=args.driver_follow_share,
                        warp=args.warp, driver_first=args.driver_first)  # fmt: skip
    if args.driver and not Path(args.driver).is_file():
        raise CliError(f"no Inter-DiT checkpoint {args.driver} to drive the closed-loop data")
    out = args.out or str(paths.rollouts_dir())
    try:
        manifest = collect(args.checkpoint, out, cfg, splits=tuple(args.splits), motions=args.motions, workers=args.workers, limit=args.clips,
                           progress=not args.json, kinds=args.kinds)  # fmt: skip
    except ValueError as err:
        raise CliError(str(err)) from err
    return dict(manifest, path=out)


def add_track_commands(track) -> None:
    sp = add_command(track, "train", cmd_track_train, "train (or resume) the tracker with PPO")
    sp.add_argument("--run", default="runs/tracker", help="run folder; an existing one is resumed")
    sp.add_argument("--init", default=None, help="start a new run from a shipped policy, e.g. checkpoints/tracker.safetensors")
    sp.add_argument("--init-other-library", action="store_true", help="let --init take a policy of another motion library version")
    sp.add_argument("--recovery-reward", action="store_true",
                    help="within a shove's grace, reward staying upright and coming to rest instead of tracking the pose (also for a resumed run)")
    sp.add_argument("--standing", action="store_true",
                    help="follow the rest pose held still instead of the library's clips: a balance policy, trained with --push-rate (needs --init-other-library to start from the tracker)")
    sp.add_argument("--settle", action="store_true",
                    help="follow library clips cut at a random pose that settle into the rest pose where the pair stands, and the rest pose held still: "
                         "a balance policy for agents the guard takes mid-act, trained with --push-rate")
    sp.add_argument("--settle-caught", nargs="+", default=None, metavar="FILE",
                    help="with --settle: also settle from the states where the guard took an agent in a model's closed loop "
                         "(`dit eval --guard --catches FILE`; a file given twice counts twice)")
    sp.add_argument("--steps", type=flags.count, default=40_000_000, help="total env steps")
    sp.add_argument("--hours", type=flags.hours, default=None, help="stop after this wall time (resumable)")
    sp.add_argument("--envs", type=flags.count, default=128, help="simulated pairs")
    sp.add_argument("--clips", type=flags.count, default=None, help="train on a subset of N clips")
    sp.add_argument("--kinds", nargs="+", default=None, metavar="KIND",
                    help="train on these interaction kinds only (e.g. a warm-started run on the kinds that still fail)")
    sp.add_argument("--threads", type=flags.threads, default=2)
    sp.add_argument("--seed", type=flags.seed, default=0)
    sp.add_argument("--motions", default=None, help="motion library folder")
    sp.add_argument("--lr", type=flags.finite_float(0.0, 1.0, above=True), default=None, help="learning rate (also replaces a resumed run's)")
    sp.add_argument("--target-kl", type=flags.positive, default=None, help="adaptive learning rate around this KL per minibatch")
    sp.add_argument("--snapshot-every", type=flags.whole(0), default=None, metavar="N",
                    help="also keep the full state every N iterations under RUN/snapshots/ (to choose among or average)")
    sp.add_argument("--curriculum-floor", type=flags.share, default=None, metavar="W",
                    help="sampling weight every clip keeps next to its failure rate (default 0.1; lower samples the failing clips more; also for a resumed run)")
    sp.add_argument("--push-rate", type=flags.non_negative, default=None, metavar="PER_S",
                    help="shove a random agent of each pair this often per simulated second (default 0: never; also for a resumed run)")
    sp.add_argument("--push-mps", type=flags.non_negative, nargs=2, default=None, metavar=("LO", "HI"),
                    help="range of a shove's horizontal speed in m/s (default 0.3 0.9)")
    sp.add_argument("--push-drift", type=flags.positive, default=None, metavar="M",
                    help="for 2 s after a shove the pair may drift this far (mean body error, m) before the episode ends "
                         "(default: the 0.5 m limit of every step; also for a resumed run)")
    sp.add_argument("--critic-warmup", type=flags.whole(0), default=0, metavar="N",
                    help="update only the value function for the first N iterations of this call (the policy as it was), "
                         "e.g. when shoves are added to a trained tracker (default 0)")
    sp.add_argument("--action-std", type=flags.finite_float(0.0, 2.0, above=True), default=None, metavar="S",
                    help="set the policy's action spread to S (every hinge; the trained tracker's is about 0.12) from this call on, "
                         "to explore what the trained spread never tries, such as stepping out of a shove (default: as it is)")
    sp = add_command(track, "export", cmd_track_export, "write a run's policy (no critic, no optimiser) for shipping")
    sp.add_argument("--run", default="runs/tracker", help="run folder (its last state) or a snapshot file of one")
    sp.add_argument("--out", default="checkpoints/tracker.safetensors")
    sp.add_argument("--quality", default=None, help="a JSON file of measured figures (track eval --json) to store")
    sp.add_argument("--average", nargs="+", default=None, metavar="SNAPSHOT",
                    help="average the policy's weights with these snapshots of the same run (track train --snapshot-every)")
    sp = add_command(track, "eval", cmd_track_eval, "success rates and MPJPE on train and test clips")
    sp.add_argument("--checkpoint", default="checkpoints/tracker.safetensors")
    sp.add_argument("--clips", type=flags.count, default=None, help="evaluate N clips per split (quick)")
    sp.add_argument("--splits", nargs="+", default=["train", "test"], choices=["train", "val", "test"],
                    help="splits to evaluate (val: to choose among a run's snapshots without looking at test)")
    sp.add_argument("--kinds", nargs="+", default=None, metavar="KIND", help="evaluate these interaction kinds only")
    sp.add_argument("--threads", type=flags.threads, default=2)
    sp.add_argument("--motions", default=None, help="motion library folder")
    sp = add_command(track, "balance", cmd_track_balance, "the fastest shove the tracker survives while it holds the pair standing, per direction")
    sp.add_argument("--checkpoint", default="checkpoints/tracker.safetensors")
    sp.add_argument("--speeds", type=flags.positive, nargs="+", default=list(SPEEDS), metavar="MPS", help="shove speeds in m/s")
    sp.add_argument("--directions", nargs="+", default=list(DIRECTIONS), choices=list(DIRECTIONS), help="shove directions in each agent's heading frame")
    sp.add_argument("--threads", type=flags.threads, default=1)


def add_collect_command(sub) -> None:
    from interagent.tracking.collect import CollectConfig

    dc = CollectConfig()
    sp = add_command(sub, "collect", cmd_collect, "noisy tracker rollouts -> state-action dataset (resumable)")
    sp.add_argument("--checkpoint", default="checkpoints/tracker_rollouts_v2.safetensors",
                    help="tracker (default: the one that collected data/rollouts/v2, what the shipped Inter-DiT models learnt from)")
    sp.add_argument("--out", default=None, help="output folder (default: data/rollouts/v2)")
    sp.add_argument("--rollouts", type=flags.count, default=dc.rollouts, help="successful rollouts kept per clip")
    sp.add_argument("--max-tries", type=flags.count, default=dc.max_tries, help="attempts per clip")
    sp.add_argument("--noise", type=flags.non_negative, nargs="+", default=list(dc.noise),
                    help="action noise std, policy units; several are used in turn by a clip's attempts (the paper: 0.01)")
    sp.add_argument("--noise-rho", type=flags.finite_float(-1.0, 1.0), default=dc.noise_rho, help="step-to-step correlation of the noise (the paper: 0, white)")
    sp.add_argument("--hold-until", type=flags.episode_span, default=dc.hold_until_s,
                    help="rollouts go on, the reference holding its last frame, until they last this many seconds (the paper: 0)")
    sp.add_argument("--clips", type=flags.count, default=None, help="N clips per split (quick)")
    sp.add_argument("--clips-per-shard", type=flags.count, default=dc.clips_per_shard, help="clips per shard file (one worker's job)")
    sp.add_argument("--envs", type=flags.count, default=dc.envs, help="simulated pairs stepped together in a worker")
    sp.add_argument("--workers", type=flags.count, default=2)
    sp.add_argument("--seed", type=flags.seed, default=0)
    sp.add_argument("--motions", default=None, help="motion library folder")
    sp.add_argument("--splits", nargs="+", choices=("train", "val", "test"), default=["train", "val", "test"], help="the library splits to roll out")
    sp.add_argument("--driver", default=None, help="an Inter-DiT checkpoint that drives in turns with the tracker (closed-loop data, DAgger)")
    sp.add_argument("--driver-execution", choices=EXECUTIONS, default=dc.driver_execution,
                    help="how the driver's windows drive the pair: actions, tracked, or blended (the legs pulled towards the tracker's by --driver-follow-share)")
    sp.add_argument("--driver-follow-share", type=flags.share, default=dc.driver_follow_share, help="with --driver-execution blended: the tracker's share of the legs' targets")
    sp.add_argument("--drive-s", type=flags.episode_span, nargs=2, default=list(dc.drive_s), metavar=("MIN", "MAX"),
                    help="seconds of each driving turn")
    sp.add_argument("--push-share", type=flags.share, default=dc.push_share, help="share of rollouts in which one agent is shoved once, 1-6 s in (perturbed data)")
    sp.add_argument("--push-mps", type=flags.non_negative, nargs=2, default=list(dc.push_mps), metavar=("MIN", "MAX"), help="speed range of a shove, m/s")
    sp.add_argument("--failed-prefix-s", type=flags.non_negative, default=dc.failed_prefix_s,
                    help="with --driver: keep a failed attempt up to this many seconds before it failed (0: drop it)")
    sp.add_argument("--kinds", nargs="+", default=None, metavar="KIND", help="roll out the clips of these kinds only (default: every kind)")
    sp.add_argument("--driver-first", action="store_true",
                    help="with --driver: every rollout starts with the driver's turn (its onset sampler's states, not the tracker's start)")
    sp.add_argument("--warp", action="store_true",
                    help="with --driver: the clip's clock waits for a pair that moves slower than it (the tracker takes over from the "
                         "clip's frame nearest where the pair stands, never further back)")
