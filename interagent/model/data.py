"""Training windows for Inter-DiT from the collected state-action rollouts.

A sample is anchored at a frame n of one rollout (n = the current state, the newest frame of
the history):
    history  S = states at n + offsets (config.history_offsets(); frames before the rollout's
             start repeat its first frame, as the controller's buffer does at the start)
    window   X = states n+1 .. n+m and the clean actions (PD targets) a_n .. a_{n+m-1}; residual
             actions / states (config `action`, `state`) as their change from frame n
Features (proprioception, RS or FIG) come from the raw qpos / qvel on the fly, through the
same functions the controller uses; everything is normalised with statistics of the data.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from interagent.features import Normalizer, state_features
from interagent.model.config import InterDiTConfig
from interagent.motion.texts import hand_of, phrasing_pool
from interagent.sim import constants as C


@dataclass
class Rollouts:
    qpos: np.ndarray  # (F, 2, 35)
    qvel: np.ndarray  # (F, 2, 34)
    target: np.ndarray  # (F, 2, 28) clean PD targets, radians
    offsets: np.ndarray  # (R + 1,)
    meta: list[dict]  # per rollout: clip_id, kind, split, texts, ...
    driver: np.ndarray | None = None  # (F,) 1 where Inter-DiT executed the frame's action (closed-loop data); None: the tracker everywhere

    @classmethod
    def load(cls, folder: str | Path, split: str | None = "train") -> Rollouts:
        folder = Path(folder)
        shards = sorted(p for p in folder.glob("shard_*.npz") if ".tmp" not in p.name)
        if not shards:
            raise FileNotFoundError(f"no rollout shards in {folder}; make them with `interagent collect`")
        parts = {k: [] for k in ("qpos", "qvel", "target", "driver")}
        lengths, meta = [], []
        for p in shards:
            with np.load(p, allow_pickle=False) as z:
                m = json.loads(bytes(z["meta"]).decode())
                off = z["offsets"]
                arrays = {k: z[k] for k in parts if k in z}  # each read from the file once
                if "driver" not in arrays:  # the tracker's own rollouts
                    arrays["driver"] = np.zeros(len(z["qpos"]), np.uint8)
                for r, info in enumerate(m):
                    if split is None or info["split"] == split:
                        for k in parts:
                            parts[k].append(arrays[k][off[r] : off[r + 1]])
                        lengths.append(int(off[r + 1] - off[r]))
                        meta.append(info)
        if not meta:
            raise ValueError(f"no {split} rollouts in {folder}")
        cat = {k: np.concatenate(v) for k, v in parts.items()}
        driver = cat["driver"] if cat["driver"].any() else None
        return cls(cat["qpos"], cat["qvel"], cat["target"], np.concatenate([[0], np.cumsum(lengths)]), meta, driver)

    @classmethod
    def load_many(cls, folders, split: str | None = "train") -> Rollouts:
        """Several rollout folders pooled (e.g. the tracker's rollouts and closed-loop data)."""
        parts = [cls.load(f, split) for f in folders]
        if len(parts) == 1:
            return parts[0]
        lengths = np.concatenate([np.diff(p.offsets) for p in parts])
        drivers = [p.driver if p.driver is not None else np.zeros(len(p.qpos), np.uint8) for p in parts]
        driver = np.concatenate(drivers) if any(p.driver is not None for p in parts) else None
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("qpos", "qvel", "target")),
                   np.concatenate([[0], np.cumsum(lengths)]), [m for p in parts for m in p.meta], driver)  # fmt: skip

    @property
    def texts(self) -> list[str]:
        return sorted({t for m in self.meta for t in m["texts"]})

    def spread(self, count: int) -> list[int]:
        """`count` rollout indices spread evenly over the rollouts (all of them if fewer)."""
        return np.linspace(0, len(self.meta) - 1, min(count, len(self.meta))).round().astype(int).tolist()


def actor_of(qpos: np.ndarray) -> int:
    """The agent who acts in a two-person motion (T, 2, 35): the one whose joints travel
    further (the summed change of its 28 joint angles). On the library's training clips it is
    the kicker, puncher, pusher and patter of all 56 clips of each kind (the agent whose foot
    rises highest, whose hand comes nearest the partner)."""
    travel = np.abs(np.diff(np.asarray(qpos)[:, :, 7:], axis=0)).sum(axis=(0, 2))
    return int(np.argmax(travel))


def own_actor(qpos: np.ndarray, info: dict) -> int:
    """`actor_of` a rollout's own frames (T, 2, 35) before its hold (`hold_from_frame` of its
    meta `info`), where no library clip says who acts."""
    return actor_of(qpos[: max(info.get("hold_from_frame") or len(qpos), 2)])


def actor_first(data: Rollouts, lib=None) -> Rollouts:
    """The rollouts with the agents swapped wherever agent 1 acts, so that slot 0 always
    holds the actor (config.agent_roles). The actor is the reference clip's (`actor_of` on the
    library clip `lib` holds under the rollout's clip_id, so that every rollout of a clip, the
    closed-loop ones included, agrees), else the rollout's own frames before its hold
    (`own_actor`). Each rollout's meta records `actor`, the slot its actor had. The arrays are
    new; `data` is kept."""
    qpos, qvel, target = data.qpos.copy(), data.qvel.copy(), data.target.copy()
    meta, clip_actor = [], {}
    for r, info in enumerate(data.meta):
        lo, hi = data.offsets[r], data.offsets[r + 1]
        clip_id = info.get("clip_id")
        if clip_id not in clip_actor:
            clip = _clip_or_none(lib, clip_id)
            clip_actor[clip_id] = None if clip is None else actor_of(clip.qpos())
        actor = clip_actor[clip_id]
        if actor is None:
            actor = own_actor(data.qpos[lo:hi], info)
        if actor == 1:
            for arr in (qpos, qvel, target):
                arr[lo:hi] = arr[lo:hi, ::-1]
        meta.append({**info, "actor": actor})
    return Rollouts(qpos, qvel, target, data.offsets, meta, data.driver)


def _clip_or_none(lib, clip_id):
    if lib is None or clip_id is None:
        return None
    try:
        return lib.get(clip_id)
    except KeyError:
        return None


def collection_info(folder: str | Path) -> dict | None:
    """What made a rollout folder (from its manifest): tracker hash, collection config, counts."""
    path = Path(folder) / "manifest.json"
    if not path.is_file():
        return None
    m = json.loads(path.read_text())
    return {k: m.get(k) for k in ("tracker_hash", "config", "motions", "rollouts", "frames")}


START_S = 1.0
"""Seconds at a clip's start that `WindowSampler`'s start weight weighs: there the pair stands as
it does in the closed loop's first sampling, and whether, who and how the interaction begins
comes from the text and the roles alone; later windows' history already shows it."""


def rollout_phrasings(meta: dict) -> list[str]:
    """The training phrasings a rollout's windows may be given: its kind's, in its clip's hand."""
    return phrasing_pool(meta.get("kind", ""), hand_of(meta["texts"]))


def phrasing_texts(data: Rollouts) -> list[str]:
    """Every text a `WindowSampler` with phrasings may draw for `data`: its own and its kinds'."""
    pooled = {t for m in data.meta for t in rollout_phrasings(m)}
    return sorted(pooled | set(data.texts))


class WindowSampler:
    """Draws normalised training batches; `fit_normalizers` makes the statistics once.

    `hold_weight` w weighs the anchor frames of a rollout's hold (after its clip ends, the pair
    standing; `hold_from_frame` in its meta) against the clip's own frames: 1 draws every frame
    alike, as before; w < 1 makes the interaction dominate under its text (a 4-s clip held to
    10 s is 60 % standing). In closed-loop data (`Rollouts.driver`) only windows whose actions
    the tracker executed are drawn; their history may hold the states Inter-DiT drove into.
    `phrasings` p gives a share p of the windows a text drawn from every training phrasing of
    their kind (`motion.texts.phrasing_pool`, the clip's hand kept) instead of one of their
    clip's own three; `phrasing_texts` lists what the text table must then hold."""

    def __init__(self, data: Rollouts, cfg: InterDiTConfig, text_table: dict[str, torch.Tensor], normalizers: dict | None = None,
                 hold_weight: float = 1.0, start_weight: float = 1.0, phrasings: float = 0.0):  # fmt: skip
        if not 0.0 <= phrasings <= 1.0:
            raise ValueError(f"the share of windows given another phrasing must be in [0, 1], got {phrasings}")
        self.phrasings = phrasings
        self.pools = [rollout_phrasings(m) for m in data.meta] if phrasings > 0 else []
        if not 0.0 <= hold_weight <= 1.0:
            raise ValueError(f"the hold weight must be in [0, 1], got {hold_weight}")
        if not 1.0 <= start_weight <= 100.0:
            raise ValueError(f"the start weight must be in [1, 100], got {start_weight}")
        self.data, self.cfg, self.text_table, self.hold_weight, self.start_weight = data, cfg, text_table, hold_weight, start_weight
        self.offsets = np.array(cfg.history_offsets())
        lengths = np.diff(data.offsets)
        valid = lengths > cfg.horizon
        if not valid.any():
            raise ValueError(f"every rollout is shorter than the horizon ({cfg.horizon} frames)")
        self.rollouts = np.flatnonzero(valid)
        anchors = lengths[valid] - cfg.horizon  # frames 0 .. length - m - 1
        ends = np.array([data.meta[r].get("hold_from_frame") or lengths[r] for r in self.rollouts])
        self.clip_anchors = np.clip(ends, 1, anchors)  # anchors before the hold
        self.hold_anchors = anchors - self.clip_anchors
        self.start_anchors = np.minimum(self.clip_anchors, int(round(START_S * C.CONTROL_HZ)))  # the clip's first second
        mass = self.clip_anchors + (start_weight - 1.0) * self.start_anchors + hold_weight * self.hold_anchors
        self.p_clip = (self.clip_anchors + (start_weight - 1.0) * self.start_anchors) / mass
        self.p_start = start_weight * self.start_anchors / mass
        self.weights = mass / mass.sum()
        self.norm = normalizers or self.fit_normalizers()

    def driven(self, frames: np.ndarray) -> np.ndarray:
        """True where Inter-DiT executed any action a_n .. a_{n+m-1} of the window anchored at
        global frame n: its states would not follow from the labelled actions."""
        window = frames[:, None] + np.arange(self.cfg.horizon)[None]
        return self.data.driver[window].any(1)

    def hold_share(self) -> float:
        """Share of drawn anchors that lie in a hold."""
        return float(np.sum(self.weights * (1 - self.p_clip)))

    def anchors(self, idx: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Anchor frames for rollouts self.rollouts[idx]: in the clip with probability p_clip,
        uniform within the part drawn; with a start weight w > 1, the clip's first START_S
        seconds weigh w times the rest of it (probability p_start)."""
        u = rng.random(len(idx))
        pick = rng.random(len(idx))
        clip, held = self.clip_anchors[idx], self.hold_anchors[idx]
        if self.start_weight == 1.0:  # the draws of runs before the start weight
            return np.where(pick < self.p_clip[idx], u * clip, clip + u * held).astype(np.int64)
        start = self.start_anchors[idx]
        p_start, p_clip = self.p_start[idx], self.p_clip[idx]
        rest = start + u * (clip - start)
        return np.where(pick < p_start, u * start, np.where(pick < p_clip, rest, clip + u * held)).astype(np.int64)

    def fit_normalizers(self, frames: int = 4096, seed: int = 0) -> dict[str, Normalizer]:
        rng = np.random.default_rng(seed)
        idx = rng.choice(len(self.data.qpos), size=min(frames, len(self.data.qpos)), replace=False)
        f = state_features(self.data.qpos[idx], self.data.qvel[idx], self.cfg.extero)
        stats = {k: Normalizer.fit(v.reshape(-1, v.shape[-1]).numpy()) for k, v in f.items()}
        last = self.data.offsets[np.searchsorted(self.data.offsets, idx, side="right")] - 1  # each frame's rollout's last
        if self.cfg.action == "residual":  # a_{n+k} - q_n over the window's k, within the rollout
            later = np.minimum(idx + rng.integers(0, self.cfg.horizon, size=len(idx)), last)
            actions = self.data.target[later] - self.data.qpos[idx, :, 7:]
        else:
            actions = self.data.target[idx]
        stats["a"] = Normalizer.fit(actions.reshape(-1, 28))
        if self.cfg.state == "residual":  # p_{n+k} - p_n over the window's k = 1..m, within the rollout
            later = np.minimum(idx + 1 + rng.integers(0, self.cfg.horizon, size=len(idx)), last)
            ahead = state_features(self.data.qpos[later], self.data.qvel[later], self.cfg.extero)["p"]
            stats["dp"] = Normalizer.fit((ahead - f["p"]).reshape(-1, ahead.shape[-1]).numpy())
        return stats

    def batch(self, size: int, rng: np.random.Generator) -> tuple[dict, dict, torch.Tensor, list[str]]:
        """-> (window x0, history, text embeddings (B, text_dim), texts)."""
        d, m = self.data, self.cfg.horizon
        if self.hold_weight == 1.0 and self.start_weight == 1.0 and d.driver is None:  # every frame alike (the draws of runs before the hold weight)
            r = rng.choice(self.rollouts, size=size, p=self.weights)
            start, length = d.offsets[r], np.diff(d.offsets)[r]
            n = (rng.random(size) * (length - m)).astype(np.int64)  # current frame: 0 .. length - m - 1
        else:
            idx = rng.choice(len(self.rollouts), size=size, p=self.weights)
            n = self.anchors(idx, rng)
            if d.driver is not None:  # anchors whose window's actions the tracker executed
                for _ in range(50):
                    bad = self.driven(d.offsets[self.rollouts[idx]] + n)
                    if not bad.any():
                        break
                    # another rollout as well: in some (a failed attempt's prefix) Inter-DiT drove nearly every window
                    idx[bad] = rng.choice(len(self.rollouts), size=int(bad.sum()), p=self.weights)
                    n[bad] = self.anchors(idx[bad], rng)
                else:
                    raise ValueError("the closed-loop rollouts hold too few frames the tracker drove")
            r = self.rollouts[idx]
            start = d.offsets[r]
        hist_idx = start[:, None] + np.maximum(n[:, None] + self.offsets[None], 0)  # (B, L)
        win_idx = start[:, None] + n[:, None] + 1 + np.arange(m)[None]  # (B, m)
        act_idx = win_idx - 1
        frames = np.concatenate([hist_idx, win_idx], 1)
        f = state_features(d.qpos[frames], d.qvel[frames], self.cfg.extero)  # (B, L + m, 2, ·)
        L = hist_idx.shape[1]
        to_agents = lambda x: x.transpose(1, 2)  # noqa: E731  (B, T, 2, ·) -> (B, 2, T, ·)
        hist = {k: to_agents(self.norm[k].normalize(v[:, :L])) for k, v in f.items()}
        x0 = {k: to_agents(self.norm[k].normalize(v[:, L:])) for k, v in f.items()}
        if self.cfg.state == "residual":  # the change from the current frame n, the history's newest
            x0["p"] = to_agents(self.norm["dp"].normalize(f["p"][:, L:] - f["p"][:, L - 1 : L]))
        actions = d.target[act_idx]  # (B, m, 2, 28)
        if self.cfg.action == "residual":  # relative to the current joint angles q_n
            actions = actions - d.qpos[start + n][:, None, :, 7:]
        x0["a"] = to_agents(self.norm["a"].normalize(torch.from_numpy(actions).float()))
        if self.cfg.clock_s > 0:  # the prompt's clock: the rollout's text holds from its first frame
            hist["clock"] = torch.from_numpy(n / C.CONTROL_HZ).float()
        texts = [d.meta[i]["texts"][rng.integers(len(d.meta[i]["texts"]))] for i in r]
        if self.phrasings > 0:  # drawn last, so the batches with it off stay the same
            swap = rng.random(size) < self.phrasings
            texts = [self.pools[i][rng.integers(len(self.pools[i]))] if s and self.pools[i] else t for i, s, t in zip(r, swap, texts)]
        text = torch.stack([self.text_table[t] for t in texts])
        return x0, hist, text, texts
