"""`interagent eval` (the paper's tables) and the `interagent evaluator` group (the text-motion
evaluator the tables score with)."""

from __future__ import annotations

import argparse

from interagent.cli import flags
from interagent.cli.common import add_command, quiet_log
from interagent.rules import EXECUTIONS


def cmd_evaluator_train(args: argparse.Namespace) -> dict:
    """Train the text-motion evaluator (evaluation/evaluator.py) and write it with its quality."""
    import torch

    from interagent.evaluation.evaluator import fit, save_evaluator
    from interagent.motion.library import MotionLibrary

    torch.set_num_threads(args.threads)
    rollouts = None if args.rollouts == "none" else args.rollouts
    model, meta = fit(MotionLibrary.open_default(), rollouts, steps=args.steps, batch=args.batch, seed=args.seed, log=quiet_log(args), progress=not args.json)
    save_evaluator(args.out, model, meta)
    return {"out": args.out, **meta["quality"], "best_val_top3": max(h.get("r_precision", [0, 0, 0])[2] for h in meta["val_history"])}


def cmd_eval(args: argparse.Namespace) -> dict:
    """One of the evaluation tables: results/<table>.md and .csv (and plots), printed."""
    import torch

    from interagent.evaluation.tables import TableOptions, run_table

    torch.set_num_threads(args.threads)
    opts = TableOptions(evaluator=args.evaluator, rollouts=args.rollouts, variants=tuple(args.variants or ()), limit=args.limit,
                        pairs=args.pairs, mm_texts=args.mm_texts, mm_repeats=args.mm_repeats, batch=args.batch, seconds=args.seconds,
                        out=args.out, progress=not args.json, table_variants=args.table_variants, execution=args.execution)  # fmt: skip
    res = run_table(args.table, opts)
    return dict(res, _text=res.pop("markdown"))


def add_eval_command(sub) -> None:
    from interagent.evaluation.tables import TABLES

    sp = add_command(sub, "eval", cmd_eval, "an evaluation table laid out like the paper's: results/<table>.md and .csv")
    sp.add_argument("--table", required=True, choices=TABLES)
    sp.add_argument("--variants", nargs="+", default=None,
                    help="Inter-DiT variants or checkpoint files (default: every shipped checkpoints/inter_dit_*; ablation and sparsity: "
                    "their table's variants found in --table-variants)")
    sp.add_argument("--evaluator", default="checkpoints/text_motion_evaluator.safetensors")
    sp.add_argument("--rollouts", default="data/rollouts/phys_gt", help="the tracker's rollouts of the clips (Phys-GT)")
    sp.add_argument("--limit", type=flags.count, default=None, help="N test clips spread over the kinds (quick; R-precision needs 96)")
    sp.add_argument("--pairs", type=flags.count, default=32, help="episodes run together in one batched closed loop")
    sp.add_argument("--mm-texts", type=flags.count, default=17, help="texts for multimodality (one per kind)")
    sp.add_argument("--mm-repeats", type=flags.count, default=3, help="episodes per multimodality text")
    sp.add_argument("--batch", type=flags.count, default=96, help="R-precision: one matching text among this many (InterGen: 96)")
    sp.add_argument("--seconds", type=flags.episode_seconds, default=10.0, help="length of a generated episode")
    sp.add_argument("--out", default="results")
    sp.add_argument("--table-variants", default=None, help="folder of the ablation and sparsity tables' variants (default: checkpoints/table)")
    sp.add_argument("--execution", choices=EXECUTIONS, default="actions",
                    help="how the ablation and sparsity tables' variants from --table-variants execute their windows (the paper's: actions)")
    sp.add_argument("--threads", type=flags.threads, default=2)


def add_evaluator_commands(evaluator) -> None:
    sp = add_command(evaluator, "train", cmd_evaluator_train, "train the text-motion evaluator on the library's clips and the tracker's rollouts")
    sp.add_argument("--rollouts", default="data/rollouts/phys_gt", help="the tracker's rollouts of the clips, or 'none'")
    sp.add_argument("--out", default="checkpoints/text_motion_evaluator.safetensors")
    sp.add_argument("--steps", type=flags.count, default=3000)
    sp.add_argument("--batch", type=flags.count, default=128)
    sp.add_argument("--threads", type=flags.threads, default=2)
    sp.add_argument("--seed", type=flags.seed, default=0)
