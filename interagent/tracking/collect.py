"""State-action dataset from noisy tracker rollouts (paper, "Data collection").

For each clip the tracker runs from the first frame with Gaussian action noise
(sigma = 0.01 in the policy's action units) and we record the *noisy* states with the
*clean* actions pi(s_t, s_ref): the PD targets the noiseless policy asks for in the state it
is actually in.

Beyond the paper: `noise` may hold several levels, used in turn by a clip's attempts, and
`noise_rho` makes the noise temporally correlated (AR(1): n_t = rho n_{t-1} + sqrt(1 - rho^2)
sigma eps_t, same per-step std). sigma = 0.01 moves the PD targets by 0.0025 rad, far below
the action error of a learnt Inter-DiT (~0.04 rad); larger, slower noise pushes the tracker
off its nominal path and records its corrections there (DART, Laskey et al. 2017), the states
a closed-loop policy drifts into.

Also beyond the paper: with `hold_until_s` a rollout goes on after its clip ends, the
reference holding the clip's last frame (the pair settles and stands), until the rollout is
that long. Our clips last 2.5-8 s; without the hold the data never shows what follows an
interaction, which every closed-loop episode longer than its clip (a 10 s evaluation, a
studio session) reaches. A rollout is kept when it succeeds (no fall, mean joint error under 0.15 m);
each clip gets `rollouts` kept rollouts out of at most `max_tries` attempts, and clips that
never succeed are reported.

Closed-loop data (DAgger, with `driver`): an Inter-DiT checkpoint drives the pair in turns
with the tracker, from the clip's start, prompted with one of the clip's texts. Every frame
is labelled with the tracker's clean target in the state the pair is in, whoever drives, and
`driver` (F,) records who executed each frame's action (1: Inter-DiT). So the data holds the
states Inter-DiT drifts into and the tracker's way back from them; training windows are
anchored where the tracker executed the window's actions, so that the window's states follow
from its actions (model.data.WindowSampler). A driven rollout is kept when nobody fell and the
tracker never lost the reference (its mean error may reach twice the success threshold).

Perturbed data (`push_share`): in that share of the rollouts one agent is shoved once, its
pelvis given 0.3-0.9 m/s on the floor plane 1-6 s in, and the tracker's recovery is recorded
(meta `push`: [frame, agent, vx, vy, vz]); only rollouts it recovers from are kept.

Output folder: `shard_XXXX.npz` (qpos (F, 2, 35), qvel (F, 2, 34), target (F, 2, 28) clean PD
targets in radians, driver (F,) uint8, offsets, meta per rollout: clip id, kind, split, texts,
try) and
`manifest.json` (config, seed, tracker checkpoint hash, counts per kind). Shards are written
one by one; a rerun skips the shards that exist, so an interrupted collection resumes.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class CollectConfig:
    rollouts: int = 8
    """Successful rollouts kept per clip."""
    max_tries: int = 24
    """Attempts per clip before giving up on it."""
    noise: tuple[float, ...] = (0.01, 0.1, 0.2)
    """Std of the Gaussian action noise, in the policy's action units; attempt k of a clip uses
    level k mod len(noise) (the paper: 0.01 alone)."""
    noise_rho: float = 0.9
    """Step-to-step correlation of the noise (the paper: 0, white)."""
    hold_until_s: float = 10.0
    """Rollouts go on, the reference holding the clip's last frame, until they last this long
    (the paper: 0, they end with the clip)."""
    clips_per_shard: int = 16
    envs: int = 64
    seed: int = 0
    driver: str = ""
    """An Inter-DiT checkpoint that drives the pair in turns with the tracker (closed-loop data,
    DAgger: Ross et al. 2011): "" for the tracker alone."""
    drive_s: tuple[float, float] = (0.5, 2.0)
    """With a driver: each turn, Inter-DiT's or the tracker's, lasts a length drawn uniformly
    from this range of seconds; a rollout starts with either."""
    push_share: float = 0.0
    """Share of rollouts in which one agent is shoved once (perturbed data, as PDP does), at a
    random time 1-6 s in, sideways or any way on the floor plane."""
    push_mps: tuple[float, float] = (0.3, 0.9)
    """Speed range of a shove, m/s added to the pelvis."""


def file_hash(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def ar1_step(state: np.ndarray, rho: float, rng: np.random.Generator) -> np.ndarray:
    """Unit-variance AR(1) noise: n_t = rho n_{t-1} + sqrt(1 - rho^2) eps_t (rho = 0: white)."""
    return rho * state + np.sqrt(1.0 - rho**2) * rng.standard_normal(state.shape)


def with_hold(clip, until_s: float):
    """The clip with its last frame repeated until it lasts `until_s` seconds (unchanged if it
    is already that long): finite-difference velocities are zero in the hold."""
    from interagent.motion.clip import MotionClip

    extra = int(round(until_s * clip.fps)) - clip.num_frames
    if extra <= 0:
        return clip
    pad = lambda x: np.concatenate([x, np.repeat(x[-1:], extra, 0)])  # noqa: E731
    return MotionClip(clip.clip_id, clip.kind, clip.texts, pad(clip.root_pos), pad(clip.root_quat), pad(clip.dof), clip.fps,
                      dict(clip.params, hold_from_frame=clip.num_frames))  # fmt: skip


def rollout_clips(model, env_cfg, clips, cfg: CollectConfig, seed: int) -> tuple[list[dict], dict[str, int]]:
    """Run the clips (MotionClip list) until each has `rollouts` successes or `max_tries` attempts."""
    import torch

    from interagent.tracking.env import TrackingEnv
    from interagent.tracking.evaluate import SUCCESS_MPJPE_M
    from interagent.tracking.reference import ReferenceBank

    clips = [with_hold(c, cfg.hold_until_s) for c in clips]
    bank = ReferenceBank.from_clips(clips)
    n_envs = min(cfg.envs, cfg.max_tries * len(clips))
    env = TrackingEnv(bank, replace(env_cfg, num_envs=n_envs, random_start=False), seed=seed)
    rng = np.random.default_rng(seed)
    kept: dict[int, list[dict]] = {c: [] for c in range(len(clips))}
    tries = {c: 0 for c in range(len(clips))}

    def next_clip() -> int:
        open_ = [c for c in kept if len(kept[c]) < cfg.rollouts and tries[c] < cfg.max_tries]
        return min(open_, key=lambda c: (len(kept[c]) + sum(1 for e in slot if e == c), tries[c])) if open_ else -1

    slot = np.full(n_envs, -1)
    rec = [None] * n_envs
    levels = np.atleast_1d(np.asarray(cfg.noise, dtype=np.float64))
    sigma = np.zeros((n_envs, 1, 1))
    state = np.zeros((n_envs, 2, 28))
    rho = float(cfg.noise_rho)

    planner = _driver_planner(cfg.driver, n_envs) if cfg.driver else None
    driving = np.zeros(n_envs, bool)
    turn_left = np.zeros(n_envs, np.int64)
    turn = lambda k: rng.integers(int(round(cfg.drive_s[0] * 30)), int(round(cfg.drive_s[1] * 30)) + 1, size=k)  # noqa: E731

    push_at = np.full(n_envs, -1)
    push_v = np.zeros((n_envs, 3))
    push_agent = np.zeros(n_envs, np.int64)

    def start(i: int) -> None:
        c = next_clip()
        slot[i] = c
        if c >= 0 and cfg.push_share > 0:
            pushed = rng.random() < cfg.push_share
            push_at[i] = rng.integers(30, 181) if pushed else -1
            angle, speed = rng.uniform(0, 2 * np.pi), rng.uniform(*cfg.push_mps)
            push_v[i] = speed * np.cos(angle), speed * np.sin(angle), 0.0
            push_agent[i] = rng.integers(2)
        if c >= 0:
            sigma[i] = levels[tries[c] % levels.size]
            state[i] = rng.standard_normal((2, 28))
            tries[c] += 1
            env.reset_envs(np.array([i]), clips=np.array([c]))
            rec[i] = {"qpos": [], "qvel": [], "target": [], "driver": [], "try": tries[c], "noise": float(sigma[i, 0, 0]),
                      "push": [int(push_at[i]), int(push_agent[i]), *push_v[i].round(3).tolist()] if push_at[i] >= 0 else None}
            if planner is not None:
                text = clips[c].texts[tries[c] % len(clips[c].texts)]
                planner.reset_rows([i], env.qpos[i : i + 1, env.qpos_idx], env.qvel[i : i + 1, env.qvel_idx], [text], [seed * 1009 + tries[c]])
                driving[i], turn_left[i] = rng.random() < 0.5, turn(1)[0]

    env.pop_finished()
    for i in range(n_envs):
        start(i)
    obs = env.observe()
    while (slot >= 0).any():
        with torch.no_grad():
            clean = model.act(obs, deterministic=True).numpy().astype(np.float64)
        state = ar1_step(state, rho, rng)
        noisy = clean + sigma * state
        qpos, qvel, target = env.qpos[:, env.qpos_idx].copy(), env.qvel[:, env.qvel_idx].copy(), env.targets(clean)
        drive = np.flatnonzero(driving & (slot >= 0)) if planner is not None else np.zeros(0, np.int64)
        if len(drive):  # Inter-DiT's PD targets, as the tracker's residual action units
            ref = env.bank.qpos[env.bank.frame(env.clip[drive], env.t[drive] + 1)][..., 7:]
            noisy[drive] = (np.clip(planner.targets(drive, 0), env.dof_lo, env.dof_hi) - ref) / env.cfg.action_scale
        for i in np.flatnonzero(slot >= 0):
            rec[i]["qpos"].append(qpos[i])
            rec[i]["qvel"].append(qvel[i])
            rec[i]["target"].append(target[i])
            rec[i]["driver"].append(bool(driving[i]))
        for i in np.flatnonzero((push_at >= 0) & (env.t - env.t0 == push_at) & (slot >= 0)):  # a shove before this step
            qv = env.qvel[i]
            qv[env.qvel_idx[push_agent[i]][:3]] += push_v[i]
            env.qvel[i] = qv
        obs, _, _, _, info = env.step(noisy)
        if planner is not None:
            planner.remember(env.qpos[:, env.qpos_idx], env.qvel[:, env.qvel_idx])
            turn_left -= 1
            switch = turn_left <= 0
            driving[switch] = ~driving[switch]
            turn_left[switch] = turn(int(switch.sum()))
            planner.plan_pos[switch] = planner.execute  # a new turn of Inter-DiT plans afresh
        for ep, i in zip(env.pop_finished(), info.get("done_ids", [])):
            c = slot[i]
            if c < 0:
                continue
            limit = SUCCESS_MPJPE_M * (2 if any(rec[i]["driver"]) else 1)
            if not ep["failed"] and ep["mpjpe_m"] < limit and len(kept[c]) < cfg.rollouts:
                kept[c].append({k: np.asarray(v, dtype=np.float32) for k, v in rec[i].items() if k in ("qpos", "qvel", "target")}
                              | {"driver": np.asarray(rec[i]["driver"], dtype=np.uint8), "try": rec[i]["try"], "noise": rec[i]["noise"], "push": rec[i]["push"]})
            start(i)
        obs = env.observe()
    out = []
    for c, eps in kept.items():
        for k, ep in enumerate(eps):
            out.append(dict(ep, clip_id=clips[c].clip_id, kind=clips[c].kind, texts=clips[c].texts, rollout=k,
                            hold_from_frame=clips[c].params.get("hold_from_frame")))  # fmt: skip
    return out, {clips[c].clip_id: tries[c] for c in kept}


def _driver_planner(path: str, rows: int):
    """Inter-DiT's batched sampler (batched_control.Planner) for the driving turns."""
    from interagent.batched_control import Planner
    from interagent.model.text import make_text_encoder
    from interagent.model.train import load_inter_dit

    model, norms, _ = load_inter_dit(path)
    return Planner(model, norms, make_text_encoder(model.cfg.text_encoder), rows)


def _shard_job(job) -> dict:
    shard, clip_ids, split_of, ckpt, motions, cfg, out_dir = job
    import torch

    from interagent.cli import load_tracker
    from interagent.motion.dataset import MotionLibrary

    torch.set_num_threads(1)
    path = Path(out_dir) / f"shard_{shard:04d}.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            return json.loads(bytes(z["summary"]).decode())
    model, env_cfg, _ = load_tracker(ckpt)
    env_cfg = replace(env_cfg, threads=1)
    lib = MotionLibrary.open(motions) if motions else MotionLibrary.open_default()
    clips = [lib.get(c) for c in clip_ids]
    rollouts, tries = rollout_clips(model, env_cfg, clips, cfg, seed=cfg.seed * 100_003 + shard)
    counts = {c: 0 for c in clip_ids}
    for r in rollouts:
        counts[r["clip_id"]] += 1
    summary = {"shard": shard, "tries": tries, "kept": counts}
    write_shard(path, rollouts, split_of, summary)
    return summary


def write_shard(path: Path, rollouts: list[dict], split_of: dict[str, str], summary: dict | None = None) -> None:
    """One shard file (see the module docstring), written atomically."""
    offsets = np.cumsum([0] + [len(r["qpos"]) for r in rollouts])
    cat = lambda k, w: np.concatenate([r[k] for r in rollouts]) if rollouts else np.zeros((0, 2, w), np.float32)  # noqa: E731
    meta = [{"clip_id": r["clip_id"], "kind": r["kind"], "split": split_of[r["clip_id"]], "texts": r["texts"],
             "rollout": r["rollout"], "try": r["try"], "noise": r.get("noise"), "push": r.get("push"),
             "hold_from_frame": r.get("hold_from_frame")} for r in rollouts]  # fmt: skip
    tmp = path.with_name(path.name + ".tmp.npz")
    driver = np.concatenate([r.get("driver", np.zeros(len(r["qpos"]), np.uint8)) for r in rollouts]) if rollouts else np.zeros(0, np.uint8)
    np.savez(tmp, qpos=cat("qpos", 35), qvel=cat("qvel", 34), target=cat("target", 28), driver=driver, offsets=offsets,
             meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), summary=np.frombuffer(json.dumps(summary or {}).encode(), np.uint8))  # fmt: skip
    tmp.rename(path)


def tracker_library(checkpoint_path: str | Path):
    """The motion library a tracker learnt (its data version under data/motions), whichever
    version is newest: a collection's default, so a tracker rolls out the clips it tracks."""
    from interagent import checkpoint
    from interagent.motion.dataset import MotionLibrary
    from interagent.tracking.ppo import KIND

    version = checkpoint.load(checkpoint_path, KIND, hint="interagent track train")[1].get("data_version")
    return MotionLibrary.open_version(version) if version else MotionLibrary.open_default()


def collect(checkpoint_path: str, out_dir: str | Path, cfg: CollectConfig = CollectConfig(), splits=("train", "val", "test"),
            motions: str | None = None, workers: int = 2, limit: int | None = None, progress: bool = True) -> dict:
    from interagent.motion.dataset import MotionLibrary

    lib = MotionLibrary.open(motions) if motions else tracker_library(checkpoint_path)
    motions = str(lib.path)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ids, split_of = [], {}
    for s in splits:
        chosen = lib.clip_ids(s)
        if limit and limit < len(chosen):  # spread evenly over the split (and so over the kinds)
            chosen = [chosen[i] for i in np.unique(np.linspace(0, len(chosen) - 1, limit).round().astype(int))]
        ids += chosen
        split_of.update({c: s for c in chosen})
    digest = file_hash(checkpoint_path)
    manifest_path = out_dir / "manifest.json"
    if manifest_path.is_file():
        old = json.loads(manifest_path.read_text())
        # compared as JSON holds it (the noise levels come back as a list)
        if old.get("tracker_hash") != digest or old.get("config") != json.loads(json.dumps(asdict(cfg))):
            raise ValueError(f"{out_dir} holds a collection from another tracker or config; choose a new --out")
    header = {"tracker": str(checkpoint_path), "tracker_hash": digest, "config": asdict(cfg), "motions": lib.manifest["version"], "seed": cfg.seed}
    manifest_path.write_text(json.dumps(dict(header, complete=False), indent=1))
    jobs = [(k, ids[i : i + cfg.clips_per_shard], split_of, str(checkpoint_path), motions, cfg, str(out_dir))
            for k, i in enumerate(range(0, len(ids), cfg.clips_per_shard))]  # fmt: skip
    start, summaries = time.time(), []
    with multiprocessing.get_context("spawn").Pool(max(1, workers)) as pool:  # spawned: see motion.dataset.build_dataset
        for k, s in enumerate(pool.imap(_shard_job, jobs)):
            summaries.append(s)
            if progress:
                print(f"\rshard {k + 1}/{len(jobs)} ({time.time() - start:.0f} s)", end="", file=sys.stderr)
    if progress:
        print(file=sys.stderr)
    kept = {c: n for s in summaries for c, n in s["kept"].items()}
    tries = {c: n for s in summaries for c, n in s["tries"].items()}
    kinds: dict[str, dict] = {}
    for c, n in kept.items():
        k = kinds.setdefault(c.rsplit("_", 1)[0], {"clips": 0, "complete": 0, "rollouts": 0})
        k["clips"] += 1
        k["complete"] += int(n >= cfg.rollouts)
        k["rollouts"] += n
    manifest = dict(header, complete=True, clips=len(kept), rollouts=int(sum(kept.values())),
                    frames=None, clips_never_succeeded=sorted(c for c, n in kept.items() if n == 0),
                    clips_incomplete=sorted(c for c, n in kept.items() if 0 < n < cfg.rollouts),
                    mean_tries=float(np.mean(list(tries.values()))), kinds=kinds, seconds=round(time.time() - start, 1))  # fmt: skip
    manifest["frames"] = int(sum(int(np.load(p)["offsets"][-1]) for p in sorted(out_dir.glob("shard_*.npz")) if not p.name.endswith(".tmp.npz")))
    manifest_path.write_text(json.dumps(manifest, indent=1))
    return manifest
