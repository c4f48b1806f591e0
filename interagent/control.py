"""Closed-loop control of the simulated pair by Inter-DiT (paper: "Training and inference",
"Reactive humanoid control").

Every control step (30 Hz) the controller reads the simulator, keeps the states in a FIFO
history buffer of h frames, and when its plan is empty samples Inter-DiT for both agents
from the buffer's 16 history frames and the prompt; it executes the first `execute` of the m
predicted actions as PD targets, then samples again. A new prompt replaces the text embedding
at once. Reactive mode pins one agent to a clip: it is replayed kinematically, and at every
denoising step its predicted proprioception is overwritten with the replayed one (actions
are not). Falls (`rules.fell_from_heights`) and non-finite states are reported.
"""

from __future__ import annotations

import copy
import json
import time
import warnings
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import torch

from interagent.diffusion import CosineSchedule, sample
from interagent.features import state_features
from interagent.model.config import checked_interval, checked_last_level, checked_onset_s
from interagent.model.fused import FusedInterDiT, fused_or_model
from interagent.motion.clip import MotionClip, clip_qvel
from interagent.motion.rest_pose import rest_qpos
from interagent.rules import INFERENCE_PATHS as PATHS
from interagent.rules import (
    MAX_GUIDANCE,
    MAX_SAMPLE_STEPS,
    MAX_TEMPERATURE,
    REST_GAP,
    check_prompt,
    checked_gap,
    fell_from_heights,
)
from interagent.sim import constants as C
from interagent.sim.scene import WorldConfig, build_world

HEAD = C.BODY_INDEX["head"]
DEFAULT_EXECUTE = 2
"""Predicted actions executed per sampling (of m = 4): replanning every 2 steps."""


class CompiledModel:
    """`model` through torch.compile for inference, and the fast path (model/fused.py) where
    compiling (or a compiled call) fails, with a warning. Compiled code is cached on disk by
    PyTorch, yet tracing the model again takes 66-70 s per process on a loaded two-core machine."""

    def __init__(self, model):
        self.model, self.compiled, self.failed = model, None, False
        self.eager = fused_or_model(model)

    def __getattr__(self, name):  # cfg, sig_modules, ...: the model's own
        return getattr(self.model, name)

    def history_cues(self, hist: dict):
        return self.eager.history_cues(hist)  # the fast path's: it starts that path's sampling too

    def __call__(self, *args):
        if not self.failed:
            try:
                if self.compiled is None:
                    self.compiled = torch.compile(self.model, dynamic=False, options={"cpp_wrapper": True, "freezing": True})
                return self.compiled(*args)
            except Exception as err:  # no compiler here: the same ops, one by one
                self.failed = True
                warnings.warn(f"torch.compile failed ({type(err).__name__}: {err}); Inter-DiT runs eagerly", RuntimeWarning)
        return self.eager(*args)


@dataclass
class StepInfo:
    time: float
    fell: tuple[bool, bool]
    unstable: bool
    sampled: bool
    timings: dict = field(default_factory=dict)
    guarded: tuple[bool, bool] = (False, False)  # the agents the balance guard holds after this step's targets


@dataclass
class Episode:
    """What one run recorded: per control step qpos (2, 35), qvel (2, 34), PD targets (2, 28),
    the IG attention of the kept edges (layers, 2, heads, 15, 15) as [layer, agent, head, own
    body j, other body i] (layer 0: the predicted window, 1: the history; zeros with RS), the
    prompts as (step, text), and events such as pushes as (step, text)."""

    qpos: list = field(default_factory=list)
    qvel: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    attention: list = field(default_factory=list)
    prompts: list = field(default_factory=list)  # (step, text)
    meta: dict = field(default_factory=dict)
    events: list = field(default_factory=list)  # (step, text)

    def save(self, path: str | Path) -> None:
        arrays = {k: np.asarray(getattr(self, k), dtype=np.float32) for k in ("qpos", "qvel", "actions")}
        arrays["attention"] = np.asarray(self.attention, dtype=np.float16)
        info = {"prompts": self.prompts, "meta": self.meta, "events": self.events}
        np.savez_compressed(path, **arrays, info=np.frombuffer(json.dumps(info).encode(), np.uint8))

    @classmethod
    def load(cls, path: str | Path) -> Episode:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"episode file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                info = json.loads(bytes(z["info"]).decode())
                ep = cls(list(z["qpos"]), list(z["qvel"]), list(z["actions"]), list(z["attention"]), [tuple(p) for p in info["prompts"]],
                         info["meta"], [tuple(e) for e in info.get("events", [])])  # fmt: skip
        except (OSError, ValueError, KeyError, EOFError) as err:
            raise ValueError(f"{path} is not an episode file ({err})") from err
        if not ep.qpos or np.asarray(ep.qpos).shape[1:] != (2, C.QPOS_PER_AGENT):
            raise ValueError(f"{path} is not an episode file (no states of two agents)")
        return ep

    def to_clip(self, clip_id: str = "episode") -> MotionClip:
        """The recorded states as a MotionClip (to replay it, or to pin an agent to it)."""
        qpos = np.asarray(self.qpos, dtype=np.float64)
        texts = [p[1] for p in self.prompts] or ["(no prompt)"]
        return MotionClip(clip_id, "episode", texts, qpos[:, :, :3], qpos[:, :, 3:7], qpos[:, :, 7:], float(C.CONTROL_HZ), dict(self.meta))


class Controller:
    can_react = True
    """Reactive mode: an agent can be pinned to a clip while the model drives the other."""

    def __init__(self, model, norms: dict, text_encoder, steps: int | None = None, guidance: float | None = None,
                 execute: int = DEFAULT_EXECUTE, seed: int = 0, world_config: WorldConfig | None = None,
                 rescale: float | None = None, guidance_interval: tuple[float, float] | None = None,
                 start_gap: float = REST_GAP, path: str = "fast", execution: str = "actions", follower=None, temperature: float = 1.0,
                 follow_share: float | None = None, last_level: float | None = None, text_snap: bool = False, guard=None,
                 onset: tuple | None = None, lead_in=None):  # fmt: skip
        from interagent.plan_tracking import checked_execution, execution_weights, hold_step

        self.execution, self.follower = checked_execution(execution, follower), follower
        follow_share = model.cfg.follow_share if follow_share is None else follow_share  # None: the model's own
        self.follow_share = float(follow_share)
        self.weights = execution_weights(execution, follow_share)  # per hinge, the tracker's share of the executed target
        if path not in PATHS:
            raise ValueError(f"unknown inference path {path!r}; paths: {', '.join(PATHS)}")
        self.model, self.norms, self.text_encoder, self.path = model, norms, reading(text_encoder, text_snap), path
        self.read_as: tuple[str, float] | None = None  # with text_snap: the training phrasing the prompt was read as, and its cosine
        self.net = CompiledModel(model) if path == "compiled" else fused_or_model(model) if path == "fast" else model
        self.start_gap = checked_gap(start_gap)
        cfg = model.cfg
        self.cfg = cfg
        for k, v in sampling_settings(cfg, steps, guidance, execute, rescale, guidance_interval, temperature, last_level, onset).items():
            setattr(self, k, v)
        self.sched = CosineSchedule(cfg.train_timesteps)
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)
        self.world = build_world(world_config)
        self.offsets = np.array(cfg.history_offsets())
        # Past the prompt's clock the tracker holds the pair standing (rules.HOLD_AFTER_CLOCK); None: never.
        self.hold_from = hold_step(cfg, self.weights.any())
        self.holding = False
        self.guard = checked_guard(guard, 1)  # guard.BalanceGuard of one row: an agent about to fall is held standing by the balance policy
        self.lead_in = checked_lead_in(lead_in, 1)  # lead_in.LeadIn of one row: a prompt's first seconds tracked from a training clip
        self.lead: dict | None = None  # the record of the lead-in the current prompt opened with (None: none)
        for sig in model.sig_modules():
            sig.record = True
        self.text = torch.zeros(1, cfg.text_dim)
        self.pinned: tuple[int, MotionClip, np.ndarray] | None = None
        self.actor = 0  # the agent who acts (config.agent_roles; `actor_slot`)
        self.denoised = 0  # denoising steps sampled since it was built (the onset's included)
        self.checkpoint_meta: dict = {}  # the metadata of the checkpoint it was built from
        self.reset()

    @classmethod
    def from_checkpoint(cls, path: str | Path, /, *, sig_ratio: float | None = None, cache=None, progress=None, **settings) -> Controller:
        """A controller of the Inter-DiT checkpoint at `path`, with the constructor's `settings`
        (steps, guidance, execute, seed, start_gap, the inference `path`, ...): the one way to
        build one from a checkpoint. `cache` (a model.checkpoint.LoadedModels) keeps the
        weights and the text encoder for the next controller; `sig_ratio` is the share of IG
        edges SIG keeps per query at inference (on a copy of the weights); `progress(fraction,
        text)` hears how far it got. The checkpoint's metadata is kept as `checkpoint_meta`."""
        model, norms, meta, encoder = checkpoint_parts(path, sig_ratio, cache, progress)
        settings = with_lead_in(path, with_guard(path, with_follower(path, settings), rows=1), model.cfg, encoder, rows=1)
        controller = cls(model, norms, encoder, **settings)
        controller.checkpoint_meta = meta
        return controller

    # ---- set-up --------------------------------------------------------------------------
    def reset(self, qpos: np.ndarray | None = None, start_gap: float | None = None) -> None:
        """Start a new episode (same seed: the same prompt gives the same episode again) from
        the rest pose the data's clips start from, the pelvises `start_gap` m apart (kept for
        the episodes after: the clips of a kind start at their own gap, from 0.5 m for a pat
        on the shoulder to 2.8 m for an approach walk). With an agent pinned, both agents start
        where the clip's first frame has them."""
        if start_gap is not None:
            self.start_gap = checked_gap(start_gap)
        if qpos is None:
            qpos = self.pinned[1].qpos()[0] if self.pinned is not None else rest_qpos(self.start_gap)
        self.world.reset(qpos)
        self.generator.manual_seed(self.seed)
        self.history: deque = deque(maxlen=self.cfg.history)
        self.plan: list[np.ndarray] = []
        self.episode = Episode(meta={"config": self.cfg.__dict__.copy()})
        self.step_count = 0
        self.prompt_step = 0  # the control step the prompt began at (the prompt's clock)
        self.holding = False
        self.lead = None
        if self.guard is not None:
            self.guard.reset([0])
        if self.lead_in is not None:
            self.lead_in.stop([0])
        if self.pinned is not None:
            self._apply_pin(0)
        self._remember()

    @property
    def text_snap(self) -> bool:
        """Whether prompts are read as the nearest training phrasing (its encoder says so)."""
        return is_snapping(self.text_encoder)

    def set_prompt(self, text: str) -> None:
        """The prompt the model is conditioned on from the next control step, its clock from 0.
        With a lead-in (and no pinned agent) the tracker first follows the prompt's training clip
        (`lead_in.LeadIn`): a prompt that opens the episode starts it again where the clip starts."""
        text = check_prompt(text)
        lead = None
        if self.lead_in is not None and self.lead_in.seconds > 0 and self.pinned is None:
            clip, record = self.lead_in.choose(text, self.seed)
            fresh = self.step_count == 0
            if fresh:
                self.reset(clip.qpos()[0])
            self.lead_in.start([0], [clip], None if fresh else self.history[-1][0][None])
            lead = dict(record, step=self.step_count)
            self.episode.meta.setdefault("lead_in", []).append(lead)
            self.episode.events.append((self.step_count, f"lead-in: the tracker follows {record['kind']} clip {record['clip']} for {record['seconds']:g} s"))
        elif self.lead_in is not None:
            self.lead_in.stop([0])  # no lead-in for this prompt: none left from the last one
        self.text = self.text_encoder.encode([text])[:1].float()
        self.read_as = self.text_encoder.nearest([text])[0] if self.text_snap else None
        self.plan = []  # the new prompt takes over at the next control step, its clock from 0
        self.prompt_step = self.step_count
        self.holding = False
        self.lead = lead  # the lead-in this prompt opens with (None: none)
        self.episode.prompts.append((self.step_count, text))

    def pin(self, agent: int | None, clip: MotionClip | None = None) -> None:
        """Replay `clip`'s agent `agent` (0 or 1) kinematically; `pin(None)` releases it."""
        if agent is None:
            self.pinned, self.actor = None, 0
            return
        if agent not in (0, 1) or clip is None:
            raise ValueError("pin needs agent 0 or 1 and a clip")
        self.pinned = (agent, clip, clip_qvel(clip))
        self.actor = actor_slot(self.pinned, self.cfg)
        if self.lead_in is not None:
            self.lead_in.stop([0])
        self._apply_pin(self.step_count)

    # ---- the loop --------------------------------------------------------------------------
    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.world.data
        return (np.stack([d.qpos[a.qpos] for a in self.world.agents]), np.stack([d.qvel[a.qvel] for a in self.world.agents]))

    def _remember(self) -> None:
        qpos, qvel = self._state()
        frame = HistoryFrame((qpos, qvel))
        if not self.history:
            self.history.extend([frame] * self.cfg.history)  # a fresh buffer holds the first state
        self.history.append(frame)

    def _apply_pin(self, step: int) -> None:
        agent, clip, qvel = self.pinned
        f = min(step, clip.num_frames - 1)
        a = self.world.agents[agent]
        self.world.data.qpos[a.qpos] = clip.qpos()[f, agent]
        self.world.data.qvel[a.qvel] = qvel[f, agent]
        mujoco.mj_forward(self.world.model, self.world.data)

    def _history_features(self) -> dict:
        frames = [self.history[len(self.history) - 1 + o] for o in self.offsets]
        clock = (self.step_count - self.prompt_step) / C.CONTROL_HZ
        new = list({id(f): f for f in frames if f.features is None}.values())  # the frames no sampling has read yet, once each
        if new:
            feats = normalised_features(np.stack([f[0] for f in new]), np.stack([f[1] for f in new]), self.cfg, self.norms)
            for i, f in enumerate(new):
                f.features = {k: v[i] for k, v in feats.items()}
        return window_of_features({k: torch.stack([f.features[k] for f in frames])[None] for k in frames[0].features}, self.cfg, clock, self.actor)

    def _inpaint(self):
        if self.pinned is None:
            return None
        agent, clip, qvel = self.pinned
        return pin_overwrite(np.array([[agent == 0, agent == 1]]), replay_window(clip, qvel, agent, self.step_count, self.cfg, self.norms)[None, None])

    def plan_actions(self) -> dict:
        t0 = time.perf_counter()
        hist = self._history_features()
        t1 = time.perf_counter()
        reference = self.path == "reference"
        if not isinstance(self.net, FusedInterDiT):  # the fused model writes its attention out itself
            self.model.explicit_attention(not reference)
        shapes = window_shapes(self.cfg)
        noise = {k: self.temperature * torch.randn((1, *s), generator=self.generator) for k, s in shapes.items()}  # x_T, as `sample` draws it
        steps, guidance = sampler_at(self, (self.step_count - self.prompt_step) / C.CONTROL_HZ)
        self.denoised += steps
        with torch.no_grad() if reference else torch.inference_mode():
            x0 = sample(self.net, self.sched, self.text, hist, shapes, steps=steps, guidance=guidance, inpaint=self._inpaint(),
                        rescale=self.rescale, guidance_interval=self.guidance_interval, cache_history=not reference, noise=noise,
                        last_level=self.last_level)  # fmt: skip
        t2 = time.perf_counter()
        if self.weights.any():  # the window's states become the tracker's reference
            qpos, qvel = self.history[-1]
            self.follower.plan(np.array([0]), decode_states(x0["p"], hist["p"], self.norms, self.cfg), qpos[None], qvel[None], 1)
        actions = decode_actions(x0["a"], self.norms, self.cfg, self.history[-1][0][None])[0]  # (2, m, 28)
        self.plan = [actions[:, k] for k in range(self.execute)]
        return {"features_s": t1 - t0, "sampling_s": t2 - t1}

    def warm_up(self) -> None:
        """Compile the model for both of its call shapes now (the compiled path compiles on
        first use, a minute or more per process), so that the first prompt does not stall;
        then start the episode afresh. Other paths need no warming."""
        if self.path != "compiled":
            return
        guidance = self.guidance
        try:
            for g in (1.0, 2.0):  # one forward of the conditional branch; the guided pair of branches
                self.guidance = g
                self.plan_actions()
        finally:
            self.guidance = guidance
        self.reset()

    def push(self, agent: int, velocity=(0.0, 1.2, 0.0)) -> None:
        """A short impulse: add `velocity` (m/s, world frame) to the agent's pelvis."""
        self.episode.events.append((self.step_count, self.world.push(agent, velocity)))

    def attention(self) -> np.ndarray:
        """Kept-edge weights of the last sampling, (layers 2, agents 2, heads, 15, 15): per IG
        layer (window, history) the mean over its queries; head h holds the edges of its chunk
        of frames, summed over those frames (sig_attention.py). Zeros with RS."""
        heads = self.cfg.sig_heads
        out = np.zeros((2, 2, heads, C.N_BODIES, C.N_BODIES), np.float32)
        for k, sig in enumerate(self.model.sig_modules()):
            att = sig.last_attention  # (2B, Lq, l_e, J, J); guided sampling runs 2 copies, conditional first
            if att is None:
                continue
            a = att[:2].mean(1)  # (2, l_e, J, J)
            frames = a.shape[1]
            if frames % heads == 0:
                out[k] = a.reshape(2, heads, frames // heads, *a.shape[2:]).sum(2).float().numpy()
            else:  # a head's edges do not line up with whole frames: all heads together
                out[k] = (a.sum(1, keepdim=True) / heads).expand(2, heads, *a.shape[2:]).float().numpy()
        return out

    def step(self) -> StepInfo:
        timings, sampled = {}, False
        if self.hold_from is not None and not self.holding and self.step_count - self.prompt_step >= self.hold_from:
            self.follower.hold(np.array([0]), self.history[-1][0][None], 1)  # the prompt's clock ran out: the tracker holds the pair
            self.holding, self.plan = True, []
        clock = self.step_count - self.prompt_step
        leading = self.lead_in is not None and bool(self.lead_in.active([0], [clock])[0])
        if self.holding:
            from interagent.plan_tracking import world_body_states

            target = self.follower.targets(world_body_states(self.world), np.array([0]), np.array([0]))[0]
        elif leading:  # the lead-in: the tracker follows the prompt's clip, nothing is sampled
            from interagent.plan_tracking import world_body_states

            target = self.lead_in.targets(world_body_states(self.world), [0], [clock])[0]
        else:
            if not self.plan:
                timings = self.plan_actions()
                sampled = True
            frame = self.execute - len(self.plan)  # the planned frame this step executes
            target = self.plan.pop(0)
            if self.weights.any():
                from interagent.plan_tracking import blend_targets, world_body_states

                tracker = self.follower.targets(world_body_states(self.world), np.array([0]), np.array([frame]))[0]
                target = blend_targets(target, tracker, self.weights)
        if not np.isfinite(target).all():  # a sampled window gone bad (NaN / inf): report it, do not execute it
            return self._blown_up(timings, sampled)
        guarded = np.zeros(2, bool)
        if self.guard is not None and not leading:  # the guard watches the model, from the lead-in's hand-over
            target, guarded = self._guarded(target)
        target = np.clip(target, *_limits())
        t0 = time.perf_counter()
        self.world.step_control(target)
        self.step_count += 1
        if self.pinned is not None:
            self._apply_pin(self.step_count)
        timings["physics_s"] = time.perf_counter() - t0
        qpos, qvel = self._state()
        unstable = not (np.isfinite(qpos).all() and np.isfinite(qvel).all())
        d = self.world.data
        fell = tuple(bool(fell_from_heights(d.xpos[a.body_ids[0], 2], d.xpos[a.body_ids[HEAD], 2])) for a in self.world.agents)
        if unstable:  # a blown-up simulation: stop here, keep the last good state
            self.world.reset(self.history[-1][0])
        else:
            self._remember()
        ep = self.episode
        ep.qpos.append(qpos)
        ep.qvel.append(qvel)
        ep.actions.append(target)
        att = self.attention()  # held by the tracker, or in the lead-in, the model attends to nothing: no edges to draw
        ep.attention.append((np.zeros_like(att) if self.holding or leading else att).astype(np.float16))
        return StepInfo(time=d.time, fell=fell, unstable=unstable, sampled=sampled, timings=timings, guarded=tuple(bool(g) for g in guarded))

    def _guarded(self, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The balance guard's step (`guard.BalanceGuard.step`): the targets (2, 28) with the
        agents it holds set by its policy, and its mask (2,); a replayed agent is never taken.
        Once the tracker holds the pair (the prompt's clock run out) the guard takes a shoved
        agent from it, and the hold starts again where the pair stands when the guard hands
        it back. An agent newly taken is an event."""
        from interagent.plan_tracking import world_body_states

        free = np.array([[self.pinned is None or self.pinned[0] != a for a in (0, 1)]])
        before = self.guard.on[0].copy()
        out, kept = self.guard.step(np.array([0]), world_body_states(self.world), self.history[-1][0][None], free, target[None])
        for a in np.flatnonzero(kept[0] & ~before):
            self.episode.events.append((self.step_count, f"agent {a} caught by the balance guard"))
        if self.holding and (before & ~kept[0]).any():
            self.follower.hold(np.array([0]), self.history[-1][0][None], 1)
        return out[0], kept[0]

    def _blown_up(self, timings: dict, sampled: bool) -> StepInfo:
        """The step of a non-finite sampled window: nothing is executed or recorded, the plan
        is dropped and the step is reported unstable (the caller stops or resets)."""
        self.plan = []
        self.episode.events.append((self.step_count, "non-finite actions sampled"))
        return StepInfo(time=self.world.data.time, fell=(False, False), unstable=True, sampled=sampled, timings=timings)


# ---- the pieces every closed loop shares (this controller and batched_control) -----------------


def is_snapping(encoder) -> bool:
    """Whether a text encoder reads each prompt as the nearest training phrasing."""
    from interagent.model.text import NearestTextEncoder

    return isinstance(encoder, NearestTextEncoder)


def reading(encoder, text_snap: bool):
    """The text encoder a controller reads its prompts with: `encoder`, or with `text_snap` the
    same reading each prompt as the nearest training phrasing (`model.text.NearestTextEncoder`)."""
    from interagent.model.text import NearestTextEncoder

    return NearestTextEncoder(encoder) if text_snap and not is_snapping(encoder) else encoder


def checkpoint_parts(path: str | Path, sig_ratio: float | None = None, cache=None, progress=None) -> tuple:
    """(model, normalisers, metadata, text encoder) of an Inter-DiT checkpoint, through `cache`
    (a model.checkpoint.LoadedModels; a new one if None), the model keeping ratio `sig_ratio`
    of the IG edges per query if given (its own copy: other controllers may share the weights
    at another ratio); `progress(fraction, text)` hears how far it got."""
    from interagent.model.checkpoint import LoadedModels, checkpoint_name

    model, norms, meta, encoder = (cache or LoadedModels()).get(path, progress)
    if sig_ratio is not None:
        model = copy.deepcopy(model)
        for sig in model.sig_modules():
            sig.ratio = sig_ratio
    if progress is not None:
        progress(0.9, f"building the {checkpoint_name(path)} world")
    return model, norms, meta, encoder


def with_follower(path: str | Path, settings: dict) -> dict:
    """A controller's `settings` for the checkpoint at `path`; the tracked or blended execution
    without a follower given gets `follower_beside(path)`."""
    if settings.get("execution", "actions") != "actions" and settings.get("follower") is None:
        return {**settings, "follower": follower_beside(path)}
    return settings


def checked_guard(guard, rows: int):
    """A controller's balance guard: None (or False) for none, else a `guard.BalanceGuard` of
    `rows` rows; `True` is refused here (`from_checkpoint(..., guard=True)` builds the guard
    beside the checkpoint)."""
    if guard is None or guard is False:
        return None
    if guard is True:
        raise ValueError("guard=True needs the checkpoint to find the balance policy: build the controller with from_checkpoint, or pass a guard.BalanceGuard")
    if guard.on.shape[0] != rows:
        raise ValueError(f"the balance guard has {guard.on.shape[0]} rows, the controller drives {rows}")
    return guard


def with_guard(path: str | Path, settings: dict, rows: int) -> dict:
    """A controller's `settings` for the checkpoint at `path`: `guard=True` becomes the balance
    guard of `rows` rows beside it (`guard.BalanceGuard.beside`); False or None: none."""
    guard = settings.get("guard")
    if guard is True:
        from interagent.guard import BalanceGuard

        return {**settings, "guard": BalanceGuard.beside(path, rows)}
    return {**settings, "guard": guard or None}


def checked_lead_in(lead_in, rows: int):
    """A controller's lead-in: None (or 0 seconds) for none, else a `lead_in.LeadIn` of `rows`
    rows; a number of seconds is refused here (`from_checkpoint(..., lead_in=S)` builds it beside
    the checkpoint)."""
    if lead_in is None or (isinstance(lead_in, (int, float)) and lead_in == 0):
        return None
    if isinstance(lead_in, (int, float)):
        raise ValueError("lead_in=S needs the checkpoint to find the tracker: build the controller with from_checkpoint, or pass a lead_in.LeadIn")
    if lead_in.rows != rows:
        raise ValueError(f"the lead-in has {lead_in.rows} rows, the controller drives {rows}")
    return lead_in


def with_lead_in(path: str | Path, settings: dict, cfg, encoder, rows: int) -> dict:
    """A controller's `settings` for the checkpoint at `path` (model config `cfg`): `lead_in`
    seconds (None: the model's own, `cfg.lead_in_s`) become the `lead_in.LeadIn` of `rows` rows
    beside it, with the model's text encoder (and `lead_in_before_act` seconds, its margin before
    each clip's act, where given); 0 seconds: none."""
    settings = dict(settings)
    lead_in, before_act = settings.get("lead_in"), settings.pop("lead_in_before_act", None)
    if lead_in is None or isinstance(lead_in, (int, float)):
        from interagent.lead_in import LeadIn, checked_lead_in_s

        seconds = checked_lead_in_s(cfg.lead_in_s if lead_in is None else lead_in)
        return {**settings, "lead_in": LeadIn.beside(path, seconds, encoder, rows, before_act_s=before_act) if seconds > 0 else None}
    return settings


def follower_beside(path: str | Path):
    """The tracker beside the Inter-DiT checkpoint at `path` (tracker.safetensors in its folder),
    else the shipped one (a run's checkpoint has none beside it), as the
    `plan_tracking.StateFollower` of the tracked execution."""
    from interagent import paths
    from interagent.plan_tracking import StateFollower
    from interagent.tracking.policy import load_tracker

    candidates = [Path(path).parent / "tracker.safetensors", paths.checkpoint_dir() / "tracker.safetensors"]
    tracker_file = next((f for f in candidates if f.is_file()), None)
    if tracker_file is None:
        raise FileNotFoundError(f"the tracked and blended executions need the tracker: neither {candidates[0]} nor {candidates[1]} exists (make it with `interagent track export`)")
    tracker, env_cfg, _ = load_tracker(tracker_file)
    return StateFollower(tracker, env_cfg)


def sampling_settings(cfg, steps=None, guidance=None, execute: int = DEFAULT_EXECUTE, rescale=None, guidance_interval=None,
                      temperature: float = 1.0, last_level=None, onset=None) -> dict:  # fmt: skip
    """The sampler's settings, the model config's own where not given: DDIM steps, guidance
    scale, guidance rescale (refused outside [0, 1]), guidance interval, the noise level of
    the last DDIM step (refused outside [0, 1); `diffusion.sampling_timesteps`), the predicted
    actions executed per sampling (1..m), and the temperature: the scale of the starting noise
    x_T (1: the model's distribution; 0: one deterministic window per history, whatever the seed),
    and the onset's (seconds, DDIM steps, guidance) (`onset_settings`)."""
    if not (np.isfinite(temperature) and 0.0 <= temperature <= MAX_TEMPERATURE):
        raise ValueError(f"the sampler's temperature must be a number in [0, {MAX_TEMPERATURE:g}], got {temperature}")
    rescale = cfg.guidance_rescale if rescale is None else rescale
    if not 0.0 <= rescale <= 1.0:
        raise ValueError(f"the guidance rescale must be in [0, 1], got {rescale}")
    _check_guidance(guidance)
    _check_steps(steps)
    return {"onset": onset_settings(cfg, onset), "steps": steps or cfg.sample_steps, "guidance": cfg.guidance if guidance is None else guidance, "rescale": rescale,
            "guidance_interval": cfg.guidance_interval if guidance_interval is None else checked_interval(guidance_interval),
            "last_level": cfg.sample_last_level if last_level is None else checked_last_level(last_level),
            "execute": max(1, min(execute, cfg.horizon)), "temperature": float(temperature)}  # fmt: skip


def _check_guidance(guidance, what: str = "the guidance scale") -> None:
    if guidance is not None and not (np.isfinite(guidance) and 0.0 <= guidance <= MAX_GUIDANCE):
        raise ValueError(f"{what} must be a number in [0, {MAX_GUIDANCE:g}], got {guidance}")


def _check_steps(steps, what: str = "the sampler's steps") -> None:
    if steps is not None and not (isinstance(steps, (int, np.integer)) and 1 <= steps <= MAX_SAMPLE_STEPS):
        raise ValueError(f"{what} must be a whole number in [1, {MAX_SAMPLE_STEPS}], got {steps}")


def onset_settings(cfg, onset=None) -> tuple[float, int, float]:
    """The onset sampler (seconds, DDIM steps, guidance): the samplings in the first
    `seconds` of a prompt's clock take these steps and guidance instead of the sampler's own
    (config `onset_s`). `onset` (seconds, steps, guidance), any of them None, overrides
    the model's own; 0 seconds: no onset."""
    own = (cfg.onset_s, cfg.onset_steps, cfg.onset_guidance)
    seconds, steps, guidance = (o if v is None else v for o, v in zip(own, onset or (None, None, None)))
    _check_steps(steps, "the onset's steps")
    _check_guidance(guidance, "the onset's guidance scale")
    return checked_onset_s(seconds), int(steps), float(guidance)


def onset_with(onset: tuple[float, int, float], seconds=None, guidance=None) -> tuple[float, int, float]:
    """The onset (seconds, DDIM steps, guidance) with its length or its guidance changed,
    each checked as `onset_settings` checks it (the studio's onset sliders)."""
    _check_guidance(guidance, "the onset's guidance scale")
    old_s, steps, old_g = onset
    return (old_s if seconds is None else checked_onset_s(seconds)), int(steps), (old_g if guidance is None else float(guidance))


def sampler_at(settings, clock_s: float) -> tuple[int, float]:
    """(DDIM steps, guidance) of a sampling at `clock_s` seconds of the prompt's clock: the
    onset's within it, else the sampler's own. `settings` has `steps`, `guidance` and
    `onset` (a controller, or `sampling_settings`' dict through a namespace)."""
    seconds, steps, guidance = settings.onset
    return (steps, guidance) if clock_s < seconds - 1e-9 else (settings.steps, settings.guidance)


def window_shapes(cfg) -> dict[str, tuple]:
    """Shapes of one sample's predicted window: both agents, m frames, per modality."""
    return {"p": (2, cfg.horizon, C.PROPRIO_DIM), "e": (2, cfg.horizon, cfg.extero_dim), "a": (2, cfg.horizon, C.ACTION_DIM)}


def normalised_features(qpos: np.ndarray, qvel: np.ndarray, cfg, norms: dict) -> dict[str, torch.Tensor]:
    """Raw states (..., 2, 35) / (..., 2, 34) -> the model's normalised features {"p": (..., 2, 223),
    "e": (..., 2, E)}: each frame's are its own."""
    return {k: norms[k].normalize(v) for k, v in state_features(qpos, qvel, cfg.extero).items()}


def history_window(qpos: np.ndarray, qvel: np.ndarray, cfg, norms: dict, clock=0.0) -> dict:
    """History frames qpos (B, L, 2, 35) / qvel (B, L, 2, 34) -> the model's normalised
    history {"p": (B, 2, L, 223), "e": (B, 2, L, E)}, and for a model with the prompt's clock
    "clock" (B,): `clock`, the seconds since the prompt began (a number or one per row)."""
    return window_of_features(normalised_features(qpos, qvel, cfg, norms), cfg, clock)


def window_of_features(features: dict[str, torch.Tensor], cfg, clock=0.0, actor=0) -> dict:
    """The history window of frames' normalised features (B, L, 2, ·) (`normalised_features`):
    as `history_window` gives it; with `cfg.agent_roles`, "actor" (B,), the slot that acts
    (a number or one per row; `actor_slot`)."""
    hist = {k: v.transpose(1, 2) for k, v in features.items()}  # (B, L, 2, ·) -> (B, 2, L, ·)
    rows = next(iter(features.values())).shape[0]
    if cfg.clock_s > 0:
        hist["clock"] = torch.as_tensor(np.broadcast_to(np.asarray(clock, np.float32), (rows,)).copy())
    if cfg.agent_roles:
        hist["actor"] = torch.as_tensor(np.broadcast_to(np.asarray(actor, np.int64), (rows,)).copy())
    return hist


def actor_slot(pin, cfg) -> int:
    """Which agent acts in an episode of a model with roles (config.agent_roles; 0 for one
    without): agent 0, unless an agent is pinned to a clip (`pin` = (agent, clip, ...)); then
    the clip's own actor (`data.actor_of`), whether that is the replayed agent (the free one
    reacts as its partner) or the free one."""
    from interagent.model.data import actor_of

    return actor_of(pin[1].qpos()) if cfg.agent_roles and pin is not None else 0


class HistoryFrame(tuple):
    """(qpos (2, 35), qvel (2, 34)) of one control frame in a controller's history; `features`,
    its normalised model features, are computed once, by the first sampling that reads the
    frame (each frame is read by many samplings)."""

    features: dict | None = None


def replay_window(clip: MotionClip, clip_qvel: np.ndarray, agent: int, step: int, cfg, norms: dict) -> torch.Tensor:
    """The pinned agent's normalised proprioception over the window after control step
    `step`, (m, 223): what inpainting writes into every predicted clean window."""
    f = np.minimum(step + np.arange(cfg.horizon + 1), clip.num_frames - 1)  # the pinned agent's current frame, then the window's
    p = state_features(clip.qpos()[f][None], clip_qvel[f][None], cfg.extero)["p"][0, :, agent]
    if cfg.state == "residual":
        return norms["dp"].normalize(p[1:] - p[:1])
    return norms["p"].normalize(p[1:])


def pin_overwrite(mask: np.ndarray, replay: torch.Tensor):
    """Inpainting hook of `diffusion.sample`: the proprioception of the pinned agents
    (`mask` (B, 2) True) is replaced by `replay` (B or 1, 1 or 2, m, 223, broadcast over the
    agents it does not pin); actions are left to the model."""
    keep = torch.from_numpy(np.asarray(mask))[:, :, None, None]

    def overwrite(x0: dict) -> dict:
        return {**x0, "p": torch.where(keep, replay, x0["p"])}

    return overwrite


def decode_states(p: torch.Tensor, hist_p: torch.Tensor, norms: dict, cfg) -> np.ndarray:
    """Predicted normalised proprioception (B, 2, m, 223) -> raw features; residual states
    are relative to the current frame's, the newest of the normalised history hist_p (B, 2, L, 223)."""
    if cfg.state == "residual":
        return (norms["dp"].denormalize(p) + norms["p"].denormalize(hist_p[:, :, -1:])).numpy()
    return norms["p"].denormalize(p).numpy()


def decode_actions(a: torch.Tensor, norms: dict, cfg, qpos_now: np.ndarray) -> np.ndarray:
    """Predicted normalised actions (B, 2, m, 28) -> PD targets in radians; residual actions
    are relative to the joint angles of the current state qpos_now (B, 2, 35)."""
    actions = norms["a"].denormalize(a).numpy()
    if cfg.action == "residual":
        actions = actions + qpos_now[:, :, None, 7:]
    return actions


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
    timing["other_s"] = wall - sum(timing.values())  # recording, fall checks, pinning, Python
    return {"fell": any(f is not None for f in fell_at), "fell_at_step": fell_at, "unstable": unstable, "steps": k + 1,
            "rtf": round(sim / wall, 3), "wall_s": round(wall, 3), **{k: round(v, 3) for k, v in timing.items()}}  # fmt: skip


def teacher_forced_error(controller: Controller, data, rollouts: list[int], every: int = 6, texts: str = "own") -> dict:
    """Offline action accuracy: feed recorded rollout states (`data`, a model.data.Rollouts)
    into the history, sample the plan and compare its first action with the recorded clean
    PD target a_n, at every `every`-th frame. `hold_rms_rad` is the error of holding the
    current joint angles instead, the baseline a useful policy must beat by far.

    `texts` says which prompt the model gets: "own" (the rollout's first text), "empty" (the
    unconditional model: a zero embedding, as classifier-free guidance trains it) or "other"
    (the first text of a rollout of another kind): a model that reads the text does worse
    without it. Frames are also split at the clip's end (`hold_from_frame`): `during` is the
    interaction, `hold` the standing that follows."""
    if texts not in ("own", "empty", "other"):
        raise ValueError(f"texts must be own, empty or other, got {texts!r}")
    errors, hold, during = [], [], []
    kinds = [m["kind"] for m in data.meta]
    for r in rollouts:
        a, b = int(data.offsets[r]), int(data.offsets[r + 1])
        qpos, qvel, target = (np.asarray(x[a:b], dtype=np.float64) for x in (data.qpos, data.qvel, data.target))
        controller.reset(qpos[0])
        if texts == "other":
            other = next(i for i in range(r + 1, r + len(kinds)) if kinds[i % len(kinds)] != kinds[r]) % len(kinds)
            controller.set_prompt(data.meta[other]["texts"][0])
        else:
            controller.set_prompt(data.meta[r]["texts"][0])
        if texts == "empty":
            controller.text = torch.zeros_like(controller.text)
        end = data.meta[r].get("hold_from_frame") or (b - a)
        if controller.cfg.agent_roles:  # the rollout's own actor (its frames say who acts)
            from interagent.model.data import own_actor

            controller.actor = own_actor(qpos, data.meta[r])
        for n in range(0, b - a - 1, every):
            controller.history = deque([HistoryFrame((qpos[0], qvel[0]))] * controller.cfg.history, maxlen=controller.cfg.history)
            controller.history.extend(HistoryFrame(f) for f in zip(qpos[: n + 1], qvel[: n + 1]))
            controller.step_count = n  # the prompt's clock: the rollout's frame
            controller.plan_actions()
            errors.append(float(np.sqrt(np.mean((controller.plan[0] - target[n]) ** 2))))
            hold.append(float(np.sqrt(np.mean((qpos[n, :, 7:] - target[n]) ** 2))))
            during.append(n < end)
    controller.actor = actor_slot(controller.pinned, controller.cfg)
    controller.reset()
    e, h, d = np.array(errors), np.array(hold), np.array(during)
    ratio = lambda m: round(float(e[m].mean() / h[m].mean()), 3) if m.any() else None  # noqa: E731
    return {"texts": texts, "action_rms_rad": round(float(e.mean()), 4), "hold_rms_rad": round(float(h.mean()), 4),
            "error_over_hold": ratio(np.ones_like(d)), "error_over_hold_during": ratio(d), "error_over_hold_hold": ratio(~d),
            "samples": len(errors), "samples_during": int(d.sum())}  # fmt: skip
