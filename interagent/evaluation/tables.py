"""The evaluation tables, laid out like the paper's, one command each (`interagent eval --table`).

Protocol (InterGen's, with the deviations said here):
- The motions are the library's **test clips**. *GT* is the clips themselves, *Phys-GT* the
  shipped tracker's rollouts of them (`interagent collect ... --out data/rollouts/phys_gt`, the
  paper's noise 0.01, a rollout held to 10 s), and each Inter-DiT variant generates one 10-s
  closed-loop episode per test clip, from the rest pose at that clip's own start gap, prompted
  with the clip's first text (*training phrasings*) or with its held-out paraphrase
  (*held-out texts*): reported separately. Every motion is read as 10 s (a clip holds its last
  frame), as the evaluator (evaluator.py) was trained.
- R-precision (top 1/2/3 among a batch of 96), MM-dist, FID (against the GT clips; GT's own row
  against a random half of itself), diversity (300 pairs) and multimodality (`--mm-texts`
  texts, one per kind, `--mm-repeats` episodes each, 10 pairs) follow the protocol; every figure
  is the mean and 95 % interval (1.96 sigma / sqrt 20) over 20 replications. Deviation: a
  replication reshuffles batches and pairs of one set of generations rather than generating
  again.
- Beside them: **acted out and standing** (the clip's kind's interaction test passes and nobody
  falls; a Phys-GT clip the tracker failed counts as fallen), the no-fall rate and the closed
  loop's real-time factor (each episode's, run 32 pairs at a time: `interagent bench control`
  gives the single pair's). Physical metrics as the paper's physics table (metrics.py) plus the
  penetration between the two agents.

Generations are cached on disk (generations.py), so a rerun only computes what is missing.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from interagent import paths
from interagent.baselines import CLOSD, INTERGEN, INTERMASK, RETRIEVAL
from interagent.baselines import FILES as BASELINES
from interagent.rules import execution_suffix, split_execution
from interagent.sim import constants as C

TABLES = ("main", "ablation", "sparsity", "physics", "evaluator", "interactions", "reactive")
ABLATION = ("rs3", "fig1", "fig2", "fig3", "sig3")
"""The paper's Table ablation_main: exteroception (RS, FIG, SIG) and the number of streams."""
SPARSITY = ("fig3", "sig3_3of4", "sig3", "sig3_1of4", "sig3_1of8", "sig3_joint_3of4", "sig3_joint_1of2", "sig3_joint_1of4", "sig3_joint_1of8")
"""The paper's Table ablation_sparse_attn: dense IG attention, then edge- and joint-based SIG at
keep ratios 3/4, 1/2, 1/4, 1/8."""
SECONDS = 10.0


@dataclass
class Motions:
    """One table row's motions: qpos (T, 2, 35) each, with the text, kind and outcome."""

    name: str
    qpos: list[np.ndarray]
    texts: list[str]
    kinds: list[str]
    fell: list[bool]
    rtf: list[float]
    missing: int = 0  # test clips without a motion (a Phys-GT clip the tracker failed)

    @cached_property
    def positions(self) -> list[np.ndarray]:
        """World body positions (T, 2, 15, 3) of each motion, computed once."""
        from interagent.metrics import body_positions_from_qpos

        return [body_positions_from_qpos(q) for q in self.qpos]


# ---- rows --------------------------------------------------------------------------------------


def gt_row(lib, limit: int | None = None) -> Motions:
    clips = [lib.get(c) for c in test_clip_ids(lib, limit)]
    return Motions("GT", [c.qpos() for c in clips], [c.texts[0] for c in clips], [c.kind for c in clips], [False] * len(clips), [])


def phys_gt_row(lib, rollouts_dir, limit: int | None = None) -> Motions:
    from interagent.model.data import Rollouts

    data = Rollouts.load(rollouts_dir, split="test")
    by_clip = {m["clip_id"]: r for r, m in enumerate(data.meta)}
    ids = test_clip_ids(lib, limit)
    rows = [(cid, by_clip[cid]) for cid in ids if cid in by_clip]
    qpos = [data.qpos[data.offsets[r] : data.offsets[r + 1]].astype(np.float64) for _, r in rows]
    clips = [lib.get(cid) for cid, _ in rows]
    return Motions("Phys-GT", qpos, [c.texts[0] for c in clips], [c.kind for c in clips], [False] * len(rows), [], missing=len(ids) - len(rows))


def test_clip_ids(lib, limit: int | None = None) -> list[str]:
    ids = lib.clip_ids("test")
    if limit and limit < len(ids):
        ids = [ids[i] for i in np.linspace(0, len(ids) - 1, limit).round().astype(int)]
    return ids


def variant_rows(lib, checkpoint, name: str, opts: TableOptions, held_out: bool = True, mm: bool = True, rtf: bool = True) -> dict[str, Motions]:
    """A variant's episodes: one per test clip with its first text (train phrasing) and with its
    held-out paraphrase, and `mm_repeats` seeds of `mm_texts` texts for multimodality; `rtf`:
    each row's real-time factor is one pair's alone (`single_pair_rtf`), else none."""
    from interagent.evaluation.generations import generate, single_pair_rtf
    from interagent.metrics import pelvis_gap

    ids = test_clip_ids(lib, opts.limit)
    clips = [lib.get(c) for c in ids]
    gaps = [pelvis_gap(c.qpos()[0]) for c in clips]
    baseline = name if name in BASELINES else None
    execution = split_execution(name)[1]
    para = lib.paraphrases["test_clips"]
    rows = {}
    sets = [("train texts", [c.texts[0] for c in clips])] + [("held-out texts", [para[c.clip_id] for c in clips])] * held_out
    rtf = [single_pair_rtf(checkpoint, sets[0][1][0], gaps[0], min(4.0, opts.seconds), baseline, execution)] if rtf else []  # one pair alone, whatever the batch ran
    for label, texts in sets:
        eps = generate(checkpoint, [(t, g, 0) for t, g in zip(texts, gaps)], opts.seconds, opts.pairs, opts.progress, f"{name}, {label}", baseline, execution)
        rows[label] = Motions(name, [e["qpos"].astype(np.float64) for e in eps], texts, [c.kind for c in clips], [e["fell"] for e in eps], rtf)
    if mm and opts.mm_repeats >= 2 and opts.mm_texts > 0:
        picks = _one_per_kind(clips)[: opts.mm_texts]
        prompts = [(clips[i].texts[0], gaps[i], s) for i in picks for s in range(opts.mm_repeats)]
        eps = generate(checkpoint, prompts, opts.seconds, opts.pairs, opts.progress, f"{name}, multimodality", baseline, execution)
        rows["mm"] = Motions(name, [e["qpos"].astype(np.float64) for e in eps], [p[0] for p in prompts], [clips[i].kind for i in picks for _ in range(opts.mm_repeats)],
                             [e["fell"] for e in eps], [e["rtf"] for e in eps])  # fmt: skip
    return rows


def _one_per_kind(clips) -> list[int]:
    seen, out = set(), []
    for i, c in enumerate(clips):
        if c.kind not in seen:
            seen.add(c.kind)
            out.append(i)
    return out


# ---- figures -----------------------------------------------------------------------------------


def acted_out_share(row: Motions) -> dict:
    from interagent.evaluation.interaction import acted_out

    pos = row.positions
    ok = [acted_out(k, p) and not f for k, p, f in zip(row.kinds, pos, row.fell)]
    n = len(ok) + row.missing
    return {"acted_out_and_standing": sum(ok) / n if n else float("nan"), "no_fall": (len(ok) - sum(row.fell)) / n if n else float("nan")}


def text_motion_figures(embedder, row: Motions, gt_emb: np.ndarray, mm: Motions | None = None, is_gt: bool = False, seed: int = 0,
                        batch: int = 96) -> dict:
    from interagent.evaluation import scores
    m = embedder.positions(row.positions)
    t = embedder.texts(row.texts)
    if mm is not None:
        r = len(mm.qpos) // len(set(mm.texts))
        mm_emb = embedder.positions(mm.positions).reshape(-1, r, m.shape[1])  # (texts, repeats, D)

    def one(rng):
        out = {"r_precision": scores.r_precision(m, t, batch=batch, rng=rng), "diversity": scores.diversity(m, 300, rng=rng)}
        if is_gt:
            half = rng.permutation(len(m))
            out["fid"] = scores.fid(m[half[: len(m) // 2]], m[half[len(m) // 2 :]])
        else:
            out["fid"] = scores.fid(m, gt_emb)
        if mm is not None:
            out["multimodality"] = scores.multimodality(mm_emb, 10, rng=rng)
        return out

    if len(m) < batch:
        raise ValueError(f"row {row.name} has {len(m)} motions; R-precision needs a batch of {batch} (use more test clips)")
    rep = scores.replicate(one, replications=20, seed=seed)
    fig = {k: rep[k] for k in rep if k != "replications"}
    fig["mm_dist"] = scores.mm_dist(m, t)  # one set of motions and texts: no replication
    return fig


def physics_figures(row: Motions) -> dict:
    from interagent.metrics import interpenetration_mm, physical_metrics
    from interagent.sim.scene import build_world

    per = [physical_metrics(p) for p in row.positions]
    out = {k: float(np.mean([x[k] for x in per])) for k in ("floating_mm", "skating_mm", "jerk", "penetration_mm")}
    world = build_world()
    out["interpenetration_mm"] = float(np.mean([interpenetration_mm(q, world) for q in row.qpos]))
    return out


# ---- writing -----------------------------------------------------------------------------------


def _fmt(v, digits: int = 3) -> str:
    if isinstance(v, dict):
        return f"{v['mean']:.{digits}f} ± {v['ci95']:.{digits}f}"
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def write_table(out_dir: Path, name: str, header: list[str], rows: list[list], title: str, notes: list[str]) -> str:
    """results/<name>.md and .csv; returns the markdown."""
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = [f"# {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(v) for v in r) + " |" for r in rows]
    md = "\n".join(lines + [""] + [f"- {n}" for n in notes]) + "\n"
    (out_dir / f"{name}.md").write_text(md)
    with open(out_dir / f"{name}.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([json.dumps(v) if isinstance(v, dict) else v for v in r])
    return md


# ---- the tables --------------------------------------------------------------------------------


@dataclass
class TableOptions:
    evaluator: str = "checkpoints/text_motion_evaluator.safetensors"
    rollouts: str = "data/rollouts/phys_gt"
    variants: tuple[str, ...] = ()
    """Inter-DiT checkpoints to put in the table (default: every shipped checkpoints/inter_dit_*)."""
    limit: int | None = None
    """Test clips (spread over the kinds); None: all."""
    pairs: int = 32
    """Episodes run together in one batched closed loop."""
    mm_texts: int = 17
    mm_repeats: int = 3
    batch: int = 96
    """R-precision's batch: one matching text among this many."""
    seconds: float = SECONDS
    """Length of a generated episode."""
    out: str = "results"
    progress: bool = True
    table_variants: str | None = None
    """Folder of the ablation and sparsity tables' variants, trained on one recipe at the table
    budget (default: checkpoints/table)."""
    execution: str = "actions"
    """How the ablation and sparsity tables' folder variants execute their windows
    (rules.EXECUTIONS; the paper's: "actions"); a name in `variants` carries its own suffix."""


def shipped_variants() -> list[Path]:
    return sorted(paths.checkpoint_dir().glob("inter_dit_*.safetensors"))


def _variant_paths(opts: TableOptions) -> list[tuple[str, Path]]:
    """(name, checkpoint) of each variant of the table: shipped Inter-DiTs by name or file, with
    an execution suffix where named ("sig3_act_dagger+blended": rules.split_execution), and
    'retrieval' (retrieval + tracker: the shipped tracker's checkpoint)."""
    if not opts.variants:
        return [(p.stem.removeprefix("inter_dit_"), p) for p in shipped_variants()]
    out = []
    for v in opts.variants:
        base, execution = split_execution(v)
        if v in BASELINES:
            p = paths.checkpoint_dir() / BASELINES[v]
        else:
            p = Path(base) if base.endswith(".safetensors") else paths.checkpoint_dir() / f"inter_dit_{base}.safetensors"
        if not p.is_file():
            known = ", ".join([q.stem.removeprefix("inter_dit_") for q in shipped_variants()] + list(BASELINES))
            raise FileNotFoundError(f"no checkpoint {p} for variant {v!r}; variants: {known} (each Inter-DiT also with +blended or +tracked)")
        out.append((v if v in BASELINES else p.stem.removeprefix("inter_dit_") + execution_suffix(execution), p))
    return out


def _rows(lib, opts: TableOptions, with_variants: bool = True) -> list[tuple[str, str, Motions, Motions | None]]:
    """(method, texts, motions, multimodality motions) rows: GT, Phys-GT, each variant twice."""
    rows = [("GT", "train", gt_row(lib, opts.limit), None), ("Phys-GT", "train", phys_gt_row(lib, opts.rollouts, opts.limit), None)]
    if with_variants:
        for name, p in _variant_paths(opts):
            v = variant_rows(lib, p, name, opts)
            rows.append((name, "train", v["train texts"], v.get("mm")))
            rows.append((name, "held-out", v["held-out texts"], None))
    return rows


def main_table(lib, opts: TableOptions) -> dict:
    from interagent.evaluation.evaluator import load_evaluator

    rows = _rows(lib, opts)  # the episodes first: they are cached, whatever happens next
    embedder, _ = load_evaluator(opts.evaluator)
    gt_emb = embedder.positions(rows[0][2].positions)
    header = ["Method", "Texts", "R-prec top-1", "top-2", "top-3", "FID", "MM-dist", "Diversity", "MModality", "Acted out & standing", "No fall", "RTF"]
    table, data = [], []
    for method, texts, motions, mm in rows:
        d = scored_row(embedder, gt_emb, method, texts, motions, mm, opts.batch)
        table.append([method, texts, *d["top"], d["fid"], d["mm_dist"], d["diversity"], d.get("multimodality"), d["acted_out_and_standing"], d["no_fall"], d["rtf"]])
        data.append(d)
    notes = [f"{len(rows[0][2].qpos)} test clips; every motion read as 10 s; 20 replications, mean ± 1.96 sigma / sqrt 20 (the replications reshuffle batches and pairs, they do not generate again).",
             f"Phys-GT: the tracker's rollouts of the test clips ({rows[1][2].missing} clips it failed count as fallen in 'acted out & standing' and 'no fall').",
             "Train texts: each clip's first text (a training phrasing); held-out: its paraphrase no training text uses.",
             f"MModality: {opts.mm_texts} texts (one per kind) x {opts.mm_repeats} seeds, 10 pairs; evaluator: {opts.evaluator}.",
             "RTF: one pair's real-time factor alone (simulated over wall seconds, the prompt included), 4 s (or the episode's length if shorter) from the first test clip's text, by the method's "
             "single controller (Inter-DiT on its eager fast path; the compiled path, `app.py --inference compiled`, is about 1.35x faster), measured once on the machine that "
             "first generated the row; the tables' episodes themselves run 32 Inter-DiT pairs per batch."]  # fmt: skip
    if any(m == RETRIEVAL for m, *_ in rows):
        notes.append("retrieval: the train clip whose text is nearest the prompt (MiniLM, cosine), followed by the shipped tracker; an episode starts "
                     "where its clip starts; one clip per text, so its multimodality is 0 by construction.")  # fmt: skip
    if any(m == CLOSD for m, *_ in rows):
        notes.append("closd: CLoSD, InterGen++'s denoiser replanning the motion every second from the simulated one (inpainted), "
                     "in closed loop with the shipped tracker.")  # fmt: skip
    if any(m == INTERMASK for m, *_ in rows):
        notes.append("intermask: InterMask++, VQ tokens of each person's motion and a masked transformer over the pair's tokens (after InterMask), "
                     "trained on the train clips, its decoded motion followed by the shipped tracker.")  # fmt: skip
    if any(m == INTERGEN for m, *_ in rows):
        notes.append("intergen: InterGen++, a kinematic two-person diffusion model (after InterGen) trained on the train clips, its motion followed by "
                     "the shipped tracker; an episode starts where its generated motion starts.")  # fmt: skip
    md = write_table(Path(opts.out), "main", header, table, "Text-driven two-agent control on the library's test clips", notes)
    _per_kind_plot(Path(opts.out) / "main_acted_out.png", data)
    return {"table": "main", "markdown": md, "rows": data}


def scored_row(embedder, gt_emb, method: str, texts: str, motions: Motions, mm: Motions | None, batch: int) -> dict:
    """A row's figures: the evaluator's (R-precision as `top`, three mean / ci95 cells), acted out
    and standing, no fall, real-time factor and the per-kind shares."""
    f = text_motion_figures(embedder, motions, gt_emb, mm=mm, is_gt=method == "GT", batch=batch)
    r = f["r_precision"]
    top = [{"mean": r["mean"][k], "ci95": r["ci95"][k]} for k in range(3)]
    rtf = float(np.mean(motions.rtf)) if motions.rtf else None
    return {"method": method, "texts": texts, "motions": len(motions.qpos), "missing": motions.missing, **f, "top": top, **acted_out_share(motions),
            "rtf": rtf, "per_kind": per_kind(motions)}  # fmt: skip


def table_variant_dir(opts: TableOptions) -> Path:
    return Path(opts.table_variants) if opts.table_variants else paths.checkpoint_dir() / "table"


def _table_variants(opts: TableOptions, names: tuple[str, ...]) -> tuple[list[tuple[str, Path]], list[str]]:
    """The variants of an ablation table: --variants as given, else those of `names` with a
    checkpoint in the table variants' folder; and the names without one."""
    if opts.variants:
        return _variant_paths(opts), []
    folder = table_variant_dir(opts)
    have = {n: folder / f"inter_dit_{n}.safetensors" for n in names}
    suffix = execution_suffix(opts.execution)
    return [(n + suffix, p) for n, p in have.items() if p.is_file()], [n for n, p in have.items() if not p.is_file()]


def _variant_table(lib, opts: TableOptions, names: tuple[str, ...]) -> tuple[list[dict], list[str]]:
    """GT, Phys-GT and each variant on the test clips' training phrasings, scored, each row with
    its model config (`config`; empty for GT and Phys-GT) and its teacher-forced action error
    over holding the pose on the val rollouts (`teacher_forced`, `teacher_forced_share`); and the
    missing variants."""
    from interagent.evaluation.evaluator import load_evaluator
    from interagent.evaluation.generations import teacher_forced_share
    from interagent.model.checkpoint import saved_config

    variants, missing = _table_variants(opts, names)
    if not variants:
        raise FileNotFoundError(f"none of the variants {', '.join(names)} has a checkpoint in {table_variant_dir(opts)}; "
                                "train them with `interagent dit train --variant NAME` and write them there with `interagent dit export`")  # fmt: skip
    rows = [("GT", gt_row(lib, opts.limit)), ("Phys-GT", phys_gt_row(lib, opts.rollouts, opts.limit))]
    configs = [{}, {}]
    for name, p in variants:
        if name in BASELINES:
            raise ValueError(f"{name} is a baseline, not an Inter-DiT variant: it has no place in an ablation table")
        rows.append((name, variant_rows(lib, p, name, opts, held_out=False, mm=False, rtf=False)["train texts"]))
        configs.append(saved_config(json.loads(p.with_suffix(".json").read_text())).__dict__)  # the metadata alone, not the weights
    tf = [None, None] + [teacher_forced_share(p, opts.rollouts) for _, p in variants]
    embedder, _ = load_evaluator(opts.evaluator)
    gt_emb = embedder.positions(rows[0][1].positions)
    data = [dict(scored_row(embedder, gt_emb, m, "train", motions, None, opts.batch), config=c, teacher_forced=t)
            for (m, motions), c, t in zip(rows, configs, tf)]  # fmt: skip
    return data, missing


def _ablation_notes(data: list[dict], missing: list[str], opts: TableOptions) -> list[str]:
    notes = [f"{data[0]['motions']} test clips with their first text (a training phrasing); every motion read as 10 s; 20 replications, mean ± 1.96 sigma / sqrt 20.",
             f"Phys-GT: the tracker's rollouts of the test clips ({data[1]['missing']} it failed count as fallen); evaluator: {opts.evaluator}.",
             f"TF error / hold: the first predicted action, teacher-forced on 24 of the tracker's val rollouts in {opts.rollouts} (every 10th frame of the "
             "interaction, each with its own text), over the error of holding the pose: 1 is no better than standing still, lower is better; "
             "it ranks what a variant learnt where the closed loop cannot (where every episode falls)."]  # fmt: skip
    if opts.execution != "actions":
        notes.append(f"Every variant of {table_variant_dir(opts)} executes its windows {opts.execution} (the paper's execution: actions).")
    if missing:
        notes.append(f"Not in the table, no checkpoint in {table_variant_dir(opts)}: {', '.join(missing)} (`interagent dit train --variant NAME`, then `dit export`).")
    return notes


EXTERO = {"rs": "RS", "fig": "FIG", "sig": "SIG"}


def ablation_table(lib, opts: TableOptions) -> dict:
    """The paper's Table ablation_main: exteroception and the number of DiT streams."""
    data, missing = _variant_table(lib, opts, ABLATION)
    header = ["Method", "Exteroception", "Streams", "R-prec top-3", "FID", "MM-dist", "Acted out & standing", "No fall", "TF error / hold"]
    table = [[d["method"], EXTERO.get(d["config"].get("extero"), "-"), d["config"].get("streams", "-"), d["top"][2], d["fid"], d["mm_dist"],
              d["acted_out_and_standing"], d["no_fall"], d["teacher_forced"]] for d in data]  # fmt: skip
    md = write_table(Path(opts.out), "ablation", header, table, "Exteroception and DiT streams (test clips, training phrasings)", _ablation_notes(data, missing, opts))
    return {"table": "ablation", "markdown": md, "rows": data, "missing": missing}


def sparsity_of(config: dict) -> tuple[str, float | None]:
    """(IG attention, keep ratio) of a variant: "non-sparse" for FIG, else "edge-based" or
    "joint-based" SIG and its ratio; "-" for a model without IG attention."""
    if config.get("extero") == "fig":
        return "non-sparse", 1.0
    if config.get("extero") == "sig":
        return f"{config.get('sig_mode', 'edge')}-based", float(config["sparsity"])
    return "-", None


def sparsity_table(lib, opts: TableOptions) -> dict:
    """The paper's Table ablation_sparse_attn, and R-precision (top 3) and acted out and standing
    against the keep ratio (results/sparsity.png)."""
    from fractions import Fraction

    data, missing = _variant_table(lib, opts, SPARSITY)
    header = ["Method", "IG attention", "Sparsity ratio", "R-prec top-3", "FID", "MM-dist", "Acted out & standing", "No fall", "TF error / hold"]
    table = []
    for d in data:
        mode, ratio = sparsity_of(d["config"])
        d["ig_attention"], d["ratio"] = mode, ratio
        shown = "-" if ratio is None or mode == "non-sparse" else str(Fraction(ratio).limit_denominator(16))
        table.append([d["method"], mode, shown, d["top"][2], d["fid"], d["mm_dist"], d["acted_out_and_standing"], d["no_fall"], d["teacher_forced"]])
    md = write_table(Path(opts.out), "sparsity", header, table, "IG attention and its sparsity ratio (test clips, training phrasings)",
                     _ablation_notes(data, missing, opts))  # fmt: skip
    _sparsity_plot(Path(opts.out) / "sparsity.png", data)
    return {"table": "sparsity", "markdown": md, "rows": data, "missing": missing}


def _sparsity_plot(path: Path, data: list[dict]) -> None:
    """R-precision top-3 and acted out and standing against the keep ratio, one line per IG
    attention; dense attention and GT / Phys-GT as horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key, label in ((axes[0], "r3", "R-precision (top 3)"), (axes[1], "acted_out_and_standing", "acted out and standing")):
        def value(d):
            return d["top"][2]["mean"] if key == "r3" else d[key]

        for d in data:
            if d["method"] in ("GT", "Phys-GT") or d.get("ig_attention") == "non-sparse":
                ax.axhline(value(d), ls="--" if d["method"] != "GT" else ":", lw=1, color={"GT": "k", "Phys-GT": "0.5"}.get(d["method"], "C3"),
                           label="dense (FIG)" if d.get("ig_attention") == "non-sparse" else d["method"])  # fmt: skip
        for i, mode in enumerate(("edge-based", "joint-based")):
            pts = sorted((d["ratio"], value(d), d["top"][2]["ci95"] if key == "r3" else 0.0) for d in data if d.get("ig_attention") == mode)
            if pts:
                x, y, e = zip(*pts)
                ax.errorbar(x, y, yerr=e, marker="o", capsize=3, color=f"C{i}", label=mode)
        ax.set_xscale("log", base=2)
        ax.set_xticks([1 / 8, 1 / 4, 1 / 2, 3 / 4, 1], ["1/8", "1/4", "1/2", "3/4", "1"])
        ax.set_xlabel("share of IG edges kept")
        ax.set_ylabel(label)
        ax.legend(fontsize=7)
    fig.suptitle("Sparse IG attention: keep ratio (test clips, training phrasings)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def per_kind(row: Motions) -> dict[str, float]:
    from interagent.evaluation.interaction import acted_out

    out: dict[str, list] = {}
    for k, p, f in zip(row.kinds, row.positions, row.fell):
        out.setdefault(k, []).append(acted_out(k, p) and not f)
    return {k: round(float(np.mean(v)), 3) for k, v in sorted(out.items())}


def _per_kind_plot(path: Path, data: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = sorted({k for d in data for k in d["per_kind"]})
    shown = [d for d in data if d["texts"] != "held-out" or d["method"] in ("GT", "Phys-GT")]
    fig, ax = plt.subplots(figsize=(12, 4.8))
    w = 0.8 / max(len(shown), 1)
    for i, d in enumerate(shown):
        ax.bar(np.arange(len(kinds)) + i * w, [d["per_kind"].get(k, 0.0) for k in kinds], w, label=d["method"])
    ax.set_xticks(np.arange(len(kinds)) + 0.4 - w / 2, kinds, rotation=45, ha="right")
    ax.set_ylabel("acted out and standing")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=8, ncol=9, loc="upper center", bbox_to_anchor=(0.5, -0.3), frameon=False)  # below the axes: the bars stay clear
    ax.set_title("Acted out and standing per kind (test clips, training phrasings)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def physics_table(lib, opts: TableOptions) -> dict:
    rows = _rows(lib, opts)
    header = ["Method", "Texts", "Floating (mm)", "Skating (mm)", "Jerk (m/s^3)", "Foot penetration (mm)", "Agents' interpenetration (mm)", "Acted out & standing"]
    table, data = [], []
    for method, texts, motions, _ in rows:
        p = physics_figures(motions)
        a = acted_out_share(motions)
        table.append([method, texts, p["floating_mm"], p["skating_mm"], p["jerk"], p["penetration_mm"], p["interpenetration_mm"], a["acted_out_and_standing"]])
        data.append({"method": method, "texts": texts, **p, **a})
    notes = ["Floating, skating and jerk as metrics.py defines them (after PhysDiff / UniPhys); GT is the kinematic clips, so its figures show the library's own artefacts.",
             "Agents' interpenetration: per frame the deepest contact between the two bodies' geoms, averaged over frames."]  # fmt: skip
    md = write_table(Path(opts.out), "physics", header, table, "Physical plausibility on the library's test clips", notes)
    return {"table": "physics", "markdown": md, "rows": data}


def evaluator_table(lib, opts: TableOptions) -> dict:
    """The evaluator's own quality: retrieval on the test clips and the tracker's rollouts of
    them, FID between halves of GT and of Phys-GT against GT, and what duplicate texts cap
    R-precision at."""
    from interagent.evaluation import scores
    from interagent.evaluation.evaluator import (
        MotionSet,
        duplicate_cap,
        information_cap,
        kind_texts_of,
        load_evaluator,
        retrieval,
    )

    embedder, meta = load_evaluator(opts.evaluator)
    kinds = kind_texts_of(lib)
    gt, phys = gt_row(lib, opts.limit), phys_gt_row(lib, opts.rollouts, opts.limit)
    sets = {}
    for name, row in (("GT test clips", gt), ("Phys-GT (rollouts of them)", phys)):
        ms = MotionSet.from_positions([(str(i), k, [t], p) for i, (k, t, p) in enumerate(zip(row.kinds, row.texts, row.positions))])
        sets[name] = (ms, retrieval(embedder, ms, kinds, batch=opts.batch))
    g = embedder.motions(sets["GT test clips"][0].feats)
    ph = embedder.motions(sets["Phys-GT (rollouts of them)"][0].feats)

    def fids(rng):
        h = rng.permutation(len(g))
        return {"halves": scores.fid(g[h[: len(g) // 2]], g[h[len(g) // 2 :]]), "phys": scores.fid(ph, g)}

    rep = scores.replicate(fids, 20)
    cap = duplicate_cap(sets["GT test clips"][0], batch=opts.batch)
    header = ["Motions", "N", "R-prec top-1", "top-2", "top-3", "Kind retrieval", "MM-dist", "FID vs GT"]
    table = []
    for name, (ms, f) in sets.items():
        r = f.get("r_precision", [float("nan")] * 3)
        ci = f.get("r_precision_ci95", [0.0] * 3)
        fid = rep["halves"] if name.startswith("GT") else rep["phys"]
        table.append([name, len(ms), *[{"mean": r[k], "ci95": ci[k]} for k in range(3)], f["kind_retrieval"], f["mm_dist"], fid])
    hands = [lib.get(c).params.get("hand", "right") for c in test_clip_ids(lib, opts.limit)]
    info_cap = information_cap(gt.kinds, hands, gt.texts, batch=opts.batch)
    table.append(["cap set by identical texts", len(gt.qpos), *cap, None, None, None])
    table.append(["cap set by what a motion shows (kind, hand)", len(gt.qpos), *info_cap, None, None, None])
    notes = [f"Evaluator {opts.evaluator}: trained {meta.get('steps')} steps on {meta.get('data')}, chosen on the val clips ({meta.get('selection')}).",
             "FID vs GT of the GT row: between two random halves of the GT clips.",
             "Cap rows: an oracle that knows every motion's text but cannot tell apart motions whose texts are the same string; and one that knows only what a motion can show, its kind and hand, since the library draws a clip's texts at random from its kind's pool (it ranks at random among the batch's texts of that kind naming that hand or none)."]  # fmt: skip
    md = write_table(Path(opts.out), "evaluator", header, table, "The text-motion evaluator on the test clips", notes)
    return {"table": "evaluator", "markdown": md, "rows": {k: v[1] for k, v in sets.items()}, "fid": rep, "duplicate_cap": cap, "information_cap": info_cap}


def interactions_table(lib, opts: TableOptions) -> dict:
    """Each kind's interaction test on the test clips, on the tracker's rollouts of them and on
    a pair standing still at the kind's start gap (median of its test clips)."""
    from interagent.evaluation.interaction import TESTS, acted_out
    from interagent.metrics import body_positions_from_qpos, pelvis_gap
    from interagent.motion.rest_pose import rest_pair_qpos

    gt, phys = gt_row(lib, opts.limit), phys_gt_row(lib, opts.rollouts, opts.limit)
    header = ["Kind", "Test clips", "Passes", "Tracker's rollouts", "Passes (of the rollouts)", "Passes (of the clips)", "Standing still passes"]
    table, data = [], {}
    gt_ok = [acted_out(k, pos) for k, pos in zip(gt.kinds, gt.positions)]
    phys_ok = [acted_out(k, pos) for k, pos in zip(phys.kinds, phys.positions)]
    for kind in TESTS:
        g = [ok for ok, k in zip(gt_ok, gt.kinds) if k == kind]
        p = [ok for ok, k in zip(phys_ok, phys.kinds) if k == kind]
        gap = float(np.median([pelvis_gap(q[0]) for q, k in zip(gt.qpos, gt.kinds) if k == kind])) if g else 1.0
        still = body_positions_from_qpos(np.repeat(rest_pair_qpos(gap)[None], int(SECONDS * C.CONTROL_HZ), 0))
        gp = float(np.mean(g)) if g else float("nan")
        pp_n = sum(p)
        row = [kind, len(g), gp, len(p), pp_n / len(p) if p else float("nan"), pp_n / len(g) if g else float("nan"), float(acted_out(kind, still))]
        table.append(row)
        data[kind] = dict(zip(header[1:], row[1:]))
    gp_all = float(np.mean(gt_ok))
    pp_all = sum(phys_ok)
    table.append(["all", len(gt.qpos), gp_all, len(phys.qpos), pp_all / len(phys.qpos), pp_all / len(gt.qpos), float(np.mean([r[-1] for r in table]))])
    notes = ["Targets: the clips pass >= 95 %, the tracker's rollouts >= 90 %, a pair standing still 0 %.",
             "'Passes (of the clips)' counts a clip the tracker failed (no kept rollout) as not passing."]  # fmt: skip
    md = write_table(Path(opts.out), "interactions", header, table, "The interaction tests, checked", notes)
    return {"table": "interactions", "markdown": md, "per_kind": data, "all": dict(zip(header[1:], table[-1][1:]))}


def reactive_table(lib, opts: TableOptions) -> dict:
    """Reactive mode: the agent who acts in a test clip replays it, the other is driven by the
    variant with the clip's first text; how well it reacts (the kind's test on the pair, the
    reacting agent standing) and the pair's R-precision."""
    from interagent.evaluation.evaluator import load_evaluator
    from interagent.evaluation.generations import generate

    ids = test_clip_ids(lib, opts.limit)
    clips = [lib.get(c) for c in ids]
    rows = [("GT", gt_row(lib, opts.limit))]
    for name, p in _variant_paths(opts):
        if name in BASELINES:
            continue  # they cannot react to a pinned agent (the tracker follows both agents of one clip)
        prompts = [(c.texts[0], 1.0, 0, (int(c.params.get("actor", 0)), c.clip_id)) for c in clips]
        eps = generate(p, prompts, opts.seconds, opts.pairs, opts.progress, f"{name}, reactive", execution=split_execution(name)[1])
        rows.append((name, Motions(name, [e["qpos"].astype(np.float64) for e in eps], [c.texts[0] for c in clips], [c.kind for c in clips],
                                   [e["fell"] for e in eps], [e["rtf"] for e in eps])))  # fmt: skip
    embedder, _ = load_evaluator(opts.evaluator)
    gt_emb = embedder.positions(rows[0][1].positions)
    header = ["Method", "R-prec top-1", "top-2", "top-3", "FID", "MM-dist", "Acted out & standing", "Reacted", "Reactor no fall"]
    actors = [int(c.params.get("actor", 0)) for c in clips]
    table, data = [], []
    for method, motions in rows:
        f = text_motion_figures(embedder, motions, gt_emb, is_gt=method == "GT", batch=opts.batch)
        a = acted_out_share(motions)
        reacted = reacted_share(motions, actors)
        r = f["r_precision"]
        table.append([method, *[{"mean": r["mean"][k], "ci95": r["ci95"][k]} for k in range(3)], f["fid"], f["mm_dist"], a["acted_out_and_standing"],
                      reacted, a["no_fall"]])  # fmt: skip
        data.append({"method": method, **f, **a, "reacted": reacted, "per_kind": per_kind(motions)})
    notes = ["The agent who acts in the clip replays it (drawn from the clip, it cannot fall); the variant drives the other from the clip's first text.",
             "GT: the clips themselves. Acted out & standing: the kind's test on the pair, and the reacting agent did not fall.",
             "Reacted: acted out and standing, and the test fails when the reacting agent is held still in its first pose: the reaction made the difference (a wave or a bow passes on the pinned actor alone)."]  # fmt: skip
    md = write_table(Path(opts.out), "reactive", header, table, "Reactive mode on the library's test clips", notes)
    return {"table": "reactive", "markdown": md, "rows": data}


def reacted_share(row: Motions, actors: list[int]) -> float:
    """Share of reactive episodes whose kind's test passes with nobody fallen and fails once
    the reacting agent (not `actors[i]`) is held still in its first pose."""
    from interagent.evaluation.interaction import acted_out

    ok = []
    for k, p, f, actor in zip(row.kinds, row.positions, row.fell, actors):
        still = p.copy()
        still[:, 1 - actor] = p[:1, 1 - actor]
        ok.append(not f and acted_out(k, p) and not acted_out(k, still))
    return float(np.mean(ok)) if ok else float("nan")


def run_table(name: str, opts: TableOptions) -> dict:
    from interagent.motion.library import MotionLibrary

    if name not in TABLES:
        raise ValueError(f"unknown table {name!r}; tables: {', '.join(TABLES)}")
    lib = MotionLibrary.open_default()
    fn = {"main": main_table, "ablation": ablation_table, "sparsity": sparsity_table, "physics": physics_table, "evaluator": evaluator_table, "interactions": interactions_table, "reactive": reactive_table}[name]
    return fn(lib, opts)
