"""Tracking evaluation: every clip from its first frame to its last, deterministic policy.

A clip succeeds when the pair reaches its last frame without a fall or loss of track and the
mean per-joint position error (both agents, all 15 bodies, all frames) stays under 0.15 m.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from interagent.tracking.env import EnvConfig, TrackingEnv
from interagent.tracking.reference import ReferenceBank

SUCCESS_MPJPE_M = 0.15


def evaluate(model, bank: ReferenceBank, env_cfg: EnvConfig, clips: list[int] | None = None, deterministic: bool = True, seed: int = 0) -> dict:
    """Run each clip once; returns per-clip results and aggregates."""
    clips = list(range(bank.n_clips)) if clips is None else list(clips)
    cfg = replace(env_cfg, random_start=False, push_rate=0.0, num_envs=min(env_cfg.num_envs, len(clips)))
    env = TrackingEnv(bank, cfg, seed=seed)
    results: dict[int, dict] = {}
    for chunk in range(0, len(clips), cfg.num_envs):
        todo = clips[chunk : chunk + cfg.num_envs]
        ids = np.arange(len(todo))
        pad = [todo[i % len(todo)] for i in range(cfg.num_envs)]  # idle envs repeat clips
        env.reset_envs(np.arange(cfg.num_envs), clips=np.array(pad))
        env.pop_finished()
        pending = set(ids.tolist())
        obs = env.observe()
        while pending:
            action = model.act(obs, deterministic=deterministic)
            obs, _, _, _, info = env.step(action.numpy())
            for ep, i in zip(env.pop_finished(), info.get("done_ids", [])):
                if i in pending:
                    pending.discard(i)
                    ep["success"] = (not ep["failed"]) and ep["mpjpe_m"] < SUCCESS_MPJPE_M
                    results[todo[i]] = ep
    per_clip = [results[c] for c in clips]
    ok = [r for r in per_clip if r["success"]]
    return {
        "clips": len(per_clip),
        "success_rate": float(np.mean([r["success"] for r in per_clip])),
        "mpjpe_mm": float(1000 * np.mean([r["mpjpe_m"] for r in ok])) if ok else float("nan"),
        "per_clip": {bank.clip_ids[c]: r for c, r in zip(clips, per_clip)},
    }


def by_kind(bank: ReferenceBank, result: dict) -> dict[str, dict[str, float]]:
    """Per interaction kind: the success rate and the tracked share of the clips (the steps an
    episode lasted over the clip's length: 1 for a clip tracked to its end, less for a fall)."""
    kinds: dict[str, list[tuple[bool, float]]] = {}
    for cid, r in result["per_clip"].items():
        c = bank.clip_ids.index(cid)
        tracked = min(1.0, r["length"] / max(int(bank.length[c]) - 1 - r["start"], 1))
        kinds.setdefault(bank.kinds[c], []).append((r["success"], tracked))
    return {
        "success": {k: float(np.mean([s for s, _ in v])) for k, v in sorted(kinds.items())},
        "tracked": {k: round(float(np.mean([t for _, t in v])), 3) for k, v in sorted(kinds.items())},
    }


def evaluate_splits(checkpoint: str, splits=("train", "test"), clips: int | None = None, motions: str | None = None,
                    kinds: list[str] | None = None) -> dict:  # fmt: skip
    """What `track eval` prints: per split of the motion library (`clips` N spread over it, of
    some kinds only if given) the success rate, MPJPE (None without a success), clip count and
    the success and tracked share per kind; `mpjpe_mm` is the test split's."""
    import math

    from interagent.tracking.policy import load_tracker
    from interagent.tracking.reference import library_bank

    model, env_cfg, meta = load_tracker(checkpoint)
    out = {"checkpoint": checkpoint, "env_steps": meta.get("env_steps")}
    for split in splits:
        bank, _ = library_bank(split, clips, motions, kinds)
        res = evaluate(model, bank, env_cfg)
        per_kind = by_kind(bank, res)
        out[f"success_rate_{split}"] = round(res["success_rate"], 4)
        out[f"mpjpe_mm_{split}"] = None if math.isnan(res["mpjpe_mm"]) else round(res["mpjpe_mm"], 1)
        out[f"clips_{split}"] = res["clips"]
        out[f"success_by_kind_{split}"] = per_kind["success"]
        out[f"tracked_by_kind_{split}"] = per_kind["tracked"]
    if "test" in splits:
        out["mpjpe_mm"] = out["mpjpe_mm_test"]
    return out
