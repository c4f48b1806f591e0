"""Closed-loop control of the simulated pair by Inter-DiT (paper: "Training and inference",
"Reactive humanoid control").

Every control step (30 Hz) the controller reads the simulator, keeps the states in a FIFO
history buffer of h frames, and when its plan is empty samples Inter-DiT for both agents
from the buffer's 16 history frames and the prompt; it executes the first `execute` of the m
predicted actions as PD targets, then samples again. A new prompt replaces the text embedding
at once. Reactive mode pins one agent to a clip: it is replayed kinematically, and at every
denoising step its predicted proprioception is overwritten with the replayed one (actions
are not). Falls (pelvis below 0.45 m or head below 0.7 m) and non-finite states are reported.
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import torch

from interagent.diffusion import CosineSchedule, sample
from interagent.model.data import state_features
from interagent.motion.clip import MotionClip
from interagent.sim import constants as C
from interagent.sim.scene import WorldConfig, build_world
from interagent.tracking.reference import clip_qvel

HEAD = C.BODY_INDEX["head"]


@dataclass
class StepInfo:
    time: float
    fell: tuple[bool, bool]
    unstable: bool
    sampled: bool
    timings: dict = field(default_factory=dict)


@dataclass
class Episode:
    """What one run recorded: per control step qpos (2, 35), qvel (2, 34), PD targets (2, 28),
    SIG attention of the kept edges (2, 15, 15; zeros without SIG) and the prompts."""

    qpos: list = field(default_factory=list)
    qvel: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    attention: list = field(default_factory=list)
    prompts: list = field(default_factory=list)  # (step, text)
    meta: dict = field(default_factory=dict)

    def save(self, path: str | Path) -> None:
        arrays = {k: np.asarray(getattr(self, k), dtype=np.float32) for k in ("qpos", "qvel", "actions")}
        arrays["attention"] = np.asarray(self.attention, dtype=np.float16)
        info = {"prompts": self.prompts, "meta": self.meta}
        np.savez_compressed(path, **arrays, info=np.frombuffer(json.dumps(info).encode(), np.uint8))

    @classmethod
    def load(cls, path: str | Path) -> Episode:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"episode file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                info = json.loads(bytes(z["info"]).decode())
                ep = cls(list(z["qpos"]), list(z["qvel"]), list(z["actions"]), list(z["attention"]), [tuple(p) for p in info["prompts"]], info["meta"])
        except (OSError, ValueError, KeyError) as err:
            raise ValueError(f"{path} is not an episode file ({err})") from err
        return ep


class Controller:
    def __init__(self, model, norms: dict, text_encoder, steps: int | None = None, guidance: float | None = None,
                 execute: int = 1, seed: int = 0, world_config: WorldConfig | None = None):  # fmt: skip
        self.model, self.norms, self.text_encoder = model, norms, text_encoder
        cfg = model.cfg
        self.cfg, self.steps = cfg, steps or cfg.sample_steps
        self.guidance = cfg.guidance if guidance is None else guidance
        self.execute = max(1, min(execute, cfg.horizon))
        self.sched = CosineSchedule(cfg.train_timesteps)
        self.generator = torch.Generator().manual_seed(seed)
        self.world = build_world(world_config)
        self.offsets = np.array(cfg.history_offsets())
        for sig in model.sig_modules():
            sig.record = True
        self.text = torch.zeros(1, cfg.text_dim)
        self.pinned: tuple[int, MotionClip, np.ndarray] | None = None
        self.reset()

    # ---- set-up --------------------------------------------------------------------------
    def reset(self, qpos: np.ndarray | None = None) -> None:
        self.world.reset(qpos)
        self.history: deque = deque(maxlen=self.cfg.history)
        self.plan: list[np.ndarray] = []
        self.episode = Episode(meta={"config": self.cfg.__dict__.copy()})
        self.step_count = 0
        if self.pinned is not None:
            self._apply_pin(0)
        self._remember()

    def set_prompt(self, text: str) -> None:
        if not isinstance(text, str):
            raise TypeError(f"a prompt must be a str, got {type(text).__name__}")
        if not text.strip():
            raise ValueError("the prompt is empty")
        self.text = self.text_encoder.encode([text.strip()])[:1].float()
        self.plan = []  # the new prompt takes over at the next control step
        self.episode.prompts.append((self.step_count, text.strip()))

    def pin(self, agent: int | None, clip: MotionClip | None = None) -> None:
        """Replay `clip`'s agent `agent` (0 or 1) kinematically; `pin(None)` releases it."""
        if agent is None:
            self.pinned = None
            return
        if agent not in (0, 1) or clip is None:
            raise ValueError("pin needs agent 0 or 1 and a clip")
        self.pinned = (agent, clip, clip_qvel(clip))
        self._apply_pin(self.step_count)

    # ---- the loop --------------------------------------------------------------------------
    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.world.data
        return (np.stack([d.qpos[a.qpos] for a in self.world.agents]), np.stack([d.qvel[a.qvel] for a in self.world.agents]))

    def _remember(self) -> None:
        qpos, qvel = self._state()
        if not self.history:
            self.history.extend([(qpos, qvel)] * self.cfg.history)  # a fresh buffer holds the first state
        self.history.append((qpos, qvel))

    def _apply_pin(self, step: int) -> None:
        agent, clip, qvel = self.pinned
        f = min(step, clip.num_frames - 1)
        a = self.world.agents[agent]
        self.world.data.qpos[a.qpos] = clip.qpos()[f, agent]
        self.world.data.qvel[a.qvel] = qvel[f, agent]
        mujoco.mj_forward(self.world.model, self.world.data)

    def _history_features(self) -> dict:
        frames = [self.history[len(self.history) - 1 + o] for o in self.offsets]
        qpos = np.stack([f[0] for f in frames])[None]
        qvel = np.stack([f[1] for f in frames])[None]
        feats = state_features(qpos, qvel, self.cfg.extero)  # (1, L, 2, ·)
        return {k: self.norms[k].normalize(v).transpose(1, 2) for k, v in feats.items()}

    def _inpaint(self):
        if self.pinned is None:
            return None
        agent, clip, qvel = self.pinned
        f = np.minimum(self.step_count + 1 + np.arange(self.cfg.horizon), clip.num_frames - 1)
        feats = state_features(clip.qpos()[f][None], qvel[f][None], self.cfg.extero)
        replay = self.norms["p"].normalize(feats["p"][0, :, agent])  # (m, 223)

        def overwrite(x0: dict) -> dict:
            x0 = dict(x0)
            x0["p"] = x0["p"].clone()
            x0["p"][:, agent] = replay
            return x0

        return overwrite

    def plan_actions(self) -> dict:
        t0 = time.perf_counter()
        hist = self._history_features()
        t1 = time.perf_counter()
        shapes = {"p": (2, self.cfg.horizon, C.PROPRIO_DIM), "e": (2, self.cfg.horizon, self.cfg.extero_dim), "a": (2, self.cfg.horizon, C.ACTION_DIM)}
        x0 = sample(self.model, self.sched, self.text, hist, shapes, steps=self.steps, guidance=self.guidance,
                    inpaint=self._inpaint(), generator=self.generator)  # fmt: skip
        t2 = time.perf_counter()
        actions = self.norms["a"].denormalize(x0["a"][0]).numpy()  # (2, m, 28)
        self.plan = [actions[:, k] for k in range(self.execute)]
        return {"features_s": t1 - t0, "sampling_s": t2 - t1}

    def attention(self) -> np.ndarray:
        """Kept-edge weights of the window's SIG for the first predicted frame, (2, 15, 15)."""
        sigs = self.model.sig_modules()
        if not sigs or sigs[0].last_attention is None:
            return np.zeros((2, C.N_BODIES, C.N_BODIES), np.float32)
        att = sigs[0].last_attention  # (2B, Lq, l_e, J, J); guided sampling runs 2 copies
        return att[:2, 0, 0].float().numpy()

    def step(self) -> StepInfo:
        timings, sampled = {}, False
        if not self.plan:
            timings = self.plan_actions()
            sampled = True
        target = np.clip(self.plan.pop(0), *_limits())
        t0 = time.perf_counter()
        self.world.step_control(target)
        self.step_count += 1
        if self.pinned is not None:
            self._apply_pin(self.step_count)
        timings["physics_s"] = time.perf_counter() - t0
        qpos, qvel = self._state()
        unstable = not (np.isfinite(qpos).all() and np.isfinite(qvel).all())
        d = self.world.data
        fell = tuple(bool(d.xpos[a.body_ids[0], 2] < 0.45 or d.xpos[a.body_ids[HEAD], 2] < 0.7) for a in self.world.agents)
        if unstable:  # a blown-up simulation: stop here, keep the last good state
            self.world.reset(self.history[-1][0])
        else:
            self._remember()
        ep = self.episode
        ep.qpos.append(qpos)
        ep.qvel.append(qvel)
        ep.actions.append(target)
        ep.attention.append(self.attention())
        return StepInfo(time=d.time, fell=fell, unstable=unstable, sampled=sampled, timings=timings)


def _limits():
    from interagent.sim.kinematics import skeleton

    r = skeleton().dof_range
    return r[:, 0], r[:, 1]


def run_episode(controller: Controller, prompt: str, seconds: float) -> dict:
    """Run one prompt for `seconds` of simulated time; returns the figures `generate` prints."""
    controller.set_prompt(prompt)
    steps = max(1, int(round(seconds * C.CONTROL_HZ)))
    fell_at = [None, None]
    unstable = False
    timing = {"physics_s": 0.0, "features_s": 0.0, "sampling_s": 0.0}
    start = time.perf_counter()
    for k in range(steps):
        info = controller.step()
        for key, v in info.timings.items():
            timing[key] += v
        for a in (0, 1):
            if info.fell[a] and fell_at[a] is None:
                fell_at[a] = k
        if info.unstable:
            unstable = True
            break
    wall = time.perf_counter() - start
    sim = (k + 1) / C.CONTROL_HZ
    return {"fell": any(f is not None for f in fell_at), "fell_at_step": fell_at, "unstable": unstable, "steps": k + 1,
            "rtf": round(sim / wall, 3), "wall_s": round(wall, 3), **{k: round(v, 3) for k, v in timing.items()}}  # fmt: skip
