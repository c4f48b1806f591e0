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
tracker never lost the reference (its mean error may reach twice the success threshold); with
`failed_prefix_s` a failed one keeps its frames up to that long before it failed.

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

import json
import multiprocessing
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from interagent.rules import DEFAULT_FOLLOW_SHARE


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
    driver_execution: str = "actions"
    """How the driver's windows drive the pair (rules.EXECUTIONS): its actions, or blended with
    the tracker's on the legs (`driver_follow_share`), as the closed loop it stands for runs."""
    driver_follow_share: float = DEFAULT_FOLLOW_SHARE
    drive_s: tuple[float, float] = (0.5, 2.0)
    """With a driver: each turn, Inter-DiT's or the tracker's, lasts a length drawn uniformly
    from this range of seconds; a rollout starts with either."""
    driver_first: bool = False
    """With a driver: every rollout starts with Inter-DiT's turn, so its first states are the ones
    the closed loop opens a prompt with (the onset sampler's, where the driver has one), not the
    tracker's start of the clip."""
    push_share: float = 0.0
    """Share of rollouts in which one agent is shoved once (perturbed data, as PDP does), at a
    random time 1-6 s in, sideways or any way on the floor plane."""
    push_mps: tuple[float, float] = (0.3, 0.9)
    """Speed range of a shove, m/s added to the pelvis."""
    warp: bool = False
    """With a driver, the reference's clock waits for the pair during the driver's turns
    (`TrackingEnv.warp`): where the driver walks slower than its clip, the tracker takes over
    from the clip's frame nearest where the pair stands, and runs the clip at its own pace from
    there, instead of from a clip that has walked on (an approach the driver shuffles through
    is lost past the drift limit otherwise)."""
    failed_prefix_s: float = 0.0
    """With a driver, a failed attempt (a fall, or the tracker lost the reference) is kept up to
    this many seconds before it ended, if at least `MIN_PREFIX_S` remain (meta `failed`):
    where Inter-DiT drives the pair into trouble is what the next model most needs labelled,
    and those are the attempts a success-only collection drops. 0: dropped."""


MIN_PREFIX_S = 2.0
"""The shortest prefix of a failed attempt that is kept."""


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
    return _Collection(model, env_cfg, clips, cfg, seed).run()


class _Collection:
    """The state of `rollout_clips`: per env the clip it rolls out (-1: none left), the record
    of its attempt, its noise level and AR(1) noise state, its shove, and with a driver whose
    turn it is; per clip the kept rollouts and the attempts."""

    def __init__(self, model, env_cfg, clips, cfg: CollectConfig, seed: int):
        from interagent.tracking.env import TrackingEnv
        from interagent.tracking.reference import ReferenceBank

        self.model, self.cfg, self.seed = model, cfg, seed
        self.clips = [with_hold(c, cfg.hold_until_s) for c in clips]
        bank = ReferenceBank.from_clips(self.clips)
        n = self.n_envs = min(cfg.envs, cfg.max_tries * len(self.clips))
        self.env = TrackingEnv(bank, replace(env_cfg, num_envs=n, random_start=False), seed=seed)
        self.rng = np.random.default_rng(seed)
        self.kept: dict[int, list[dict]] = {c: [] for c in range(len(self.clips))}
        self.prefixes: dict[int, list[dict]] = {c: [] for c in range(len(self.clips))}  # failed attempts' prefixes (failed_prefix_s)
        self.tries = {c: 0 for c in range(len(self.clips))}
        self.slot, self.rec = np.full(n, -1), [None] * n
        self.levels = np.atleast_1d(np.asarray(cfg.noise, dtype=np.float64))
        self.sigma, self.state = np.zeros((n, 1, 1)), np.zeros((n, 2, 28))
        self.planner = _driver_planner(cfg.driver, n, cfg.driver_execution, cfg.driver_follow_share) if cfg.driver else None
        self.driving, self.turn_left = np.zeros(n, bool), np.zeros(n, np.int64)
        self.push_at, self.push_v, self.push_agent = np.full(n, -1), np.zeros((n, 3)), np.zeros(n, np.int64)

    def turn(self, k: int) -> np.ndarray:
        """Lengths (control steps) of k driving turns."""
        lo, hi = self.cfg.drive_s
        return self.rng.integers(int(round(lo * 30)), int(round(hi * 30)) + 1, size=k)

    def next_clip(self) -> int:
        """The open clip with the fewest kept and running rollouts, then the fewest attempts; -1 if none."""
        kept, tries = self.kept, self.tries
        open_ = [c for c in kept if len(kept[c]) < self.cfg.rollouts and tries[c] < self.cfg.max_tries]
        return min(open_, key=lambda c: (len(kept[c]) + sum(1 for e in self.slot if e == c), tries[c])) if open_ else -1

    def start(self, i: int) -> None:
        """Env i's next attempt: its clip, shove, noise level and state, and driver's turn."""
        cfg, rng, env = self.cfg, self.rng, self.env
        c = self.next_clip()
        self.slot[i] = c
        if c >= 0 and cfg.push_share > 0:
            pushed = rng.random() < cfg.push_share
            self.push_at[i] = rng.integers(30, 181) if pushed else -1
            angle, speed = rng.uniform(0, 2 * np.pi), rng.uniform(*cfg.push_mps)
            self.push_v[i] = speed * np.cos(angle), speed * np.sin(angle), 0.0
            self.push_agent[i] = rng.integers(2)
        if c < 0:
            return
        self.sigma[i] = self.levels[self.tries[c] % self.levels.size]
        self.state[i] = rng.standard_normal((2, 28))
        self.tries[c] += 1
        env.reset_envs(np.array([i]), clips=np.array([c]))
        push = [int(self.push_at[i]), int(self.push_agent[i]), *self.push_v[i].round(3).tolist()] if self.push_at[i] >= 0 else None
        self.rec[i] = {"qpos": [], "qvel": [], "target": [], "driver": [], "try": self.tries[c], "noise": float(self.sigma[i, 0, 0]), "push": push}
        if self.planner is not None:
            texts = self.clips[c].texts
            qpos, qvel = env.qpos[i : i + 1, env.qpos_idx], env.qvel[i : i + 1, env.qvel_idx]
            self.planner.reset_rows([i], qpos, qvel, [texts[self.tries[c] % len(texts)]], [self.seed * 1009 + self.tries[c]])
            first = rng.random() < 0.5  # drawn either way, so the other draws stay as they were
            self.driving[i], self.turn_left[i] = first or self.cfg.driver_first, self.turn(1)[0]

    def run(self) -> tuple[list[dict], dict[str, int]]:
        import torch

        env = self.env
        env.pop_finished()
        for i in range(self.n_envs):
            self.start(i)
        obs = env.observe()
        while (self.slot >= 0).any():
            with torch.no_grad():
                clean = self.model.act(obs, deterministic=True).numpy().astype(np.float64)
            obs, _, _, _, info = env.step(self.actions(clean))
            self.after_step(info)
            obs = env.observe()
        return self.results()

    def actions(self, clean: np.ndarray) -> np.ndarray:
        """The step's actions (the tracker's with noise, or the driver's), with the states and
        clean targets recorded and the shoves due applied."""
        env, running = self.env, self.slot >= 0
        self.state = ar1_step(self.state, float(self.cfg.noise_rho), self.rng)
        noisy = clean + self.sigma * self.state
        qpos, qvel, target = env.qpos[:, env.qpos_idx].copy(), env.qvel[:, env.qvel_idx].copy(), env.targets(clean)
        drive = np.flatnonzero(self.driving & running) if self.planner is not None else np.zeros(0, np.int64)
        env.warp[:] = False
        if self.cfg.warp:  # the clip's clock waits for the driver; the tracker's turns run it at its own pace
            env.warp[drive] = True
        if len(drive):  # Inter-DiT's PD targets, as the tracker's residual action units
            ref = env.bank.qpos[env.bank.frame(env.clip[drive], env.t[drive] + 1)][..., 7:]
            me = env.sim_state(drive) if self.planner.weights.any() else None  # the blended driver's tracker reads the pair
            noisy[drive] = (np.clip(self.planner.targets(drive, 0, me), env.dof_lo, env.dof_hi) - ref) / env.cfg.action_scale
        for i in np.flatnonzero(running):
            for k, v in (("qpos", qpos[i]), ("qvel", qvel[i]), ("target", target[i]), ("driver", bool(self.driving[i]))):
                self.rec[i][k].append(v)
        for i in np.flatnonzero((self.push_at >= 0) & (env.t - env.t0 == self.push_at) & running):  # a shove before this step
            qv = env.qvel[i]
            qv[env.qvel_idx[self.push_agent[i]][:3]] += self.push_v[i]
            env.qvel[i] = qv
        return noisy

    def after_step(self, info: dict) -> None:
        """Switch the driving turns that end, keep the successful attempts that ended and start
        the next attempts."""
        from interagent.tracking.evaluate import SUCCESS_MPJPE_M

        if self.planner is not None:
            self.planner.remember(self.env.qpos[:, self.env.qpos_idx], self.env.qvel[:, self.env.qvel_idx])
            self.turn_left -= 1
            switch = self.turn_left <= 0
            self.driving[switch] = ~self.driving[switch]
            self.turn_left[switch] = self.turn(int(switch.sum()))
            self.planner.plan_pos[switch] = self.planner.execute  # a new turn of Inter-DiT plans afresh
        for ep, i in zip(self.env.pop_finished(), info.get("done_ids", [])):
            c, rec = self.slot[i], self.rec[i]
            if c < 0:
                continue
            limit = SUCCESS_MPJPE_M * (2 if any(rec["driver"]) else 1)
            keep = len(rec["qpos"])
            if not ep["failed"] and ep["mpjpe_m"] < limit:
                target = self.kept[c] if len(self.kept[c]) < self.cfg.rollouts else None
            else:  # failed: its prefix, with a driver and when long enough
                keep -= int(round(self.cfg.failed_prefix_s * 30))
                ok = self.planner is not None and self.cfg.failed_prefix_s > 0 and keep >= MIN_PREFIX_S * 30
                target = self.prefixes[c] if ok else None
            if target is not None:
                states = {k: np.asarray(rec[k][:keep], dtype=np.float32) for k in ("qpos", "qvel", "target")}
                target.append(states | {"driver": np.asarray(rec["driver"][:keep], dtype=np.uint8), "failed": target is self.prefixes[c],
                                        **{k: rec[k] for k in ("try", "noise", "push")}})  # fmt: skip
            self.start(i)

    def results(self) -> tuple[list[dict], dict[str, int]]:
        out = []
        for c, eps in self.kept.items():
            clip = self.clips[c]
            for k, ep in enumerate(eps + self.prefixes[c]):
                out.append(dict(ep, clip_id=clip.clip_id, kind=clip.kind, texts=clip.texts, rollout=k,
                                hold_from_frame=clip.params.get("hold_from_frame")))  # fmt: skip
        return out, {self.clips[c].clip_id: self.tries[c] for c in self.kept}


def _driver_planner(path: str, rows: int, execution: str = "actions", follow_share: float = DEFAULT_FOLLOW_SHARE):
    """Inter-DiT's batched sampler (batched_control.Planner) for the driving turns, executing
    `execution` (with the tracker beside the checkpoint where it is not "actions")."""
    from interagent.batched_control import Planner
    from interagent.control import checkpoint_parts, follower_beside
    from interagent.plan_tracking import execution_weights

    model, norms, _, encoder = checkpoint_parts(path)
    follower = follower_beside(path) if execution != "actions" else None
    return Planner(model, norms, encoder, rows, follower=follower, weights=execution_weights(execution, follow_share))


def _shard_job(job) -> dict:
    shard, clip_ids, split_of, ckpt, motions, cfg, out_dir = job
    import torch

    from interagent.motion.library import MotionLibrary
    from interagent.tracking.policy import load_tracker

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
    counts, prefixes = {c: 0 for c in clip_ids}, {c: 0 for c in clip_ids}
    for r in rollouts:
        (prefixes if r.get("failed") else counts)[r["clip_id"]] += 1
    summary = {"shard": shard, "tries": tries, "kept": counts, "failed_prefixes": prefixes}
    write_shard(path, rollouts, split_of, summary)
    return summary


def write_shard(path: Path, rollouts: list[dict], split_of: dict[str, str], summary: dict | None = None) -> None:
    """One shard file (see the module docstring), written atomically."""
    offsets = np.cumsum([0] + [len(r["qpos"]) for r in rollouts])
    cat = lambda k, w: np.concatenate([r[k] for r in rollouts]) if rollouts else np.zeros((0, 2, w), np.float32)  # noqa: E731
    meta = [{"clip_id": r["clip_id"], "kind": r["kind"], "split": split_of[r["clip_id"]], "texts": r["texts"],
             "rollout": r["rollout"], "try": r["try"], "noise": r.get("noise"), "push": r.get("push"),
             "hold_from_frame": r.get("hold_from_frame"), "failed": bool(r.get("failed", False))} for r in rollouts]  # fmt: skip
    tmp = path.with_name(path.name + ".tmp.npz")
    driver = np.concatenate([r.get("driver", np.zeros(len(r["qpos"]), np.uint8)) for r in rollouts]) if rollouts else np.zeros(0, np.uint8)
    np.savez(tmp, qpos=cat("qpos", 35), qvel=cat("qvel", 34), target=cat("target", 28), driver=driver, offsets=offsets,
             meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), summary=np.frombuffer(json.dumps(summary or {}).encode(), np.uint8))  # fmt: skip
    tmp.rename(path)


def tracker_library(checkpoint_path: str | Path):
    """The motion library a tracker learnt (its data version under data/motions), whichever
    version is newest: a collection's default, so a tracker rolls out the clips it tracks."""
    from interagent import checkpoint
    from interagent.motion.library import MotionLibrary
    from interagent.tracking.policy import HINT, KIND

    version = checkpoint.load(checkpoint_path, KIND, hint=HINT)[1].get("data_version")
    return MotionLibrary.open_version(version) if version else MotionLibrary.open_default()


def collect(checkpoint_path: str, out_dir: str | Path, cfg: CollectConfig = CollectConfig(), splits=("train", "val", "test"),
            motions: str | None = None, workers: int = 2, limit: int | None = None, progress: bool = True, kinds: list[str] | None = None) -> dict:
    """Roll out the clips of `splits` (of `kinds` only, if given; `limit` N per split) and write
    the shards and their manifest to `out_dir` (see the module's docstring)."""
    from interagent.checkpoint import file_hash
    from interagent.motion.library import MotionLibrary

    lib = MotionLibrary.open(motions) if motions else tracker_library(checkpoint_path)
    motions = str(lib.path)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ids, split_of = [], {}
    unknown = [k for k in kinds or () if not any(lib.clip_ids(s, kind=k) for s in splits)]
    if unknown:
        raise ValueError(f"no clips of kind {', '.join(unknown)} in the {', '.join(splits)} split(s) of {lib.path}")
    for s in splits:
        chosen = [c for k in kinds for c in lib.clip_ids(s, kind=k)] if kinds else lib.clip_ids(s)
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
    header = {"tracker": str(checkpoint_path), "tracker_hash": digest, "config": asdict(cfg), "motions": lib.manifest["version"], "seed": cfg.seed,
              **({"only_kinds": sorted(kinds)} if kinds else {})}  # fmt: skip
    manifest_path.write_text(json.dumps(dict(header, complete=False), indent=1))
    jobs = [(k, ids[i : i + cfg.clips_per_shard], split_of, str(checkpoint_path), motions, cfg, str(out_dir))
            for k, i in enumerate(range(0, len(ids), cfg.clips_per_shard))]  # fmt: skip
    start = time.time()
    with multiprocessing.get_context("spawn").Pool(max(1, workers)) as pool:  # spawned: see motion.library.build_dataset
        summaries = list(tqdm(pool.imap(_shard_job, jobs), total=len(jobs), desc="collect shards", unit="shard", disable=not progress))
    kept = {c: n for s in summaries for c, n in s["kept"].items()}
    prefixes = sum(n for s in summaries for n in s.get("failed_prefixes", {}).values())
    tries = {c: n for s in summaries for c, n in s["tries"].items()}
    kinds: dict[str, dict] = {}
    for c, n in kept.items():
        k = kinds.setdefault(c.rsplit("_", 1)[0], {"clips": 0, "complete": 0, "rollouts": 0})
        k["clips"] += 1
        k["complete"] += int(n >= cfg.rollouts)
        k["rollouts"] += n
    manifest = dict(header, complete=True, clips=len(kept), rollouts=int(sum(kept.values())), failed_prefixes=int(prefixes),
                    frames=None, clips_never_succeeded=sorted(c for c, n in kept.items() if n == 0),
                    clips_incomplete=sorted(c for c, n in kept.items() if 0 < n < cfg.rollouts),
                    mean_tries=float(np.mean(list(tries.values()))), kinds=kinds, seconds=round(time.time() - start, 1))  # fmt: skip
    manifest["frames"] = int(sum(int(np.load(p)["offsets"][-1]) for p in sorted(out_dir.glob("shard_*.npz")) if not p.name.endswith(".tmp.npz")))
    manifest_path.write_text(json.dumps(manifest, indent=1))
    return manifest
