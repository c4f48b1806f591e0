"""Where a closed-loop episode's IG attention goes: the share of the kept weight on the
partner's torso, arms and legs (the studio's plot, `sig_edges.part_shares`), per kind of
prompt, so that "the plot shifts to the arms in a handshake and to the legs in a kick" is a
figure, not an impression.

Each episode runs in the studio's own single-pair `Controller` from the kind's start gap; its
per-step attention is read as the studio reads it (mean over heads, both agents' edges), the
steps the tracker holds the pair (no sampling, no attention) left out. A kind's share is the
mean over its episodes' sampled steps, and its lift is that share over the part's share under
attention that does not select (`sig_edges.UNIFORM_SHARES`: 0.2 / 0.4 / 0.4); `contrast` is
each part's share in one kind minus its mean share over every kind measured.
"""

from __future__ import annotations

import numpy as np

from interagent.sig_edges import BODY_PARTS, UNIFORM_SHARES, part_shares
from interagent.sim import constants as C

LAYERS = ("window", "history")


def episode_shares(attention: list, layer: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """An episode's per-step attention -> (steps, 3) part shares and the (steps,) mask of the
    steps that sampled (a held step records zeros)."""
    att = np.asarray(attention, dtype=np.float32)
    sampled = att.reshape(len(att), -1).sum(1) > 0
    return part_shares(att, layer), sampled


def per_second(shares: np.ndarray, sampled: np.ndarray, seconds: float) -> list[dict]:
    """Mean share of each part within each whole second of the episode (None: nothing sampled)."""
    out = []
    for s in range(int(seconds)):
        rows = slice(s * C.CONTROL_HZ, (s + 1) * C.CONTROL_HZ)
        keep = sampled[rows]
        out.append({p: round(float(shares[rows][keep, k].mean()), 3) for k, p in enumerate(BODY_PARTS)} if keep.any() else None)
    return out


def attention_by_kind(controller, texts: list[tuple[str, str]], seeds: list[int], seconds: float, start_gap, lib) -> dict:
    """Run every (kind, text) once per seed from `start_gap` (metres, or "data": each kind's
    own, `closed_loop.start_gap_of`) and report, per kind and IG layer, the mean part shares, their lift over uniform, the
    per-second course and whether the episodes acted out their kind standing."""
    from interagent.control import run_episode
    from interagent.evaluation.closed_loop import data_reference, episode_figures, start_gap_of

    extent, data_gaps = data_reference(lib, [k for k, _ in texts])
    episodes = []
    for seed in seeds:
        for kind, text in texts:
            controller.seed = seed
            controller.reset(start_gap=start_gap_of(kind, start_gap, data_gaps))
            result = run_episode(controller, text, seconds)
            qpos = np.asarray(controller.episode.qpos, dtype=np.float64)
            fig = episode_figures(kind, qpos, result, extent[kind])
            ep = {"kind": kind, "text": text, "seed": seed, "acted_out_and_standing": fig["acted_out_and_standing"], "fell": fig["fell"]}
            for layer, name in enumerate(LAYERS):
                shares, sampled = episode_shares(controller.episode.attention, layer)
                ep[name] = {"shares": shares[sampled].mean(0) if sampled.any() else None,
                            "per_second": per_second(shares, sampled, seconds)}  # fmt: skip
            episodes.append(ep)
    kinds = list(dict.fromkeys(k for k, _ in texts))
    out: dict = {"layers": {}, "uniform": UNIFORM_SHARES}
    for name in LAYERS:
        means = {}
        for kind in kinds:
            rows = [e[name]["shares"] for e in episodes if e["kind"] == kind and e[name]["shares"] is not None]
            means[kind] = np.mean(rows, 0) if rows else None
        measured = [m for m in means.values() if m is not None]
        overall = np.mean(measured, 0) if measured else None
        per_kind = {}
        for kind in kinds:
            m = means[kind]
            eps = [e for e in episodes if e["kind"] == kind]
            per_kind[kind] = {
                "episodes": len(eps),
                "acted_out_and_standing": round(float(np.mean([e["acted_out_and_standing"] for e in eps])), 3),
                "shares": None if m is None else {p: round(float(m[k]), 3) for k, p in enumerate(BODY_PARTS)},
                "lift": None if m is None else {p: round(float(m[k] / UNIFORM_SHARES[p]), 3) for k, p in enumerate(BODY_PARTS)},
                "contrast": None if m is None else {p: round(float(m[k] - overall[k]), 3) for k, p in enumerate(BODY_PARTS)},
                "per_second": _mean_course([e[name]["per_second"] for e in eps]),
            }  # fmt: skip
        out["layers"][name] = per_kind
    return out


def _mean_course(courses: list[list]) -> list:
    """The per-second shares averaged over episodes (a second no episode sampled in: None)."""
    out = []
    for s in range(len(courses[0]) if courses else 0):
        rows = [c[s] for c in courses if c[s] is not None]
        out.append({p: round(float(np.mean([r[p] for r in rows])), 3) for p in BODY_PARTS} if rows else None)
    return out
