"""The `interagent` command. Each subcommand has --help; with --json it prints one JSON object
as its last line of output."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path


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

    return build_dataset(args.out, n_clips=args.clips, seed=args.seed, workers=args.workers, progress=not args.json,
                         **({"version": args.version} if args.version else {}))  # fmt: skip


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


def _bank(split: str, limit: int | None = None, path: str | None = None, kinds: list[str] | None = None):
    from interagent.motion.dataset import MotionLibrary
    from interagent.tracking.reference import ReferenceBank

    lib = MotionLibrary.open(path) if path else MotionLibrary.open_default()
    ids = lib.clip_ids(split)
    if kinds:
        by_kind = {k: lib.clip_ids(split, kind=k) for k in kinds}
        if unknown := [k for k, v in by_kind.items() if not v]:
            raise ValueError(f"no {split} clips of kind(s) {', '.join(unknown)} in the motion library")
        ids = [c for v in by_kind.values() for c in v]
    if limit and limit < len(ids):  # spread evenly over the split (and so over the kinds)
        import numpy as np

        ids = [ids[i] for i in np.unique(np.linspace(0, len(ids) - 1, limit).round().astype(int))]
    return ReferenceBank.from_clips([lib.get(c) for c in ids]), lib.manifest["version"]


def cmd_track_train(args: argparse.Namespace) -> dict:
    from dataclasses import replace

    import torch

    from interagent import checkpoint
    from interagent.tracking.env import EnvConfig
    from interagent.tracking.ppo import KIND, PPOConfig, Trainer, config_from_dict

    torch.set_num_threads(args.threads)
    bank, version = _bank("train", args.clips, args.motions, args.kinds)
    last = Path(args.run) / "last.safetensors"
    if last.is_file():  # resuming keeps the run's own settings; only the step budget is new
        _, meta = checkpoint.load(last, KIND)
        cfg = replace(config_from_dict(meta["config"]), total_env_steps=args.steps)
    else:
        cfg = PPOConfig(env=EnvConfig(num_envs=args.envs, threads=args.threads), total_env_steps=args.steps, seed=args.seed)
    if args.lr is not None or args.target_kl is not None:  # new settings, also for a resumed run
        cfg = replace(cfg, lr=args.lr if args.lr is not None else cfg.lr, target_kl=args.target_kl if args.target_kl is not None else cfg.target_kl)
    if args.curriculum_floor is not None:
        cfg = replace(cfg, env=replace(cfg.env, curriculum_floor=args.curriculum_floor))
    if args.snapshot_every is not None:
        cfg = replace(cfg, snapshot_every=args.snapshot_every)
    trainer = Trainer(bank, cfg, args.run, data_version=version)
    if args.lr is not None:
        trainer.set_lr(args.lr)
    if args.init and not trainer.iteration:
        trainer.warm_start(args.init, other_library=args.init_other_library)
        print(f"warm start from {args.init} ({trainer.env_steps} env steps of experience)")
    if trainer.iteration:
        print(f"resuming {args.run} at iteration {trainer.iteration} ({trainer.env_steps} env steps)")
    result = trainer.run(log=(lambda *_: None) if args.json else print, stop_after_s=args.hours * 3600 if args.hours else None)
    return {"run": args.run, "iteration": trainer.iteration, "env_steps": trainer.env_steps, **{k: v for k, v in result.items() if k.startswith("charts/")}}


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


def cmd_track_export(args: argparse.Namespace) -> dict:
    """Ship a run: the policy (actor, observation statistics, action spread) without the critic
    and optimiser, with the metadata of the run and, if given, measured quality. `--run` is a
    run folder (its last state) or one state file (a snapshot); with `--average`, the policy is
    the mean of its weights and those of the given snapshots of the same run (stochastic weight
    averaging, Izmailov et al. 2018)."""
    from interagent import checkpoint
    from interagent.tracking.ppo import KIND, POLICY_TENSORS, average_policies

    run = Path(args.run)
    source = run / "last.safetensors" if run.is_dir() else run
    tensors, meta = checkpoint.load(source, KIND, hint="interagent track train")
    keep = {k: v for k, v in tensors.items() if k.startswith(POLICY_TENSORS)}
    if args.average:
        keep = average_policies([keep, *(checkpoint.load(p, KIND)[0] for p in args.average)])
    quality = json.loads(Path(args.quality).read_text()) if args.quality else {}
    out_meta = {k: meta[k] for k in ("kind", "config", "data_version", "iteration", "env_steps", "lr", "warm_start_from") if k in meta}
    out_meta.update(clip_ids=meta["clip_ids"], quality=quality, source_run=str(args.run))
    if args.average:
        out_meta["averaged_with"] = [str(p) for p in args.average]
    checkpoint.save(args.out, keep, out_meta)
    return {"out": args.out, "bytes": Path(args.out).stat().st_size, "env_steps": meta["env_steps"], "iteration": meta["iteration"]}


def cmd_track_eval(args: argparse.Namespace) -> dict:
    import math

    import torch

    from interagent.tracking.evaluate import by_kind, evaluate

    torch.set_num_threads(args.threads)
    model, env_cfg, meta = load_tracker(args.checkpoint)
    out = {"checkpoint": args.checkpoint, "env_steps": meta.get("env_steps")}
    for split in args.splits:
        bank, _ = _bank(split, args.clips, args.motions, args.kinds)
        res = evaluate(model, bank, env_cfg)
        kinds = by_kind(bank, res)
        out[f"success_rate_{split}"] = round(res["success_rate"], 4)
        out[f"mpjpe_mm_{split}"] = None if math.isnan(res["mpjpe_mm"]) else round(res["mpjpe_mm"], 1)  # null: no success
        out[f"clips_{split}"] = res["clips"]
        out[f"success_by_kind_{split}"] = kinds["success"]
        out[f"tracked_by_kind_{split}"] = kinds["tracked"]
    if "test" in args.splits:
        out["mpjpe_mm"] = out["mpjpe_mm_test"]
    return out


def cmd_collect(args: argparse.Namespace) -> dict:
    from interagent import paths
    from interagent.tracking.collect import CollectConfig, collect

    cfg = CollectConfig(rollouts=args.rollouts, max_tries=args.max_tries, noise=tuple(args.noise), noise_rho=args.noise_rho,
                        hold_until_s=args.hold_until, clips_per_shard=args.clips_per_shard, envs=args.envs, seed=args.seed,
                        driver=args.driver or "", drive_s=tuple(args.drive_s), push_share=args.push_share, push_mps=tuple(args.push_mps))  # fmt: skip
    if args.driver and not Path(args.driver).is_file():
        raise CliError(f"no Inter-DiT checkpoint {args.driver} to drive the closed-loop data")
    out = args.out or str(paths.rollouts_dir())
    manifest = collect(args.checkpoint, out, cfg, splits=tuple(args.splits), motions=args.motions, workers=args.workers, limit=args.clips,
                       progress=not args.json)  # fmt: skip
    return dict(manifest, path=out)


def _dit_checkpoint(args) -> str:
    from interagent import paths

    return args.checkpoint or str(paths.checkpoint_dir() / f"inter_dit_{args.variant}.safetensors")


def cmd_dit_train(args: argparse.Namespace) -> dict:
    from dataclasses import replace

    import torch

    from interagent import paths
    from interagent.model.config import named_config
    from interagent.model.data import Rollouts, WindowSampler
    from interagent.model.text import make_text_encoder
    from interagent.model.train import InterDiTTrainer, TrainConfig, init_distributed

    init_distributed()
    torch.set_num_threads(args.threads)
    folders = args.rollouts or [str(paths.rollouts_dir())]
    data = Rollouts.load_many(folders, split="train")
    model_cfg = named_config(args.variant if "-" in args.variant or args.base == "cpu" else f"{args.base}-{args.variant}")
    if args.action:
        model_cfg = replace(model_cfg, action=args.action)
    run = Path(args.run or f"runs/dit_{args.variant}")
    resuming = (run / "last.safetensors").is_file()
    source = run / "last.safetensors" if resuming else args.init
    saved_train = {}
    if source:  # resuming keeps the run's own model config; a warm start takes its checkpoint's
        from interagent import checkpoint
        from interagent.model.train import KIND, saved_config

        meta = checkpoint.load(source, KIND, hint="interagent dit train")[1]
        model_cfg = saved_config(meta)
        saved_train = meta.get("train_config", {}) if resuming else {}
    own = {k: getattr(args, k) if getattr(args, k) is not None else saved_train.get(k, default) for k, default in (("lr", 1e-4), ("warmup", 500), ("init", ""), ("hold_weight", 1.0))}
    encoder = make_text_encoder(model_cfg.text_encoder, cache_path=paths.data_dir() / f"text_cache_{model_cfg.text_encoder}.safetensors")
    texts = data.texts
    table = dict(zip(texts, encoder.encode(texts)))
    model_cfg = replace(model_cfg, text_dim=encoder.dim)
    sampler = WindowSampler(data, model_cfg, table, hold_weight=own["hold_weight"])
    cfg = TrainConfig(model=args.variant, batch=args.batch, iterations=args.iterations, seed=args.seed,
                      history_noise=args.history_noise, snapshot_every=args.snapshot_every, action_weight=args.action_weight,
                      lr=own["lr"], warmup=own["warmup"], init=str(own["init"]), hold_weight=own["hold_weight"])
    shown = [paths.shown(f) for f in folders]
    data_info = {"rollouts": shown[0] if len(shown) == 1 else shown, "rollouts_count": len(data.meta), "hold_share": round(sampler.hold_share(), 3),
                 "collection": collection_info(folders[0]) if len(folders) == 1 else [collection_info(f) for f in folders]}  # fmt: skip
    trainer = InterDiTTrainer(sampler, cfg, run, data_info=data_info, model_cfg=model_cfg)
    last = trainer.run(log=(lambda *_: None) if args.json else print, stop_after_s=args.hours * 3600 if args.hours else None, until=args.until)
    return {"variant": args.variant, "step": trainer.step, **{k: v for k, v in last.items() if k.startswith("loss")}}


def collection_info(folder: str | Path) -> dict | None:
    """What made a rollout folder (from its manifest): tracker hash, collection config, counts."""
    path = Path(folder) / "manifest.json"
    if not path.is_file():
        return None
    m = json.loads(path.read_text())
    return {k: m.get(k) for k in ("tracker_hash", "config", "motions", "rollouts", "frames")}


def cmd_dit_export(args: argparse.Namespace) -> dict:
    """Ship a run: model weights (half precision with --half) and normalisers, no optimiser."""
    import torch

    from interagent import checkpoint
    from interagent.model.train import KIND

    source = Path(args.run) if Path(args.run).is_file() else Path(args.run) / "last.safetensors"
    tensors, meta = checkpoint.load(source, KIND, hint="interagent dit train")
    prefix = "ema." if args.weights == "ema" else "model."
    if not any(k.startswith(prefix) for k in tensors):
        raise CliError(f"{source} holds no {args.weights} weights (a run trained with ema 0); use --weights raw")
    weights = {"model." + k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
    norms = {k: v for k, v in tensors.items() if k.startswith("norm.")}
    keep = {k: (v.half() if args.half and k.startswith("model.") and v.is_floating_point() else v) for k, v in (weights | norms).items()}
    quality = json.loads(Path(args.quality).read_text()) if args.quality else {}
    data = meta.get("data") or {}
    if data.get("rollouts") and "collection" not in data:  # runs started before the data info held it
        meta = dict(meta, data=dict(data, collection=collection_info(data["rollouts"])))
    sampling = {"guidance": args.guidance, "guidance_rescale": args.rescale, "guidance_interval": args.guidance_interval}  # the defaults the shipped model samples with
    meta = dict(meta, model_config=dict(meta["model_config"], **{k: v for k, v in sampling.items() if v is not None}))
    checkpoint.save(args.out, keep, dict({k: v for k, v in meta.items() if k != "history_tail"}, quality=quality, source_run=str(args.run), weights=args.weights))
    return {"out": args.out, "bytes": Path(args.out).stat().st_size, "step": meta["step"], "dtype": str(torch.float16 if args.half else torch.float32)}


def _controller(args, pairs: int | None = None):
    """The checkpoint's closed loop with the sampling flags: a `Controller`, or a
    `BatchedController` of `pairs` pairs."""
    from interagent.batched_control import BatchedController
    from interagent.control import Controller
    from interagent.model.text import make_text_encoder
    from interagent.model.train import load_inter_dit

    try:
        model, norms, meta = load_inter_dit(_dit_checkpoint(args))
    except FileNotFoundError as err:
        raise FileNotFoundError(f"{err} --variant {args.variant}") from err
    encoder = make_text_encoder(model.cfg.text_encoder)
    sampling = dict(steps=args.steps, guidance=args.guidance, execute=args.execute, rescale=args.rescale, guidance_interval=args.guidance_interval)
    if pairs is not None:
        return BatchedController(model, norms, encoder, pairs=pairs, threads=args.threads, **sampling), meta
    return Controller(model, norms, encoder, seed=args.seed, **sampling), meta


def cmd_evaluator_train(args: argparse.Namespace) -> dict:
    """Train the text-motion evaluator (evaluation/evaluator.py) and write it with its quality."""
    import torch

    from interagent.evaluation.evaluator import fit, save_evaluator
    from interagent.motion.dataset import MotionLibrary

    torch.set_num_threads(args.threads)
    rollouts = None if args.rollouts == "none" else args.rollouts
    model, meta = fit(MotionLibrary.open_default(), rollouts, steps=args.steps, batch=args.batch, seed=args.seed, log=(lambda *_: None) if args.json else print)
    save_evaluator(args.out, model, meta)
    return {"out": args.out, **meta["quality"], "best_val_top3": max(h.get("r_precision", [0, 0, 0])[2] for h in meta["val_history"])}


def cmd_eval(args: argparse.Namespace) -> dict:
    """One of the evaluation tables: results/<table>.md and .csv (and plots), printed."""
    import torch

    from interagent.evaluation.tables import TableOptions, run_table

    torch.set_num_threads(args.threads)
    opts = TableOptions(evaluator=args.evaluator, rollouts=args.rollouts, variants=tuple(args.variants or ()), limit=args.limit,
                        pairs=args.pairs, mm_texts=args.mm_texts, mm_repeats=args.mm_repeats, batch=args.batch, seconds=args.seconds,
                        out=args.out, progress=not args.json)  # fmt: skip
    res = run_table(args.table, opts)
    return dict(res, _text=res.pop("markdown"))


def cmd_generate(args: argparse.Namespace) -> dict:
    import torch

    from interagent.control import run_episode

    torch.set_num_threads(args.threads)
    if not isinstance(args.prompt, str) or not args.prompt.strip():
        raise CliError("--prompt must be a non-empty text")
    controller, meta = _controller(args)
    if args.pin is not None:
        if not args.clip:
            raise CliError("--pin needs --clip ID (a motion library clip)")
        from interagent.motion.dataset import MotionLibrary

        controller.pin(args.pin, MotionLibrary.open_default().get(args.clip))
    if args.pin is None:
        controller.reset(start_gap=args.start_gap)
    result = run_episode(controller, args.prompt, args.seconds)
    controller.episode.meta.update(prompt=args.prompt, variant=args.variant, checkpoint=_dit_checkpoint(args), pin=args.pin, clip=args.clip)
    if args.out:
        controller.episode.save(args.out)
    return dict(result, out=args.out, variant=args.variant)


def cmd_dit_eval(args: argparse.Namespace) -> dict:
    """Episodes from the standing start for each held-out (or training) text: acted out and
    standing (the kind's interaction test passes and nobody falls), overall and per kind, the
    fall rate, physical metrics and how much the pair moves against the library's clips."""
    import torch

    from interagent.evaluation.closed_loop import eval_texts, run_episodes
    from interagent.motion.dataset import MotionLibrary

    torch.set_num_threads(args.threads)
    lib = MotionLibrary.open_default()
    try:
        texts = eval_texts(args.texts, args.kinds, args.limit, lib)
    except ValueError as err:
        raise CliError(str(err)) from None
    try:
        start_gap = args.start_gap if args.start_gap == "data" else float(args.start_gap)
    except ValueError:
        raise CliError(f"--start-gap must be a number of metres or 'data', got {args.start_gap!r}") from None
    controller, meta = _controller(args, pairs=min(args.pairs, len(texts)))
    res = run_episodes(controller, texts, args.seconds, start_gap, lib, seed=args.seed, progress=not args.json)
    return {"variant": args.variant, "step": meta.get("step"), "texts": args.texts, "seconds": args.seconds, "guidance": controller.guidance,
            "rescale": controller.rescale, "guidance_interval": list(controller.guidance_interval), "start_gap": start_gap, **res}  # fmt: skip


def cmd_dit_probe(args: argparse.Namespace) -> dict:
    """Teacher-forced action error on recorded rollouts of the test clips (offline, a minute):
    how much better than holding the pose the model's first action is."""
    import numpy as np
    import torch

    from interagent import paths
    from interagent.control import teacher_forced_error
    from interagent.model.data import Rollouts

    torch.set_num_threads(args.threads)
    data = Rollouts.load(args.rollouts or str(paths.rollouts_dir()), split=args.split)
    picks = np.linspace(0, len(data.meta) - 1, min(args.count, len(data.meta))).round().astype(int).tolist()
    controller, meta = _controller(args)
    return {"variant": args.variant, "checkpoint": _dit_checkpoint(args), "step": meta.get("step"), "split": args.split,
            "rollouts": len(picks), **teacher_forced_error(controller, data, picks, every=args.every, texts=args.texts)}  # fmt: skip


def cmd_bench_control(args: argparse.Namespace) -> dict:
    """Closed-loop real-time factor and ms per denoising step on each inference path, and the
    batched loop's throughput; without the checkpoint (or with --width), an untrained model of
    the variant's size (or of that width)."""
    from dataclasses import replace

    import numpy as np
    import torch

    from interagent.batched_control import BatchedController
    from interagent.bench import bench_control
    from interagent.control import Controller
    from interagent.features import Normalizer
    from interagent.model.config import named_config
    from interagent.model.inter_dit import InterDiT
    from interagent.model.text import make_text_encoder
    from interagent.model.train import load_inter_dit
    from interagent.sim import constants as C

    torch.set_num_threads(args.threads)
    trained = args.width is None
    try:
        if not trained:
            raise FileNotFoundError
        model, norms, _ = load_inter_dit(_dit_checkpoint(args))
    except FileNotFoundError:
        cfg = named_config(args.variant)
        cfg = replace(cfg, width=args.width, heads=max(4, args.width // 32)) if args.width else cfg
        torch.manual_seed(0)
        model = InterDiT(cfg).eval()
        dims = {"p": C.PROPRIO_DIM, "e": cfg.extero_dim, "a": C.ACTION_DIM}
        norms = {k: Normalizer(np.zeros(d, np.float32), np.ones(d, np.float32)) for k, d in dims.items()}
        trained = False
    encoder = make_text_encoder(model.cfg.text_encoder)
    sampling = dict(steps=args.steps, guidance=args.guidance, execute=args.execute, rescale=args.rescale, guidance_interval=args.guidance_interval)
    paths = ("reference", "fast") + (("compiled",) if args.compile else ())
    res = bench_control(lambda p: Controller(model, norms, encoder, seed=args.seed, path=p, **sampling),
                        lambda n: BatchedController(model, norms, encoder, pairs=n, threads=args.threads, **sampling),
                        paths, args.seconds, args.rounds, args.pairs)  # fmt: skip
    return dict(res, trained_checkpoint=trained, parameters=sum(p.numel() for p in model.parameters()), threads=args.threads)


def cmd_bench_attention(args: argparse.Namespace) -> dict:
    import torch

    from interagent.bench import bench_attention

    torch.set_num_threads(args.threads)
    return bench_attention(args.base, args.repeats, args.ratio)


def cmd_bench_studio(args: argparse.Namespace) -> dict:
    from ui.bench import bench_studio

    return bench_studio(args.variant, args.seconds, compare=args.compare, threads=args.threads)


def cmd_bench_env(args: argparse.Namespace) -> dict:
    from interagent.bench import bench_env

    return bench_env(num_envs=args.envs, seconds=args.seconds, compile=not args.eager)


def _control_args(sp) -> None:
    sp.add_argument("--variant", default="sig3", help="which shipped Inter-DiT (checkpoints/inter_dit_<variant>)")
    sp.add_argument("--checkpoint", default=None, help="an Inter-DiT checkpoint file instead")
    sp.add_argument("--steps", type=int, default=None, help="DDIM steps (default: the model's)")
    sp.add_argument("--guidance", type=float, default=None, help="classifier-free guidance scale (default: the model's own: 9 for the main model, 7 for the other shipped ones, else 3.5)")
    sp.add_argument("--rescale", type=float, default=None, help="guidance rescale phi in [0, 1] (default: the model's own, else 0)")
    sp.add_argument("--guidance-interval", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                    help="guide only the sampling steps of noise level t/T in [LO, HI] (default: the model's own, else 0 1: every step)")
    sp.add_argument("--execute", type=int, default=2, help="predicted actions executed per sampling (1..m; the studio uses 2)")
    sp.add_argument("--threads", type=int, default=2)
    sp.add_argument("--seed", type=int, default=0)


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
    sp.add_argument("--eager", action="store_true", help="run the env's tensor work op by op, without torch.compile")

    track = sub.add_parser("track", help="the interaction tracking policy").add_subparsers(dest="what", required=True)
    sp = add(track, "train", cmd_track_train, "train (or resume) the tracker with PPO")
    sp.add_argument("--run", default="runs/tracker", help="run folder; an existing one is resumed")
    sp.add_argument("--init", default=None, help="start a new run from a shipped policy, e.g. checkpoints/tracker.safetensors")
    sp.add_argument("--init-other-library", action="store_true", help="let --init take a policy of another motion library version")
    sp.add_argument("--steps", type=int, default=40_000_000, help="total env steps")
    sp.add_argument("--hours", type=float, default=None, help="stop after this wall time (resumable)")
    sp.add_argument("--envs", type=int, default=128, help="simulated pairs")
    sp.add_argument("--clips", type=int, default=None, help="train on a subset of N clips")
    sp.add_argument("--kinds", nargs="+", default=None, metavar="KIND",
                    help="train on these interaction kinds only (e.g. a warm-started run on the kinds that still fail)")
    sp.add_argument("--threads", type=int, default=2)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--motions", default=None, help="motion library folder")
    sp.add_argument("--lr", type=float, default=None, help="learning rate (also replaces a resumed run's)")
    sp.add_argument("--target-kl", type=float, default=None, help="adaptive learning rate around this KL per minibatch")
    sp.add_argument("--snapshot-every", type=int, default=None, metavar="N",
                    help="also keep the full state every N iterations under RUN/snapshots/ (to choose among or average)")
    sp.add_argument("--curriculum-floor", type=float, default=None, metavar="W",
                    help="sampling weight every clip keeps next to its failure rate (default 0.1; lower samples the failing clips more; also for a resumed run)")
    sp = add(track, "export", cmd_track_export, "write a run's policy (no critic, no optimiser) for shipping")
    sp.add_argument("--run", default="runs/tracker", help="run folder (its last state) or a snapshot file of one")
    sp.add_argument("--out", default="checkpoints/tracker.safetensors")
    sp.add_argument("--quality", default=None, help="a JSON file of measured figures (track eval --json) to store")
    sp.add_argument("--average", nargs="+", default=None, metavar="SNAPSHOT",
                    help="average the policy's weights with these snapshots of the same run (track train --snapshot-every)")
    sp = add(track, "eval", cmd_track_eval, "success rates and MPJPE on train and test clips")
    sp.add_argument("--checkpoint", default="checkpoints/tracker.safetensors")
    sp.add_argument("--clips", type=int, default=None, help="evaluate N clips per split (quick)")
    sp.add_argument("--splits", nargs="+", default=["train", "test"], choices=["train", "val", "test"],
                    help="splits to evaluate (val: to choose among a run's snapshots without looking at test)")
    sp.add_argument("--kinds", nargs="+", default=None, metavar="KIND", help="evaluate these interaction kinds only")
    sp.add_argument("--threads", type=int, default=2)
    sp.add_argument("--motions", default=None, help="motion library folder")

    sp = add(bench, "attention", cmd_bench_attention, "denoising step with sparse SIG against dense FIG attention, same width")
    sp.add_argument("--base", default="cpu", help="cpu or paper")
    sp.add_argument("--ratio", type=float, default=0.5, help="SIG sparsity ratio")
    sp.add_argument("--repeats", type=int, default=30)
    sp.add_argument("--threads", type=int, default=1)

    sp = add(bench, "studio", cmd_bench_studio, "frames per second delivered to one client and the server's CPU share, live")
    sp.add_argument("--variant", default="sig3")
    sp.add_argument("--compare", default=None, help="a second variant side by side")
    sp.add_argument("--seconds", type=float, default=10.0)
    sp.add_argument("--threads", type=int, default=2)

    sp = add(bench, "control", cmd_bench_control, "closed-loop real-time factor and ms per denoising step of each inference path, and the batched loop")
    _control_args(sp)
    sp.add_argument("--seconds", type=float, default=10.0, help="simulated seconds of each path (and of the batch)")
    sp.add_argument("--rounds", type=int, default=4, help="interleaved slices of the paths")
    sp.add_argument("--pairs", type=int, default=0, help="also run N pairs in one batched closed loop")
    sp.add_argument("--compile", action="store_true", help="also the compiled path (torch.compile; a minute to compile the first time)")
    sp.add_argument("--width", type=int, default=None, help="an untrained model of this width instead of the checkpoint")

    dit = sub.add_parser("dit", help="the Inter-DiT diffusion policy").add_subparsers(dest="what", required=True)
    sp = add(dit, "train", cmd_dit_train, "train (or resume) an Inter-DiT variant on the collected rollouts")
    sp.add_argument("--variant", default="sig3", help="sig3, fig3, fig2, fig1, rs3, ... (see model/config.py)")
    sp.add_argument("--base", default="cpu", help="cpu or paper (GPU) size")
    sp.add_argument("--rollouts", nargs="+", default=None, help="rollout folders, pooled (default: data/rollouts/v2)")
    sp.add_argument("--run", default=None, help="run folder (default: runs/dit_<variant>); an existing one is resumed")
    sp.add_argument("--hold-weight", type=float, default=None,
                    help="weight of the anchor frames after a clip's end (the pair standing) against the clip's (default 1: all alike; a resumed run keeps its own)")
    sp.add_argument("--iterations", type=int, default=20_000)
    sp.add_argument("--batch", type=int, default=64)
    sp.add_argument("--hours", type=float, default=None, help="stop after this wall time (resumable)")
    sp.add_argument("--until", type=int, default=None, help="stop at this step of the schedule (resumable)")
    sp.add_argument("--history-noise", type=float, default=0.0, help="largest std of noise on the history, normalised units")
    sp.add_argument("--snapshot-every", type=int, default=0, help="keep step_<N> copies of the run every N steps")
    sp.add_argument("--action-weight", type=float, default=1.0, help="weight of the action loss against the states'")
    sp.add_argument("--init", default=None, help="start a new run from a trained Inter-DiT (its weights and normalisers), e.g. checkpoints/inter_dit_sig3.safetensors")
    sp.add_argument("--lr", type=float, default=None, help="peak learning rate (default 1e-4; a resumed run keeps its own)")
    sp.add_argument("--warmup", type=int, default=None, help="warm-up steps (default 500; a resumed run keeps its own)")
    sp.add_argument("--action", choices=("residual", "absolute"), default=None,
                    help="PD targets minus the current angles (the default) or absolute PD targets (the paper); a resumed run keeps its own")
    sp.add_argument("--threads", type=int, default=2)
    sp.add_argument("--seed", type=int, default=0)

    sp = add(dit, "eval", cmd_dit_eval, "acted out and standing, fall rate and physical metrics over held-out texts, 10-second episodes")
    _control_args(sp)
    sp.add_argument("--start-gap", default="1.0", help="metres between the pelvises at the start of every episode (1.0: the shipped figures), "
                    "or 'data': each kind where its training clips start (median)")
    sp.add_argument("--texts", choices=("held_out", "train", "val"), default="held_out",
                    help="held-out paraphrases, training phrasings, or the first text of each val clip (choose models on these)")
    sp.add_argument("--kinds", nargs="+", default=None, help="the texts of some interaction kinds only, e.g. approach kick")
    sp.add_argument("--limit", type=int, default=None, help="N texts, spread over the kinds (quick)")
    sp.add_argument("--seconds", type=float, default=10.0)
    sp.add_argument("--pairs", type=int, default=32, help="episodes run together in one batched closed loop")

    sp = add(dit, "probe", cmd_dit_probe, "teacher-forced action error on recorded rollouts (offline, quick)")
    _control_args(sp)
    sp.add_argument("--rollouts", default=None, help="rollout folder (default: data/rollouts/v2)")
    sp.add_argument("--split", choices=("test", "val", "train"), default="test")
    sp.add_argument("--count", type=int, default=40, help="rollouts, spread over the folder")
    sp.add_argument("--every", type=int, default=6, help="probe every N-th frame of a rollout")
    sp.add_argument("--texts", choices=("own", "empty", "other"), default="own",
                    help="the rollout's own text, none (the unconditional model) or another kind's: does the model read the text?")

    sp = add(dit, "export", cmd_dit_export, "write a run's model for shipping (checkpoints/inter_dit_<variant>)")
    sp.add_argument("--run", required=True, help="run folder (its last.safetensors) or one of its checkpoint files")
    sp.add_argument("--out", required=True)
    sp.add_argument("--half", action="store_true", help="store the weights in float16")
    sp.add_argument("--weights", choices=("ema", "raw"), default="ema", help="the weights' moving average (default) or the last weights")
    sp.add_argument("--quality", default=None, help="a JSON file of measured figures to store")
    sp.add_argument("--guidance", type=float, default=None, help="the guidance scale the shipped model samples with by default (else the run's)")
    sp.add_argument("--rescale", type=float, default=None, help="the guidance rescale phi it samples with by default (else the run's, 0)")
    sp.add_argument("--guidance-interval", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                    help="the noise levels t/T of the sampling steps it guides by default (else the run's, 0 1)")

    sp = add(sub, "eval", cmd_eval, "an evaluation table laid out like the paper's: results/<table>.md and .csv")
    sp.add_argument("--table", required=True, choices=("main", "physics", "evaluator", "interactions", "reactive"))
    sp.add_argument("--variants", nargs="+", default=None, help="Inter-DiT variants or checkpoint files (default: every shipped checkpoints/inter_dit_*)")
    sp.add_argument("--evaluator", default="checkpoints/text_motion_evaluator.safetensors")
    sp.add_argument("--rollouts", default="data/rollouts/phys_gt", help="the tracker's rollouts of the clips (Phys-GT)")
    sp.add_argument("--limit", type=int, default=None, help="N test clips spread over the kinds (quick; R-precision needs 96)")
    sp.add_argument("--pairs", type=int, default=32, help="episodes run together in one batched closed loop")
    sp.add_argument("--mm-texts", type=int, default=17, help="texts for multimodality (one per kind)")
    sp.add_argument("--mm-repeats", type=int, default=3, help="episodes per multimodality text")
    sp.add_argument("--batch", type=int, default=96, help="R-precision: one matching text among this many (InterGen: 96)")
    sp.add_argument("--seconds", type=float, default=10.0, help="length of a generated episode")
    sp.add_argument("--out", default="results")
    sp.add_argument("--threads", type=int, default=2)

    evaluator = sub.add_parser("evaluator", help="the text-motion evaluator").add_subparsers(dest="what", required=True)
    sp = add(evaluator, "train", cmd_evaluator_train, "train the text-motion evaluator on the library's clips and the tracker's rollouts")
    sp.add_argument("--rollouts", default="data/rollouts/phys_gt", help="the tracker's rollouts of the clips, or 'none'")
    sp.add_argument("--out", default="checkpoints/text_motion_evaluator.safetensors")
    sp.add_argument("--steps", type=int, default=3000)
    sp.add_argument("--batch", type=int, default=128)
    sp.add_argument("--threads", type=int, default=2)
    sp.add_argument("--seed", type=int, default=0)

    sp = add(sub, "generate", cmd_generate, "drive both humanoids from a prompt and write the episode")
    sp.add_argument("--prompt", required=True)
    sp.add_argument("--seconds", type=float, default=10.0)
    sp.add_argument("--start-gap", type=float, default=1.0, help="metres between the pelvises at the start (an approach walk's clips start 2.5-3.2 m apart)")
    _control_args(sp)
    sp.add_argument("--pin", type=int, choices=(0, 1), default=None, help="replay this agent (reactive mode)")
    sp.add_argument("--clip", default=None, help="library clip the pinned agent replays")
    sp.add_argument("--out", default=None, help="episode file (.npz)")

    sp = add(sub, "collect", cmd_collect, "noisy tracker rollouts -> state-action dataset (resumable)")
    from interagent.tracking.collect import CollectConfig

    dc = CollectConfig()
    sp.add_argument("--checkpoint", default="checkpoints/tracker_rollouts_v2.safetensors",
                    help="tracker (default: the one that collected data/rollouts/v2, what the shipped Inter-DiT models learnt from)")
    sp.add_argument("--out", default=None, help="output folder (default: data/rollouts/v2)")
    sp.add_argument("--rollouts", type=int, default=dc.rollouts, help="successful rollouts kept per clip")
    sp.add_argument("--max-tries", type=int, default=dc.max_tries, help="attempts per clip")
    sp.add_argument("--noise", type=float, nargs="+", default=list(dc.noise),
                    help="action noise std, policy units; several are used in turn by a clip's attempts (the paper: 0.01)")
    sp.add_argument("--noise-rho", type=float, default=dc.noise_rho, help="step-to-step correlation of the noise (the paper: 0, white)")
    sp.add_argument("--hold-until", type=float, default=dc.hold_until_s,
                    help="rollouts go on, the reference holding its last frame, until they last this many seconds (the paper: 0)")
    sp.add_argument("--clips", type=int, default=None, help="N clips per split (quick)")
    sp.add_argument("--clips-per-shard", type=int, default=dc.clips_per_shard, help="clips per shard file (one worker's job)")
    sp.add_argument("--envs", type=int, default=dc.envs, help="simulated pairs stepped together in a worker")
    sp.add_argument("--workers", type=int, default=2)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--motions", default=None, help="motion library folder")
    sp.add_argument("--splits", nargs="+", choices=("train", "val", "test"), default=["train", "val", "test"], help="the library splits to roll out")
    sp.add_argument("--driver", default=None, help="an Inter-DiT checkpoint that drives in turns with the tracker (closed-loop data, DAgger)")
    sp.add_argument("--drive-s", type=float, nargs=2, default=list(dc.drive_s), metavar=("MIN", "MAX"), help="seconds of each driving turn")
    sp.add_argument("--push-share", type=float, default=dc.push_share, help="share of rollouts in which one agent is shoved once, 1-6 s in (perturbed data)")
    sp.add_argument("--push-mps", type=float, nargs=2, default=list(dc.push_mps), metavar=("MIN", "MAX"), help="speed range of a shove, m/s")

    motions = sub.add_parser("motions", help="the two-person motion library").add_subparsers(dest="what", required=True)
    sp = add(motions, "build", cmd_motions_build, "generate the procedural library with splits")
    sp.add_argument("--out", default=None, help="output folder (default: data/motions/<version>)")
    sp.add_argument("--clips", type=int, default=1200, help="number of clips")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--workers", type=int, default=2, help="processes")
    sp.add_argument("--version", type=int, default=None,
                    help="generator version (default: the newest; 1 is the library the shipped Inter-DiT rollouts came from)")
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
    _emit(args, result, result.pop("_text", None) if isinstance(result, dict) else None)
    return 0
