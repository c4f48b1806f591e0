"""The `interagent dit` group (the Inter-DiT diffusion policy) and `interagent generate`."""

from __future__ import annotations

import argparse

from interagent.cli import flags
from interagent.cli.common import (
    CliError,
    add_command,
    build_controller,
    control_args,
    dit_checkpoint,
    onset,
    quiet_log,
    stop_after_s,
)
from interagent.rules import REST_GAP


def cmd_dit_train(args: argparse.Namespace) -> dict:
    import torch

    from interagent.model.train import init_distributed, training_run

    init_distributed()
    torch.set_num_threads(args.threads)
    trainer = training_run(args.variant, args.base, args.rollouts, args.run, action=args.action, lr=args.lr, warmup=args.warmup, init=args.init,
                           hold_weight=args.hold_weight, start_weight=args.start_weight, roles=args.roles, batch=args.batch, iterations=args.iterations, seed=args.seed,
                           history_noise=args.history_noise, text_noise=args.text_noise, phrasings=args.phrasings, train_only=args.train_only, snapshot_every=args.snapshot_every, action_weight=args.action_weight)  # fmt: skip
    last = trainer.run(log=quiet_log(args), stop_after_s=stop_after_s(args), until=args.until, progress=not args.json)
    return {"variant": trainer.cfg.model, "step": trainer.step, **{k: v for k, v in last.items() if k.startswith("loss")}}


def cmd_dit_export(args: argparse.Namespace) -> dict:
    """Ship a run: model weights (half precision with --half) and normalisers, no optimiser."""
    from interagent.model.checkpoint import export_inter_dit

    return export_inter_dit(args.run, args.out, half=args.half, weights=args.weights, quality=args.quality, guidance=args.guidance,
                            rescale=args.rescale, guidance_interval=args.guidance_interval, steps=args.steps, last_level=args.last_level,
                            follow_share=args.follow_share, average=args.average, average_share=args.average_share,
                            onset=onset(args), lead_in=args.lead_in)  # fmt: skip


def cmd_dit_eval(args: argparse.Namespace) -> dict:
    """Episodes from the standing start for each held-out (or training) text: acted out and
    standing (the kind's interaction test passes and nobody falls), overall and per kind, the
    fall rate, physical metrics and how much the pair moves against the library's clips."""
    if args.catches and not args.guard:
        raise ValueError("--catches saves where the balance guard took an agent: it needs --guard")
    res = _eval_seeds(args) if args.seeds else _eval_one_seed(args, args.seed, progress=not args.json)
    if args.catches:
        from interagent.guard import save_takes

        res["catches"] = save_takes(args.catches, res["episodes_detail"])
    return {"variant": None if args.checkpoint else args.variant, "checkpoint": dit_checkpoint(args), **res}


def _eval_one_seed(args: argparse.Namespace, seed: int, progress: bool = False) -> dict:
    """`dit eval` with one sampling seed (also a worker process's job for --seeds)."""
    import torch

    from interagent.evaluation.closed_loop import evaluate_closed_loop

    torch.set_num_threads(args.threads)
    return evaluate_closed_loop(lambda pairs: build_controller(args, pairs=pairs), args.texts, args.kinds, args.limit, args.seconds, args.start_gap,
                                args.pairs, seed=seed, progress=progress, push_mps=args.push, push_at_s=args.push_at, keep_qpos=bool(args.catches))  # fmt: skip


def _eval_seeds(args: argparse.Namespace) -> dict:
    """The same episodes with every seed of --seeds, --workers processes at a time (each with
    --threads threads): the seeds pooled (`closed_loop.pooled_seeds`)."""
    import multiprocessing
    from functools import partial

    from interagent.evaluation.closed_loop import pooled_seeds

    seeds = list(dict.fromkeys(args.seeds))
    if args.workers > 1 and len(seeds) > 1:
        with multiprocessing.get_context("spawn").Pool(min(args.workers, len(seeds))) as pool:  # spawned: no torch threads forked
            results = pool.map(partial(_eval_one_seed, args), seeds)
    else:
        results = [_eval_one_seed(args, s) for s in seeds]
    return pooled_seeds(results, seeds)


def cmd_dit_probe(args: argparse.Namespace) -> dict:
    """Teacher-forced action error on recorded rollouts of the test clips (offline, a minute):
    how much better than holding the pose the model's first action is; and how loud the text
    is in the model's condition (`InterDiT.text_share`, one text per kind of the rollouts); and
    how much its IG attention selects on those states (`sig_attention.Selectivity`)."""
    import torch

    from interagent import paths
    from interagent.control import teacher_forced_error
    from interagent.model.data import Rollouts
    from interagent.model.graph_attention import GraphAttention
    from interagent.model.sig_attention import Selectivity, SparseIGAttention

    torch.set_num_threads(args.threads)
    data = Rollouts.load(args.rollouts or str(paths.rollouts_dir()), split=args.split)
    picks = data.spread(args.count)
    controller = build_controller(args)
    kinds = {m["kind"]: m["texts"][0] for m in data.meta}  # one text per kind
    share = controller.model.text_share(controller.text_encoder.encode(list(kinds.values())))
    cfg = controller.cfg
    ig = [m for m in controller.model.modules() if isinstance(m, (SparseIGAttention, GraphAttention))]
    with Selectivity(ig, cfg.sparsity if cfg.extero == "sig" else 0.5) as sel:
        tf = teacher_forced_error(controller, data, picks, every=args.every, texts=args.texts)
    return {"variant": args.variant, "checkpoint": dit_checkpoint(args), "step": controller.checkpoint_meta.get("step"), "split": args.split,
            "rollouts": len(picks), "text_share": round(share, 4), **tf, "ig_selectivity": sel.figures() if ig else None}  # fmt: skip


def cmd_dit_attention(args: argparse.Namespace) -> dict:
    """Where the IG attention goes in closed-loop episodes (the studio's body-part plot as
    figures): per kind, the share of the kept weight on the partner's torso, arms and legs."""
    import torch

    from interagent.evaluation.attention import attention_by_kind
    from interagent.evaluation.closed_loop import eval_texts
    from interagent.motion.library import MotionLibrary

    torch.set_num_threads(args.threads)
    lib = MotionLibrary.open_default()
    try:
        texts = eval_texts(args.texts, args.kinds, None, lib)
    except ValueError as err:
        raise CliError(f"--kinds: {err}") from None
    if args.per_kind:
        texts = [t for k in dict.fromkeys(k for k, _ in texts) for t in [x for x in texts if x[0] == k][: args.per_kind]]
    controller = build_controller(args)
    if not controller.model.sig_modules():
        raise CliError("this model has no IG attention to measure (RS exteroception)")
    seeds = list(dict.fromkeys(args.seeds or [args.seed]))
    res = attention_by_kind(controller, texts, seeds, args.seconds, args.start_gap, lib)
    return {"variant": None if args.checkpoint else args.variant, "checkpoint": dit_checkpoint(args), "texts": args.texts, "seeds": seeds,
            "start_gap": args.start_gap, "execution": getattr(controller, "execution", None), **res}  # fmt: skip


def cmd_generate(args: argparse.Namespace) -> dict:
    import torch

    from interagent.control import run_episode

    torch.set_num_threads(args.threads)
    checked_prompt(args.prompt)
    controller = build_controller(args)
    start(controller, args)
    result = run_episode(controller, args.prompt, args.seconds)
    controller.episode.meta.update(prompt=args.prompt, variant=args.variant, checkpoint=dit_checkpoint(args), pin=args.pin, clip=args.clip)
    if args.out:
        controller.episode.save(args.out)
    return dict(result, out=args.out, variant=args.variant)


def checked_prompt(text) -> str:
    """--prompt as the rules take it (`rules.check_prompt`); refused with a CliError."""
    from interagent.rules import check_prompt

    try:
        return check_prompt(text)
    except (TypeError, ValueError) as err:
        raise CliError(f"--prompt: {err}") from None


def start(controller, args: argparse.Namespace) -> None:
    """Pin agent --pin to the motion library clip --clip, or start the pair --start-gap apart."""
    from interagent.motion.library import MotionLibrary

    if args.pin is None:
        controller.reset(start_gap=args.start_gap)
    elif not args.clip:
        raise CliError("--pin needs --clip ID (a motion library clip)")
    else:
        controller.pin(args.pin, MotionLibrary.open_default().get(args.clip))


def add_dit_commands(dit) -> None:
    _train_args(add_command(dit, "train", cmd_dit_train, "train (or resume) an Inter-DiT variant on the collected rollouts"))

    sp = add_command(dit, "eval", cmd_dit_eval, "acted out and standing, fall rate and physical metrics over held-out texts, 10-second episodes")
    control_args(sp)
    sp.add_argument("--start-gap", type=flags.gap_or_data, default=REST_GAP,
                    help="metres between the pelvises at the start of every episode (1.0: the shipped figures), "
                    "or 'data': each kind where its training clips start (median)")
    sp.add_argument("--texts", choices=("held_out", "train", "val", "val_paraphrase"), default="held_out",
                    help="held-out paraphrases, training phrasings, the first text of each val clip (choose models on these), "
                    "or the val paraphrases (choose how new wording is read on these)")
    sp.add_argument("--kinds", nargs="+", default=None, help="the texts of some interaction kinds only, e.g. approach kick")
    sp.add_argument("--limit", type=flags.count, default=None, help="N texts, spread over the kinds (quick)")
    sp.add_argument("--seconds", type=flags.episode_seconds, default=10.0)
    sp.add_argument("--pairs", type=flags.count, default=32, help="episodes run together in one batched closed loop")
    sp.add_argument("--push", type=flags.finite_float(0.0, 3.0, unit="m/s"), default=0.0,
                    help="shove agent 0 sideways at this speed in every episode (0.6: half the studio's push; 0: none)")
    sp.add_argument("--push-at", type=flags.episode_span, default=2.0, help="seconds into the episode of the shove")
    sp.add_argument("--seeds", type=flags.seed, nargs="+", default=None,
                    help="run the episodes once per sampling seed and pool them (the mean, the spread and the pooled per-kind rates; instead of --seed)")
    sp.add_argument("--workers", type=flags.count, default=1, help="with --seeds: processes, a seed each at a time")
    sp.add_argument("--catches", default=None, metavar="FILE",
                    help="with --guard: save the half second before each take of the balance guard to FILE (.npz), "
                         "what `track train --settle-caught` settles from")

    sp = add_command(dit, "attention", cmd_dit_attention,
                     "where the IG attention goes in closed-loop episodes: the share on the partner's torso, arms and legs, per kind")
    control_args(sp)
    sp.add_argument("--kinds", nargs="+", default=["handshake", "kick"], help="interaction kinds to run (default: handshake kick)")
    sp.add_argument("--texts", choices=("held_out", "train", "val", "val_paraphrase"), default="val",
                    help="whose texts of those kinds (default: the first text of each val clip)")
    sp.add_argument("--per-kind", type=flags.count, default=2, help="texts of each kind (default 2)")
    sp.add_argument("--seeds", type=flags.seed, nargs="+", default=None, help="sampling seeds, each text once per seed (default: --seed)")
    sp.add_argument("--seconds", type=flags.episode_seconds, default=10.0)
    sp.add_argument("--start-gap", type=flags.gap_or_data, default="data",
                    help="metres between the pelvises at the start, or 'data' (default): where the kind's training clips start")

    sp = add_command(dit, "probe", cmd_dit_probe, "teacher-forced action error on recorded rollouts (offline, quick)")
    control_args(sp)
    sp.add_argument("--rollouts", default=None, help="rollout folder (default: data/rollouts/v2)")
    sp.add_argument("--split", choices=("test", "val", "train"), default="test")
    sp.add_argument("--count", type=flags.count, default=40, help="rollouts, spread over the folder")
    sp.add_argument("--every", type=flags.count, default=6, help="probe every N-th frame of a rollout")
    sp.add_argument("--texts", choices=("own", "empty", "other"), default="own",
                    help="the rollout's own text, none (the unconditional model) or another kind's: does the model read the text?")

    sp = add_command(dit, "export", cmd_dit_export, "write a run's model for shipping (checkpoints/inter_dit_<variant>)")
    sp.add_argument("--run", required=True, help="run folder (its last.safetensors) or one of its checkpoint files")
    sp.add_argument("--out", required=True, type=flags.checkpoint_file, help="the file to write (.safetensors is added when missing)")
    sp.add_argument("--half", action="store_true", help="store the weights in float16")
    sp.add_argument("--weights", choices=("ema", "raw"), default="ema", help="the weights' moving average (default) or the last weights")
    sp.add_argument("--quality", default=None, help="a JSON file of measured figures to store")
    sp.add_argument("--guidance", type=flags.guidance, default=None, help="the guidance scale the shipped model samples with by default (else the run's)")
    sp.add_argument("--steps", type=flags.sample_steps, default=None, help="the DDIM steps it samples with by default (else the run's)")
    sp.add_argument("--last-level", type=flags.last_level, default=None, help="the noise level t/T its last DDIM step predicts from by default (else the run's, 0)")
    sp.add_argument("--rescale", type=flags.share, default=None, help="the guidance rescale phi it samples with by default (else the run's, 0)")
    sp.add_argument("--follow-share", type=flags.share, default=None,
                    help="the blended execution's share of the tracker in the legs' targets it runs with by default (else the run's, 0.3)")
    sp.add_argument("--guidance-interval", type=flags.share, nargs=2, default=None, metavar=("LO", "HI"),
                    help="the noise levels t/T of the sampling steps it guides by default (else the run's, 0 1)")
    sp.add_argument("--onset-s", type=flags.onset_seconds, default=None,
                    help="seconds of a prompt's start whose samplings take the onset's steps and guidance by default (else the run's, 0: none)")
    sp.add_argument("--onset-steps", type=flags.sample_steps, default=None, help="the DDIM steps of a sampling in the onset by default (else the run's)")
    sp.add_argument("--onset-guidance", type=flags.guidance, default=None, help="the guidance of a sampling in the onset by default (else the run's)")
    sp.add_argument("--lead-in", type=flags.lead_in_seconds, default=None,
                    help="seconds of each prompt's start the tracker follows the training clip it reads as, by default (else the run's, 0: none)")
    sp.add_argument("--average", nargs="+", default=None, metavar="CHECKPOINT",
                    help="average the weights with these checkpoints of the same model and normalisers (snapshots, or fine-tunes of one start)")
    sp.add_argument("--average-share", type=flags.share, default=None,
                    help="with --average: the averaged checkpoints' share of the weights, together (default: every checkpoint alike)")


def _train_args(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--variant", default="sig3", help="sig3, fig3, fig2, fig1, rs3, ... (see model/config.py)")
    sp.add_argument("--base", default="cpu", help="cpu, wide (width 192, still real time on one core) or paper (GPU) size")
    sp.add_argument("--rollouts", nargs="+", default=None, help="rollout folders, pooled (default: data/rollouts/v2)")
    sp.add_argument("--run", default=None, help="run folder (default: runs/dit_<variant>); an existing one is resumed")
    sp.add_argument("--hold-weight", type=flags.share, default=None,
                    help="weight of the anchor frames after a clip's end (the pair standing) against the clip's (default 1: all alike; a resumed run keeps its own)")
    sp.add_argument("--iterations", type=flags.count, default=20_000)
    sp.add_argument("--batch", type=flags.count, default=64)
    sp.add_argument("--hours", type=flags.hours, default=None, help="stop after this wall time (resumable)")
    sp.add_argument("--until", type=flags.count, default=None, help="stop at this step of the schedule (resumable)")
    sp.add_argument("--history-noise", type=flags.non_negative, default=0.0, help="largest std of noise on the history, normalised units")
    sp.add_argument("--text-noise", type=flags.non_negative, default=0.0,
                    help="norm of the noise that turns each text embedding in training, its length kept (conditioning augmentation; 0: off)")
    sp.add_argument("--phrasings", type=flags.share, default=0.0,
                    help="share of the windows whose text is drawn from every training phrasing of their kind (motion.texts.TRAIN and "
                    "MORE_TRAIN) instead of their clip's own (0: off)")
    sp.add_argument("--train-only", choices=("text",), default="",
                    help="text: only the text embedder learns, every other weight kept (a fine-tune that teaches the condition more wordings)")
    sp.add_argument("--snapshot-every", type=flags.whole(0), default=0, help="keep step_<N> copies of the run every N steps")
    sp.add_argument("--action-weight", type=flags.non_negative, default=1.0, help="weight of the action loss against the states'")
    sp.add_argument("--start-weight", type=flags.finite_float(1.0, 100.0), default=None,
                    help="weight of the windows in a clip's first second against the rest of the clip, where the closed loop's "
                    "first samplings start the interaction (default 1: all alike; a resumed run keeps its own)")
    sp.add_argument("--roles", action="store_true",
                    help="a new run learns the agents' roles: agent 0 is the one who acts (the data's more active agent), agent 1 its partner "
                    "(warm-started from a model without them, the rest of its weights are kept)")
    sp.add_argument("--init", default=None, help="start a new run from a trained Inter-DiT (its weights and normalisers), e.g. checkpoints/inter_dit_sig3.safetensors")
    sp.add_argument("--lr", type=flags.finite_float(0.0, 1.0, above=True), default=None, help="peak learning rate (default 1e-4; a resumed run keeps its own)")
    sp.add_argument("--warmup", type=flags.whole(0), default=None, help="warm-up steps (default 500; a resumed run keeps its own)")
    sp.add_argument("--action", choices=("residual", "absolute"), default=None,
                    help="PD targets minus the current angles (the default) or absolute PD targets (the paper); a resumed run keeps its own")
    sp.add_argument("--threads", type=flags.threads, default=2)
    sp.add_argument("--seed", type=flags.seed, default=0)


def add_generate_command(sub) -> None:
    sp = add_command(sub, "generate", cmd_generate, "drive both humanoids from a prompt and write the episode")
    sp.add_argument("--prompt", required=True)
    sp.add_argument("--seconds", type=flags.episode_seconds, default=10.0)
    sp.add_argument("--start-gap", type=flags.start_gap, default=REST_GAP,
                    help="metres between the pelvises at the start (an approach walk's clips start 2.5-3.2 m apart)")
    control_args(sp)
    sp.add_argument("--pin", type=flags.whole(0, 1), choices=(0, 1), default=None, help="replay this agent (reactive mode)")
    sp.add_argument("--clip", default=None, help="library clip the pinned agent replays")
    sp.add_argument("--out", default=None, help="episode file (.npz)")
