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
