"""The `interagent` command. Each subcommand has --help; with --json it prints one JSON object
as its last line of output."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable


class CliError(Exception):
    """A user-facing error: printed without a traceback, exit status 2."""


def _emit(args: argparse.Namespace, result: dict, text: str | None = None) -> None:
    if getattr(args, "json", False):
        print(json.dumps(result))
    else:
        print(text if text is not None else json.dumps(result, indent=2))


def cmd_world(args: argparse.Namespace) -> dict:
    from interagent.sim import constants as C
    from interagent.sim.scene import WorldConfig, build_world

    world = build_world(WorldConfig(distance=args.distance))
    m = world.model
    return {
        "agents": C.N_AGENTS,
        "bodies_per_agent": len(world.agents[0].body_ids),
        "actuators_per_agent": world.agents[0].ctrl.stop - world.agents[0].ctrl.start,
        "dof_per_agent": C.N_DOF,
        "mass_kg": round(world.mass_per_agent, 3),
        "physics_hz": round(1.0 / m.opt.timestep),
        "control_hz": C.CONTROL_HZ,
        "distance_m": args.distance,
        "nq": m.nq,
        "nv": m.nv,
        "ngeom": m.ngeom,
        "contacts_at_rest": int(world.data.ncon),
    }


def cmd_bench_physics(args: argparse.Namespace) -> dict:
    from interagent.bench import bench_physics

    return bench_physics(seconds=args.seconds)


def cmd_motions_build(args: argparse.Namespace) -> dict:
    from interagent.motion.dataset import build_dataset

    return build_dataset(args.out, n_clips=args.clips, seed=args.seed, workers=args.workers, progress=not args.json)


def cmd_motions_list(args: argparse.Namespace) -> dict:
    from interagent.motion.dataset import MotionLibrary

    lib = MotionLibrary.open(args.path) if args.path else MotionLibrary.open_default()
    return lib.summary()


def cmd_motions_show(args: argparse.Namespace) -> dict:
    from interagent.motion.dataset import MotionLibrary

    lib = MotionLibrary.open(args.path) if args.path else MotionLibrary.open_default()
    clip = lib.get(args.clip_id)
    return {"clip_id": clip.clip_id, "kind": clip.kind, "texts": clip.texts, "frames": clip.num_frames,
            "seconds": round(clip.seconds, 3), "params": clip.params}  # fmt: skip


def _bank(split: str, limit: int | None = None, path: str | None = None):
    from interagent.motion.dataset import MotionLibrary
    from interagent.tracking.reference import ReferenceBank

    lib = MotionLibrary.open(path) if path else MotionLibrary.open_default()
    ids = lib.clip_ids(split)
    if limit:
        ids = ids[:: max(1, len(ids) // limit)][:limit]
    return ReferenceBank.from_clips([lib.get(c) for c in ids]), lib.manifest["version"]


def cmd_track_train(args: argparse.Namespace) -> dict:
    import torch

    from interagent.tracking.env import EnvConfig
    from interagent.tracking.ppo import PPOConfig, Trainer

    torch.set_num_threads(args.threads)
    bank, version = _bank("train", args.clips, args.motions)
    cfg = PPOConfig(env=EnvConfig(num_envs=args.envs, threads=args.threads), total_env_steps=args.steps, seed=args.seed)
    trainer = Trainer(bank, cfg, args.run, data_version=version)
    if trainer.iteration:
        print(f"resuming {args.run} at iteration {trainer.iteration} ({trainer.env_steps} env steps)")
    last = trainer.run(log=(lambda *_: None) if args.json else print, stop_after_s=args.hours * 3600 if args.hours else None)
    return {"run": args.run, "iteration": trainer.iteration, "env_steps": trainer.env_steps, **{k: v for k, v in last.items() if k.startswith("charts/")}}


def load_tracker(path: str):
    """The tracking policy and its config from a checkpoint written by the trainer or `track export`."""
    from dataclasses import fields

    from interagent import checkpoint
    from interagent.tracking.env import EnvConfig
    from interagent.tracking.ppo import KIND, ActorCritic

    tensors, meta = checkpoint.load(path, KIND, hint="interagent track train")
    cfg = meta["config"]
    model = ActorCritic(hidden=tuple(cfg["hidden"]))
    state = {k[6:]: v.float() for k, v in tensors.items() if k.startswith("model.")}
    missing = model.load_state_dict(state, strict=False).missing_keys
    if [k for k in missing if not k.startswith("critic.")]:
        raise checkpoint.CheckpointError(f"checkpoint {path} lacks {missing[:3]}...")
    env_cfg = {f.name: cfg["env"][f.name] for f in fields(EnvConfig) if f.name in cfg["env"] and f.name != "reward"}
    return model.eval(), EnvConfig(**env_cfg), meta


def cmd_track_eval(args: argparse.Namespace) -> dict:
    import torch

    from interagent.tracking.evaluate import evaluate, success_by_kind

    torch.set_num_threads(args.threads)
    model, env_cfg, meta = load_tracker(args.checkpoint)
    out = {"checkpoint": args.checkpoint, "env_steps": meta.get("env_steps")}
    for split in ("train", "test"):
        bank, _ = _bank(split, args.clips, args.motions)
        res = evaluate(model, bank, env_cfg)
        out[f"success_rate_{split}"] = round(res["success_rate"], 4)
        out[f"mpjpe_mm_{split}"] = round(res["mpjpe_mm"], 1)
        out[f"clips_{split}"] = res["clips"]
        out[f"success_by_kind_{split}"] = success_by_kind(bank, res)
    out["mpjpe_mm"] = out["mpjpe_mm_test"]
    return out


def cmd_collect(args: argparse.Namespace) -> dict:
    from interagent import paths
    from interagent.tracking.collect import CollectConfig, collect

    cfg = CollectConfig(rollouts=args.rollouts, max_tries=args.max_tries, noise=args.noise, seed=args.seed)
    out = args.out or str(paths.data_dir() / "rollouts" / "v1")
    manifest = collect(args.checkpoint, out, cfg, motions=args.motions, workers=args.workers, limit=args.clips, progress=not args.json)
    return dict(manifest, path=out)


def cmd_bench_env(args: argparse.Namespace) -> dict:
    from interagent.bench import bench_env

    return bench_env(num_envs=args.envs, seconds=args.seconds)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="interagent", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    def add(parent, name: str, fn: Callable, help: str) -> argparse.ArgumentParser:
        sp = parent.add_parser(name, help=help, description=help)
        sp.add_argument("--json", action="store_true", help="print one JSON object as the last line")
        sp.set_defaults(fn=fn)
        return sp

    sp = add(sub, "world", cmd_world, "build the two-humanoid world and print its facts")
    sp.add_argument("--distance", type=float, default=1.0, help="pelvis-to-pelvis distance, metres")

    bench = sub.add_parser("bench", help="benchmarks that print figures").add_subparsers(dest="what", required=True)
    sp = add(bench, "physics", cmd_bench_physics, "raw mj_step throughput of the pair on this machine")
    sp.add_argument("--seconds", type=float, default=3.0, help="wall time per measurement")
    sp = add(bench, "env", cmd_bench_env, "tracking env throughput (physics, features, reward) against bare mj_step")
    sp.add_argument("--envs", type=int, default=128)
    sp.add_argument("--seconds", type=float, default=5.0)

    track = sub.add_parser("track", help="the interaction tracking policy").add_subparsers(dest="what", required=True)
    sp = add(track, "train", cmd_track_train, "train (or resume) the tracker with PPO")
    sp.add_argument("--run", default="runs/tracker", help="run folder; an existing one is resumed")
    sp.add_argument("--steps", type=int, default=40_000_000, help="total env steps")
    sp.add_argument("--hours", type=float, default=None, help="stop after this wall time (resumable)")
    sp.add_argument("--envs", type=int, default=128, help="simulated pairs")
    sp.add_argument("--clips", type=int, default=None, help="train on a subset of N clips")
    sp.add_argument("--threads", type=int, default=2)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--motions", default=None, help="motion library folder")
    sp = add(track, "eval", cmd_track_eval, "success rates and MPJPE on train and test clips")
    sp.add_argument("--checkpoint", default="checkpoints/tracker.safetensors")
    sp.add_argument("--clips", type=int, default=None, help="evaluate N clips per split (quick)")
    sp.add_argument("--threads", type=int, default=2)
    sp.add_argument("--motions", default=None, help="motion library folder")

    sp = add(sub, "collect", cmd_collect, "noisy tracker rollouts -> state-action dataset (resumable)")
    sp.add_argument("--checkpoint", default="checkpoints/tracker.safetensors")
    sp.add_argument("--out", default=None, help="output folder (default: data/rollouts/v1)")
    sp.add_argument("--rollouts", type=int, default=8, help="successful rollouts kept per clip")
    sp.add_argument("--max-tries", type=int, default=24, help="attempts per clip")
    sp.add_argument("--noise", type=float, default=0.01, help="action noise std, policy units")
    sp.add_argument("--clips", type=int, default=None, help="N clips per split (quick)")
    sp.add_argument("--workers", type=int, default=2)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--motions", default=None, help="motion library folder")

    motions = sub.add_parser("motions", help="the two-person motion library").add_subparsers(dest="what", required=True)
    sp = add(motions, "build", cmd_motions_build, "generate the procedural library with splits")
    sp.add_argument("--out", default=None, help="output folder (default: data/motions/<version>)")
    sp.add_argument("--clips", type=int, default=1200, help="number of clips")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--workers", type=int, default=2, help="processes")
    for name, fn, text in [("list", cmd_motions_list, "counts per kind and split"),
                           ("show", cmd_motions_show, "one clip's texts and parameters")]:  # fmt: skip
        sp = add(motions, name, fn, text)
        sp.add_argument("--path", default=None, help="library folder (default: the newest under data/motions)")
        if name == "show":
            sp.add_argument("clip_id")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        result = args.fn(args)
    except (CliError, FileNotFoundError, KeyError, ValueError) as err:
        msg = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"interagent: error: {msg}", file=sys.stderr)
        return 2
    _emit(args, result)
    return 0
