"""Retrieval + tracker: the library clip whose text is nearest the prompt, followed in
simulation by the shipped tracking policy; and the tracking closed loop that every "make a clip,
then track it" baseline shares (`TrackedClipController`, whose clip source is a
`ClipRetriever` here or a kinematic model's `kinematic.ClipGenerator`).

It is a reference point the paper lacks: what "track a known clip" gives without generating
anything. The nearest text is taken in the text encoder's space (cosine similarity over every
text of every clip of the library's train split). The tracker sees its usual observation
(its own state against the next reference frame, `tracking.env.observation`); past the clip's
end the reference holds the last frame, as the rollout data do.

`TrackedClipController` has the calls of `control.Controller` that the closed loops use
(set_prompt, step, reset, push, episode, attention), so `generate`, the live session and the
studio run it as they run an Inter-DiT. What it cannot do, it refuses by name: reactive mode
(a pinned agent) needs a policy that reads a partner it does not control; the tracker follows
both agents of one clip. A new prompt mid-episode re-anchors the new clip on the pair where it
stands (a turn about the vertical and a shift that put the clip's first midpoint and facing
line on the pair's), and the tracker follows it from there.
"""

from __future__ import annotations

import numpy as np
import torch

from interagent.baselines import RETRIEVAL
from interagent.control import Episode, StepInfo
from interagent.motion.clip import MotionClip
from interagent.plan_tracking import world_body_states
from interagent.rules import REST_GAP, check_prompt, checked_gap, fell_from_heights
from interagent.sim import constants as C
from interagent.sim.kinematics import BodyState, skeleton
from interagent.sim.scene import build_world
from interagent.tracking.env import observation
from interagent.tracking.reference import ReferenceBank


class ClipRetriever:
    """The clips of one split of a motion library, searchable by text."""

    name = RETRIEVAL

    def __init__(self, lib, encoder, split: str = "train"):
        self.lib, self.encoder = lib, encoder
        self.ids = lib.clip_ids(split)
        if not self.ids:
            raise ValueError(f"the motion library has no {split} clips to retrieve from")
        owners, texts, kinds = [], [], []
        for i, cid in enumerate(self.ids):
            clip = lib.get(cid)
            kinds.append(clip.kind)
            for t in clip.texts:
                owners.append(i)
                texts.append(t)
        self.owners, self.texts, self.kinds = np.array(owners), texts, np.array(kinds)  # kinds: per clip
        emb = torch.cat([encoder.encode(texts[k : k + 256]).float() for k in range(0, len(texts), 256)])
        self.emb = torch.nn.functional.normalize(emb, dim=-1)

    def nearest(self, prompt: str) -> tuple[MotionClip, str, float]:
        """(clip, its nearest text, cosine similarity) for `prompt`."""
        q = torch.nn.functional.normalize(self.encoder.encode([check_prompt(prompt)]).float(), dim=-1)[0]
        k = int(torch.argmax(self.emb @ q))
        return self.lib.get(self.ids[self.owners[k]]), self.texts[k], float(self.emb[k] @ q)

    def clip_for(self, prompt: str, seed: int = 0) -> tuple[MotionClip, dict]:
        """The clip source's call: (the nearest text's clip, what to record of it); `seed` is unused."""
        clip, text, score = self.nearest(prompt)
        return clip, {"clip": clip.clip_id, "text": text, "similarity": round(score, 3)}


def anchored(clip: MotionClip, root_xy_now: np.ndarray) -> MotionClip:
    """`clip` turned about the vertical and shifted so that its first frame's pelvis midpoint and
    agent-0-to-agent-1 line lie on the pair's now (root_xy_now (2, 2))."""
    first = clip.root_pos[0, :, :2].astype(np.float64)
    d_clip, d_now = first[1] - first[0], root_xy_now[1] - root_xy_now[0]
    theta = np.arctan2(d_now[1], d_now[0]) - np.arctan2(d_clip[1], d_clip[0])
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    pos = clip.root_pos.astype(np.float64).copy()
    pos[..., :2] = (pos[..., :2] - first.mean(0)) @ rot.T + root_xy_now.mean(0)
    w, z = np.cos(theta / 2), np.sin(theta / 2)  # q_turn = (w, 0, 0, z), applied on the left
    q = clip.root_quat.astype(np.float64)
    quat = np.stack([w * q[..., 0] - z * q[..., 3], w * q[..., 1] - z * q[..., 2], w * q[..., 2] + z * q[..., 1], w * q[..., 3] + z * q[..., 0]], -1)
    return MotionClip(clip.clip_id, clip.kind, clip.texts, pos, quat, clip.dof, clip.fps, dict(clip.params))


class TrackedClipController:
    """A clip source + the tracker as a closed loop of one pair (see the module's docstring):
    `source.clip_for(prompt, seed) -> (clip, record)` gives the clip a prompt asks for, and
    `source.name` names the variant. It also
    runs a list of `batched_control.Job`s one at a time (`n` = 1, `run`), so `dit eval` and
    the tables take it where they take a `BatchedController`; an episode starts where its
    clip starts (the tracker needs the reference's first state), whatever the job's gap."""

    n = 1
    rescale = None
    guidance_interval = ()
    can_react = False

    def __init__(self, tracker, env_cfg, source, meta: dict | None = None, seed: int = 0, start_gap: float = REST_GAP):
        self.tracker, self.env_cfg, self.source = tracker, env_cfg, source
        self.seed, self.start_gap = seed, checked_gap(start_gap)
        self.checkpoint_meta = meta or {}
        self.guidance = None  # no sampler: the studio's guidance slider does not apply
        self.world = build_world()
        rng = skeleton().dof_range
        self.dof_lo, self.dof_hi = rng[:, 0], rng[:, 1]
        self.clip: MotionClip | None = None
        self.reset()

    # ---- the calls of a controller --------------------------------------------------------
    def reset(self, qpos: np.ndarray | None = None, start_gap: float | None = None) -> None:
        """A new episode: the followed clip's first frame (the rest pose at the clip's own gap),
        or the rest pose `start_gap` m apart before any prompt."""
        from interagent.motion.rest_pose import rest_qpos

        if start_gap is not None:
            self.start_gap = checked_gap(start_gap)
        if self.clip is not None:
            self._follow(self.clip)  # the clip as it came, not re-anchored
        start = self.bank.qpos[0] if self.clip is not None and qpos is None else (rest_qpos(self.start_gap) if qpos is None else qpos)
        self.world.reset(start)
        self.followed = []  # per prompt: the step, the prompt and its source's record of the clip
        self.episode = Episode(meta={"variant": self.source.name, "followed": self.followed})
        self.step_count, self.t = 0, 0

    def set_prompt(self, text: str) -> None:
        """The source's clip for `text` (retrieved or generated with the controller's seed); at the
        start of an episode the pair starts where it does, later it is re-anchored where the pair
        stands."""
        text = check_prompt(text)
        clip, record = self.source.clip_for(text, self.seed)
        if self.step_count == 0:
            self.clip = clip
            self.reset()
        else:
            d = self.world.data
            self.clip = clip
            self._follow(anchored(clip, np.stack([d.qpos[a.qpos][:2] for a in self.world.agents])))
            self.t = 0
        self.followed.append({"step": self.step_count, "prompt": text, **record})
        self.episode.prompts.append((self.step_count, text))

    def _follow(self, clip: MotionClip) -> None:
        self.bank = ReferenceBank.from_clips([clip])

    def pin(self, agent: int | None, clip: MotionClip | None = None) -> None:
        if agent is not None:
            raise ValueError(f"{self.source.name} + tracker cannot react to a pinned agent (the tracker follows both agents of one clip)")

    def push(self, agent: int, velocity=(0.0, 1.2, 0.0)) -> None:
        self.episode.events.append((self.step_count, self.world.push(agent, velocity)))

    def attention(self) -> np.ndarray:
        """No interaction-graph attention: zeros of the episode's shape (layers 2, agents 2, heads 1, 15, 15)."""
        return np.zeros((2, 2, 1, C.N_BODIES, C.N_BODIES), np.float16)

    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.world.data
        return np.stack([d.qpos[a.qpos] for a in self.world.agents]), np.stack([d.qvel[a.qvel] for a in self.world.agents])

    def step(self) -> StepInfo:
        if self.clip is None:
            raise RuntimeError(f"set a prompt first: {self.source.name} needs a text to make the clip the tracker follows")
        d = self.world.data
        me = world_body_states(self.world)
        f = min(self.t + 1, self.bank.length[0] - 1)
        b = self.bank
        ref = BodyState(*(torch.from_numpy(x[f : f + 1]) for x in (b.body_pos, b.body_rot, b.body_linvel, b.body_angvel)))
        action = self.tracker.act(observation(me, ref), deterministic=True)[0].numpy()
        target = np.clip(b.qpos[f][..., 7:] + self.env_cfg.action_scale * action, self.dof_lo, self.dof_hi)
        self.world.step_control(target)
        self.step_count += 1
        self.t += 1
        qpos, qvel = self._state()
        unstable = not (np.isfinite(qpos).all() and np.isfinite(qvel).all())
        fell = tuple(bool(fell_from_heights(d.xpos[a.body_ids[0], 2], d.xpos[a.body_ids[C.BODY_INDEX["head"]], 2])) for a in self.world.agents)
        ep = self.episode
        ep.qpos.append(qpos)
        ep.qvel.append(qvel)
        ep.actions.append(target)
        ep.attention.append(self.attention())
        return StepInfo(time=d.time, fell=fell, unstable=unstable, sampled=False, timings={})

    def run(self, jobs: list, seconds: float) -> list[dict]:
        """The episodes of `jobs` (batched_control.Job: text, seed, pushes; a pinned job is
        refused), as `BatchedController.run` returns them."""
        import time

        out = []
        for job in jobs:
            if job.pin is not None:
                self.pin(job.pin[0])
            self.seed = int(job.seed)  # a generated clip's seed
            self.reset()
            self.set_prompt(job.text)
            pushes = {p[0]: p for p in job.pushes}
            steps, fell_at, start = max(1, int(round(seconds * C.CONTROL_HZ))), [None, None], time.perf_counter()
            unstable = False
            for k in range(steps):
                if k in pushes:
                    self.push(pushes[k][1], pushes[k][2])
                info = self.step()
                fell_at = [k if f and a is None else a for f, a in zip(info.fell, fell_at)]
                if info.unstable:
                    unstable = True
                    break
            wall = time.perf_counter() - start
            ep = self.episode
            out.append({"qpos": np.asarray(ep.qpos, np.float32), "qvel": np.asarray(ep.qvel, np.float32), "actions": np.asarray(ep.actions, np.float32),
                        "fell": any(f is not None for f in fell_at), "fell_at_step": fell_at, "unstable": unstable, "steps": len(ep.qpos),
                        "rtf": round(len(ep.qpos) / C.CONTROL_HZ / wall, 3), "batch_rtf": round(len(ep.qpos) / C.CONTROL_HZ / wall, 3),
                        "wall_s": round(wall, 3), "followed": list(self.followed)})  # fmt: skip
        return out
