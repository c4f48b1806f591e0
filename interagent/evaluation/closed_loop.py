"""Closed-loop evaluation of an Inter-DiT controller: one episode per prompt text from the
standing start, and the figures of each episode.

The headline figure is **acted out and standing**: the share of episodes where the text's
kind's interaction test passes (`interaction.acted_out`) and nobody falls. Beside it: the fall
rate, how much the pair moves against the library's clips of the kind (`extent_vs_data`; a
pair that stands still never falls), physical metrics, and where the episode started and
ended (the pelvis gap).
"""

from __future__ import annotations

import numpy as np

from interagent.evaluation.interaction import acted_out
from interagent.metrics import body_positions_from_qpos, motion_extent, pelvis_gap, physical_metrics
from interagent.rules import REST_GAP
from interagent.sim import constants as C


def eval_texts(which: str = "held_out", kinds: list[str] | None = None, limit: int | None = None, lib=None) -> list[tuple[str, str]]:
    """(kind, text) of the held-out paraphrases, the val paraphrases (where the handling of new
    wording is chosen) or the training phrasings (`{hand}` texts once per hand), or "val": the
    first text of every val clip of the motion library `lib` (what model choices are made on;
    the texts are training phrasings, the clips unseen). `kinds`
    keeps some kinds (an unknown one is refused by name), `limit` spreads N texts over the kinds."""
    from interagent.motion.texts import HELD_OUT, TRAIN, VAL_PARAPHRASES, filled

    tables = {"held_out": HELD_OUT, "train": TRAIN, "val_paraphrase": VAL_PARAPHRASES}
    if which not in (*tables, "val"):
        raise ValueError(f"texts must be one of {', '.join((*tables, 'val'))}, got {which!r}")
    if which == "val":
        if lib is None:
            raise ValueError("the val texts need the motion library")
        clips = [lib.get(c) for c in lib.clip_ids("val")]
        texts, known = [(c.kind, c.texts[0]) for c in clips], sorted({c.kind for c in clips})
    else:
        texts, known = filled(tables[which]), list(tables[which])
    if kinds:
        unknown = sorted(set(kinds) - set(known))
        if unknown:
            raise ValueError(f"no {which} texts of kind {', '.join(unknown)}; kinds: {', '.join(known)}")
        texts = [(k, t) for k, t in texts if k in kinds]
    if limit and limit < len(texts):
        texts = [texts[i] for i in np.linspace(0, len(texts) - 1, limit).round().astype(int)]
    return texts


def data_reference(lib, kinds, per_kind: int = 20) -> tuple[dict, dict]:
    """Per kind, from the first `per_kind` training clips: the mean motion extent, and the
    median pelvis gap at the start and the end ({"start_m", "end_m"}; None without clips)."""
    extent, gaps = {}, {}
    for kind in sorted(set(kinds)):
        clips = [lib.get(c).qpos() for c in lib.clip_ids("train", kind=kind)[:per_kind]]
        extent[kind] = float(np.mean([motion_extent(q) for q in clips])) if clips else float("nan")
        g = np.median([[pelvis_gap(q[0]), pelvis_gap(q[-1])] for q in clips], axis=0).round(2).tolist() if clips else [None, None]
        gaps[kind] = {"start_m": g[0], "end_m": g[1]}
    return extent, gaps


def start_gap_of(kind: str, start_gap, data_gaps: dict) -> float:
    """Where an episode of `kind` starts: `start_gap` metres, or with "data" the median gap its
    training clips start at (`data_reference`; the rest gap where it has none)."""
    return (data_gaps[kind]["start_m"] or REST_GAP) if start_gap == "data" else float(start_gap)


def episode_figures(kind: str, qpos: np.ndarray, result: dict, data_extent: float) -> dict:
    """The figures of one finished episode (qpos (T, 2, 35), `result` of control.run_episode)."""
    pos = body_positions_from_qpos(qpos)
    phys = physical_metrics(pos)
    fell = bool(result["fell"] or result["unstable"])
    fell_at = [f / C.CONTROL_HZ for f in result["fell_at_step"] if f is not None]
    extent = motion_extent(qpos)
    acted = acted_out(kind, pos)
    return {"kind": kind, "acted_out": acted, "acted_out_and_standing": acted and not fell, "fell": result["fell"],
            "fell_at_s": round(min(fell_at), 2) if fell_at else None, "unstable": result["unstable"], "rtf": result["rtf"],
            "extent_rad": round(extent, 3), "extent_vs_data": round(extent / data_extent, 3),
            "start_gap_m": round(pelvis_gap(qpos[0]), 2), "end_gap_m": round(pelvis_gap(qpos[-1]), 2),
            **({"guard_taken": int(sum(result["guard_taken"]))} if result.get("guard_taken") is not None else {}),
            **({"guard_caught": [list(c) for c in result["guard_caught"]]} if result.get("guard_caught") is not None else {}),
            **(lead_in_figures(kind, pos, result["lead_in"]) if result.get("lead_in") is not None else {}),
            **{k: round(v, 2) for k, v in phys.items() if k != "frames"}}  # fmt: skip


def lead_in_figures(kind: str, pos: np.ndarray, lead: dict) -> dict:
    """An episode's lead-in (`lead_in.LeadIn`'s record of its clip) and whether the kind's test
    already passes on its frames alone (`acted_out_in_lead_in`): what the tracker's start of the
    clip did, before the model drove."""
    frames = int(round(lead["seconds"] * C.CONTROL_HZ))
    return {"lead_in": lead, "acted_out_in_lead_in": bool(acted_out(kind, pos[:frames]))}


def push_of(mps: float, at_s: float, agent: int = 0) -> list[tuple]:
    """A `Job`'s pushes for one sideways shove of `mps` m/s at `at_s` seconds (none for 0): the
    pelvis of `agent` pushed along +y, across the line the pair starts on (the studio's push
    at `mps` / 1.2 of its strength)."""
    return [(int(round(at_s * C.CONTROL_HZ)), agent, np.array([0.0, float(mps), 0.0]))] if mps > 0 else []


def run_episodes(controller, texts: list[tuple[str, str]], seconds: float, start_gap, lib, seed: int = 0, progress: bool = True,
                 keep_qpos: bool = False, pushes: list | None = None) -> dict:  # fmt: skip
    """One episode per (kind, text) with a `BatchedController` (`controller.n` at a time),
    each from the rest pose `start_gap` m apart (a number, or 'data': each kind where its
    training clips start), every one with sampling seed `seed` and the same `pushes` (see
    `push_of`). Returns the per-episode figures (`episodes_detail`; with `keep_qpos` each also
    holds its qpos), the summary (`summarise`) and the data's reference figures."""
    from interagent.batched_control import Job, run_jobs

    data_extent, data_gaps = data_reference(lib, [k for k, _ in texts])
    jobs = [Job(text, start_gap_of(kind, start_gap, data_gaps), seed, pushes=list(pushes or [])) for kind, text in texts]
    per = []
    for (kind, text), res in zip(texts, run_jobs(controller, jobs, seconds, progress=progress, desc="episodes")):
        fig = dict(text=text, **episode_figures(kind, res["qpos"].astype(np.float64), res, data_extent[kind]))
        if keep_qpos:
            fig["qpos"] = res["qpos"]
        per.append(fig)
    return {**summarise(per), "data_gaps": data_gaps, "episodes_detail": per}


def evaluate_closed_loop(build, which: str = "held_out", kinds: list[str] | None = None, limit: int | None = None, seconds: float = 10.0,
                         start_gap: float | str = REST_GAP, pairs: int = 32, seed: int = 0, progress: bool = True, push_mps: float = 0.0,
                         push_at_s: float = 2.0, keep_qpos: bool = False) -> dict:  # fmt: skip
    """What `dit eval` prints: one episode from the standing start per text of `eval_texts`,
    run `pairs` at a time by the `BatchedController` `build(pairs)` makes (its checkpoint's
    step and its sampler's settings are reported), with the figures of `run_episodes` (each
    episode's qpos too with `keep_qpos`); with `push_mps`, agent 0 is shoved sideways at
    `push_at_s` in every episode."""
    from interagent.motion.library import MotionLibrary

    lib = MotionLibrary.open_default()
    texts = eval_texts(which, kinds, limit, lib)
    controller = build(min(pairs, len(texts)))
    res = run_episodes(controller, texts, seconds, start_gap, lib, seed=seed, progress=progress, keep_qpos=keep_qpos, pushes=push_of(push_mps, push_at_s))
    return {"step": controller.checkpoint_meta.get("step"), "texts": which, "seconds": seconds, "guidance": controller.guidance,
            "rescale": controller.rescale, "guidance_interval": list(controller.guidance_interval), "start_gap": start_gap,
            "steps": getattr(controller, "steps", None), "last_level": getattr(controller, "last_level", None),
            "onset": list(getattr(controller, "onset", ())) or None,
            "execution": getattr(controller, "execution", None), "temperature": getattr(controller, "temperature", None),
            "follow_share": getattr(controller, "follow_share", None) if getattr(controller, "execution", None) == "blended" else None,
            "text_snap": getattr(controller, "text_snap", False),
            "lead_in_s": lead.seconds if (lead := getattr(controller, "lead_in", None)) is not None else 0.0, "guard": getattr(getattr(controller, "planner", None), "guard", None) is not None,
            "push": {"mps": push_mps, "at_s": push_at_s, "agent": 0} if push_mps > 0 else None, **res}  # fmt: skip


def summarise(per: list[dict]) -> dict:
    """Overall and per-kind rates of a list of `episode_figures`."""
    if not per:
        raise ValueError("no episodes to summarise")
    rate = lambda rows, key: round(float(np.mean([bool(r[key]) for r in rows])), 3)  # noqa: E731
    falls = [bool(r["fell"] or r["unstable"]) for r in per]
    kinds = {}
    for r in per:
        kinds.setdefault(r["kind"], []).append(r)
    fall_times = [r["fell_at_s"] for r in per if r["fell_at_s"] is not None]
    mean = lambda key: round(float(np.mean([r[key] for r in per])), 3)  # noqa: E731
    return {
        "episodes": len(per),
        "acted_out_and_standing": rate(per, "acted_out_and_standing"),
        "acted_out": rate(per, "acted_out"),
        "no_fall_rate": round(1 - float(np.mean(falls)), 3),
        "fall_rate": round(float(np.mean(falls)), 3),
        "mean_fell_at_s": round(float(np.mean(fall_times)), 2) if fall_times else None,
        **{f"mean_{k}": mean(k) for k in ("extent_vs_data", "extent_rad", "rtf", "floating_mm", "skating_mm", "jerk", "penetration_mm")},
        **({"guarded_share": round(float(np.mean([r["guard_taken"] > 0 for r in per])), 3)} if all("guard_taken" in r for r in per) else {}),
        **({"acted_out_in_lead_in": rate(per, "acted_out_in_lead_in")} if all("acted_out_in_lead_in" in r for r in per) else {}),
        "per_kind": {k: {"episodes": len(v), "acted_out_and_standing": rate(v, "acted_out_and_standing"), "acted_out": rate(v, "acted_out"),
                         "no_fall_rate": round(1 - float(np.mean([bool(r["fell"] or r["unstable"]) for r in v])), 3)}
                     for k, v in sorted(kinds.items())},  # fmt: skip
    }


def pooled_seeds(results: list[dict], seeds: list[int]) -> dict:
    """`evaluate_closed_loop` results of the same episodes with different sampling seeds as one:
    every episode of every seed summarised together (`summarise`: the overall and per-kind
    rates), each seed's headline rates, and their mean and range (51 val episodes move acted out
    and standing by up to 0.15 between seeds: rank models on several)."""
    if not results or len(results) != len(seeds):
        raise ValueError("one result per seed is needed")
    heads = ("acted_out_and_standing", "acted_out", "no_fall_rate")
    per_seed = [{"seed": s, **{k: r[k] for k in heads}} for s, r in zip(seeds, results)]
    episodes = [dict(e, seed=s) for s, r in zip(seeds, results) for e in r["episodes_detail"]]
    pooled = summarise(episodes)
    settings = {k: v for k, v in results[0].items() if k not in pooled and k != "episodes_detail"}  # the run's settings: what is not a rate
    spread = {k: [min(p[k] for p in per_seed), max(p[k] for p in per_seed)] for k in heads}
    return {**settings, "seeds": seeds, "per_seed": per_seed, "seed_range": spread, **pooled, "episodes_detail": episodes}
