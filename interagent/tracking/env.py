"""Batched two-humanoid tracking environments on MuJoCo's threaded `mujoco.batch.Batch`.

Each of `num_envs` simulations holds a pair tracking one reference clip. Both agents are
driven by one shared policy, so the policy sees 2 * num_envs samples per step.

* Reset: reference-state initialisation at a random frame of a clip drawn by the curriculum
  (PHC-style: clips that keep failing are drawn more often).
* Action: a residual around the next reference pose, PD target = ref dof + action_scale * a,
  clipped to the joint ranges. A residual keeps the untrained policy near the reference and
  leaves it the job of balance.
* Observation of agent k (all in its heading frame): its proprioception (223), its FIG to the
  other agent (675), and the next reference: body position, orientation (6D) and velocity
  offsets of its own bodies (45 + 90 + 45), the other agent's reference bodies relative to its
  pelvis (45) and its reference pelvis height (1): 1124 numbers.
* Shoves (`push_rate`, off by default): during training an env's pair is shoved at random,
  on average `push_rate` times per simulated second, one agent's pelvis given a horizontal
  velocity of `push_mps` in a random direction, as PHC and PDP perturb their trackers; the
  reference goes on, so the policy learns to recover and catch up. For `push_grace_s` after a
  shove the pair may drift up to `push_drift` from the reference before the episode ends (a
  shoved pelvis moves 0.3-0.5 m before it can stop, past `max_drift`: without the grace the
  shove ends the episode and the policy never sees itself recover). Evaluation never shoves.
* Termination: a fall (`rules.fell_from_heights`: the pelvis or the head too low), or a mean body position
  error above `max_drift` (lost track), or a blow-up (a non-finite state, or one MuJoCo
  reset as unstable); reaching the clip's last frame truncates the episode. Both agents end
  together, as they share one world.

Reading the stepped states, the observation and the reward are a few hundred small tensor
ops; with `compile` on (the default) torch.compile fuses each of the three into a few loops
(about 2x faster on 128 pairs), and the env falls back to running them op by op, with a
warning, where no C++ compiler is available.
"""

from __future__ import annotations

import logging
import warnings
from contextlib import contextmanager
from dataclasses import dataclass

import mujoco
import mujoco.batch
import numpy as np
import torch

from interagent import features as F
from interagent.rules import fell_from_heights
from interagent.sim import constants as C
from interagent.sim.kinematics import BodyState, skeleton
from interagent.sim.scene import build_world
from interagent.tracking.reference import ReferenceBank
from interagent.tracking.rewards import RewardConfig, tracking_reward

OBS_DIM = C.PROPRIO_DIM + C.FIG_EDGES * 3 + 45 + 90 + 45 + 45 + 1  # 1124
HEAD = C.BODY_INDEX["head"]


WARP_STEPS = (0, 1, 2)
"""The frames a warped reference may advance per control step (`TrackingEnv._warp_clock`)."""
WARP_MARGIN_M = 0.002
"""How much nearer (m, mean pelvis distance) another advance must bring the reference than one frame."""


@dataclass(frozen=True)
class EnvConfig:
    num_envs: int = 64
    """Simulated pairs stepped together."""
    threads: int = 2
    """MuJoCo stepping threads."""
    action_scale: float = 0.25
    """Radians of PD-target offset per unit of action."""
    max_drift: float = 0.5
    """m: mean body position error beyond which an episode ends."""
    random_start: bool = True
    """Start at a random frame (training) or at frame 0 (evaluation)."""
    curriculum_floor: float = 0.1
    """Every clip keeps at least this sampling weight next to its failure rate."""
    push_rate: float = 0.0
    """Shoves per simulated second per pair (training only); 0: none."""
    push_mps: tuple[float, float] = (0.3, 0.9)
    """m/s: the range of a shove's horizontal speed."""
    push_drift: float | None = None
    """m: the drift limit for `push_grace_s` after a shove (None: `max_drift`)."""
    push_grace_s: float = 2.0
    """s: how long after a shove `push_drift` replaces `max_drift`."""
    recovery_reward: bool = False
    """Within `push_grace_s` of a shove, reward staying upright (`recovery_reward`) instead of
    tracking the reference: the step a recovery needs is not punished as a pose error."""
    reward: RewardConfig = RewardConfig()
    compile: bool = True
    """Fuse the state reading, observation and reward with torch.compile (same results)."""

    def __post_init__(self):
        if not self.curriculum_floor > 0:
            raise ValueError(f"the curriculum floor must be > 0 (every clip keeps some chance of being drawn), got {self.curriculum_floor}")
        if not self.push_rate >= 0 or not 0 <= self.push_mps[0] <= self.push_mps[1]:
            raise ValueError(f"shoves need a rate >= 0 and a speed range 0 <= lo <= hi, got rate {self.push_rate}, speeds {self.push_mps}")
        if not (self.push_drift is None or self.push_drift > 0) or not self.push_grace_s >= 0:
            raise ValueError(f"a shove's drift limit must be > 0 m and its grace >= 0 s, got {self.push_drift} m, {self.push_grace_s} s")


NEVER_SHOVED = np.iinfo(np.int64).min // 2
"""`TrackingEnv.shoved_t` of an env not shoved in its episode: any step minus it is past every grace."""


class _Fused:
    """`fn` through torch.compile, for any batch size; `fn` itself where compiling fails."""

    def __init__(self, fn):
        self.fn, self.compiled, self.failed = fn, None, False

    def __call__(self, *args):
        if not self.failed:
            try:
                if self.compiled is None:
                    logging.getLogger("torch.utils.cpp_extension").setLevel(logging.ERROR)  # a CPU build's CUDA_HOME notice
                    self.compiled = torch.compile(self.fn, dynamic=True)
                return self.compiled(*args)
            except Exception as e:  # no compiler: the same ops, one by one
                self.failed = True
                warnings.warn(f"torch.compile failed ({type(e).__name__}); the tracking env runs eagerly", RuntimeWarning)
        return self.fn(*args)


@contextmanager
def torch_threads(n: int):
    """Run torch ops on n threads inside the block. The env's features are many small ops:
    on one thread they are faster, and no idle OpenMP worker spins against MuJoCo's stepping
    threads between them (the policy update keeps its own thread count)."""
    old = torch.get_num_threads()
    if old != n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if old != n:
            torch.set_num_threads(old)


def _rows(state: BodyState, ids: np.ndarray) -> BodyState:
    return BodyState(state.pos[ids], state.rot[ids], state.linvel[ids], state.angvel[ids])


def _cat(a: BodyState, b: BodyState) -> BodyState:
    return BodyState(*(torch.cat([x, y]) for x, y in zip((a.pos, a.rot, a.linvel, a.angvel), (b.pos, b.rot, b.linvel, b.angvel))))


def observation(me: BodyState, ref: BodyState) -> torch.Tensor:
    """(N, 2, 1124) observations of body states `me` against their next reference frames `ref`."""
    h_inv = F.heading_inverse(me)  # (N, 2, 3, 3)
    n = me.pos.shape[0]
    proprio = F.proprioception(me, h_inv)
    other = BodyState(*(x.flip(1) for x in (me.pos, me.rot, me.linvel, me.angvel)))
    fig, _ = F.interaction_graph(me, other, velocities=False, h_inv=h_inv)
    offsets = torch.cat([ref.pos - me.pos, ref.linvel - me.linvel, ref.pos.flip(1) - me.pos[:, :, :1]], dim=-2)
    d_pos, d_vel, other_ref = F.to_frame(h_inv, offsets).split(C.N_BODIES, dim=-2)
    d_rot = (me.rot.transpose(-1, -2) @ ref.rot[..., :2]).transpose(-1, -2)  # 6D: the first two columns only
    obs = torch.cat(
        [proprio, fig.reshape(n, 2, -1), d_pos.reshape(n, 2, -1), d_rot.reshape(n, 2, -1),
         d_vel.reshape(n, 2, -1), other_ref.reshape(n, 2, -1), ref.pos[:, :, 0, 2:3]],
        dim=-1,
    )  # fmt: skip
    return obs.float()


def recovery_reward(sim: BodyState, ref: BodyState) -> torch.Tensor:
    """(N, 2) the reward of staying upright after a shove: exp(-8 (1 - u_z)), u the unit
    pelvis-to-head vector (0.62 at a 20-degree lean), times exp(-20 d^2), d how far the head is
    below the reference's (m), times exp(-0.5 |v|^2), v the mean body velocity's horizontal
    part (m/s): upright, tall and coming to rest, wherever the feet have gone."""
    up = sim.pos[:, :, HEAD] - sim.pos[:, :, 0]
    uz = up[..., 2] / up.norm(dim=-1).clamp_min(1e-6)
    sag = (ref.pos[:, :, HEAD, 2] - sim.pos[:, :, HEAD, 2]).clamp_min(0.0)
    v = sim.linvel.mean(-2)[..., :2]
    return torch.exp(-8.0 * (1.0 - uz)) * torch.exp(-20.0 * sag**2) * torch.exp(-0.5 * (v**2).sum(-1))


def body_states(xpos, xmat, cvel, com, body, root) -> tuple[torch.Tensor, ...]:
    """Body frames (pos, rot, linvel, angvel), (N, 2, 15, ·) float32, from MuJoCo's outputs
    (N, nbody, ·) for body indices `body` (2, 15) and their tree roots `root`. cvel is an
    (angular, linear) velocity at the subtree centre of mass; moved to the body origin:
    v(x) = v(c) + w x (x - c)."""
    pos, cv = xpos[:, body], cvel[:, body]
    ang = cv[..., :3]
    lin = cv[..., 3:] + torch.linalg.cross(ang, pos - com[:, root])
    rot = xmat[:, body].reshape(pos.shape[:3] + (3, 3))
    return tuple(x.float() for x in (pos, rot, lin, ang))


def body_index(world) -> tuple[torch.Tensor, torch.Tensor]:
    """Both agents' MuJoCo body ids (2, 15) and their tree roots (2, 15): what `body_states`
    reads the pair's bodies by."""
    body = np.stack([a.body_ids for a in world.agents])
    return torch.from_numpy(body), torch.from_numpy(world.model.body_rootid[body])


def assess(sim: BodyState, ref: BodyState, cfg: RewardConfig) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """Reward terms, mean body position error (N, 2) in m and fall flags (N,) of stepped
    states against their reference frames."""
    err = (sim.pos - ref.pos).norm(dim=-1).mean(-1)
    fell = fell_from_heights(sim.pos[:, :, 0, 2], sim.pos[:, :, HEAD, 2]).any(1)
    return tracking_reward(sim, ref, cfg), err, fell


class TrackingEnv:
    def __init__(self, bank: ReferenceBank, cfg: EnvConfig = EnvConfig(), seed: int = 0):
        self.bank, self.cfg = bank, cfg
        self.rng = np.random.default_rng(seed)
        self.world = build_world()
        m = self.world.model
        self.batch = mujoco.batch.Batch(m, cfg.num_envs, nthread=cfg.threads, persistent=True)
        self.qpos, self.qvel, self.ctrl, self.time = (self.batch.bind(n) for n in ("qpos", "qvel", "ctrl", "time"))
        self._control_dt = C.SUBSTEPS * m.opt.timestep
        # Outputs of every call: MuJoCo's own body frames and com-based velocities.
        self.xpos, self.xmat, self.cvel, self.subtree_com = (self.batch.bind(n) for n in ("xpos", "xmat", "cvel", "subtree_com"))
        self.body_idx, self.root_of = body_index(self.world)  # (2, 15) each
        with warnings.catch_warnings():  # read-only views of MuJoCo's outputs, never written through
            warnings.simplefilter("ignore", UserWarning)
            self._raw = [torch.from_numpy(x) for x in (self.xpos, self.xmat, self.cvel, self.subtree_com)]
        kernels = (body_states, observation, assess)
        self._kernels = tuple(_Fused(k) for k in kernels) if cfg.compile else kernels
        self.qpos_idx = np.stack([np.r_[a.qpos] for a in self.world.agents])  # (2, 35)
        self.qvel_idx = np.stack([np.r_[a.qvel] for a in self.world.agents])
        self.ctrl_idx = np.stack([np.r_[a.ctrl] for a in self.world.agents])
        rng_ = skeleton().dof_range
        self.dof_lo, self.dof_hi = rng_[:, 0], rng_[:, 1]
        n = cfg.num_envs
        self.clip = np.zeros(n, dtype=np.int64)
        self.t = np.zeros(n, dtype=np.int64)
        self.t0 = np.zeros(n, dtype=np.int64)
        self.shoved_t = np.full(n, NEVER_SHOVED)  # the step of each env's last shove
        self.warp = np.zeros(n, bool)
        """Per env, whether its reference's clock waits for the pair (`_warp_clock`): set by a
        closed-loop collection whose driver may lag behind its clip, never in training."""
        self.fail_rate = np.full(bank.n_clips, 0.5)
        self.ep_return = np.zeros(n)
        self.ep_err = np.zeros(n)
        self.ep_len = np.zeros(n, dtype=np.int64)
        self.finished: list[dict] = []  # episodes that ended since the last `pop_finished`
        self.reset_envs(np.arange(n))

    # ---- state ---------------------------------------------------------------------------
    def sim_state(self, ids: np.ndarray | None = None) -> BodyState:
        """Body states of both agents in every env (or in envs `ids`), (N, 2, 15, ·), float32,
        from MuJoCo's own outputs (stepping ends with the velocity stage, so they describe the
        current state); see `body_states`."""
        raw = self._raw if ids is None else [x[torch.from_numpy(ids)] for x in self._raw]
        return BodyState(*self._kernels[0](*raw, self.body_idx, self.root_of))

    def ref_state(self, offset: int = 0, ids: np.ndarray | None = None) -> BodyState:
        e = slice(None) if ids is None else ids
        f = self.bank.frame(self.clip[e], self.t[e] + offset)
        b = self.bank
        return BodyState(*(torch.from_numpy(x[f]) for x in (b.body_pos, b.body_rot, b.body_linvel, b.body_angvel)))  # float32

    def sample_clips(self, k: int) -> np.ndarray:
        w = self.fail_rate + self.cfg.curriculum_floor
        return self.rng.choice(self.bank.n_clips, size=k, p=w / w.sum())

    def reset_envs(self, ids: np.ndarray, clips: np.ndarray | None = None) -> None:
        if len(ids) == 0:
            return
        clips = self.sample_clips(len(ids)) if clips is None else clips
        length = self.bank.length[clips]
        start = (self.rng.integers(0, np.maximum(length - 10, 1)) if self.cfg.random_start else np.zeros(len(ids), dtype=np.int64))
        self.clip[ids], self.t[ids], self.t0[ids] = clips, start, start
        self.shoved_t[ids] = NEVER_SHOVED
        f = self.bank.frame(clips, start)
        qpos = self.qpos[ids]
        qvel = self.qvel[ids]
        qpos[:, self.qpos_idx] = self.bank.qpos[f]
        qvel[:, self.qvel_idx] = self.bank.qvel[f]
        self.qpos[ids], self.qvel[ids] = qpos, qvel
        ctrl = self.ctrl[ids]
        ctrl[:, self.ctrl_idx] = self.bank.qpos[f][..., 7:]
        self.ctrl[ids] = ctrl
        self.batch.forward(ids, stage=mujoco.mjtStage.mjSTAGE_VEL)
        self.ep_return[ids] = 0.0
        self.ep_err[ids] = 0.0
        self.ep_len[ids] = 0

    # ---- observation ---------------------------------------------------------------------
    def observe(self, sim: BodyState | None = None, ids: np.ndarray | None = None) -> torch.Tensor:
        """(N, 2, 1124) float32 observations of both agents, in every env or in envs `ids`
        (`sim`, when given, is theirs)."""
        with torch_threads(1):
            return self._observe(self.sim_state(ids) if sim is None else sim, self.ref_state(1, ids))

    def _observe(self, me: BodyState, ref: BodyState) -> torch.Tensor:
        return self._kernels[1](me, ref)

    # ---- stepping ------------------------------------------------------------------------
    def targets(self, action: np.ndarray) -> np.ndarray:
        """PD targets (N, 2, 28) for actions (N, 2, 28)."""
        f = self.bank.frame(self.clip, self.t + 1)
        target = self.bank.qpos[f][..., 7:] + self.cfg.action_scale * action
        return np.clip(target, self.dof_lo, self.dof_hi)

    def step(self, action) -> tuple[torch.Tensor, torch.Tensor, np.ndarray, np.ndarray, dict]:
        """Advance one control step. Returns (obs, reward (N, 2), terminated (N,), truncated (N,),
        info). Ended envs ('done_ids') are reset, and `obs` is already theirs after the reset;
        for the truncated ones ('trunc_ids') info holds the observation before the reset
        ('final_obs'), to bootstrap their values (a terminated episode needs none)."""
        with torch_threads(1):
            return self._step(action)

    def _step(self, action) -> tuple[torch.Tensor, torch.Tensor, np.ndarray, np.ndarray, dict]:
        action = np.asarray(action, dtype=np.float64).reshape(self.cfg.num_envs, 2, C.N_DOF)
        ctrl = self.ctrl.copy()
        ctrl[:, self.ctrl_idx] = self.targets(action)
        self.ctrl[:] = ctrl
        if self.cfg.push_rate > 0:
            self.shove(self.rng.random(self.cfg.num_envs) < self.cfg.push_rate * self._control_dt)
        start = self.time.copy()
        self.batch.step(nstep=C.SUBSTEPS, stage=mujoco.mjtStage.mjSTAGE_VEL)
        if self.warp.any():
            self._warp_clock()
        else:
            self.t += 1
        # A blow-up: MuJoCo resets a simulation whose state turns non-finite or huge to the
        # model's default pose (with a warning on stderr), so its clock restarts; or a state
        # is left non-finite. Such an env is parked in a finite pose before it is read, gets
        # reward 0, and its episode ends, flagged `unstable`.
        stable = (self.time > start + 0.5 * self._control_dt) & np.isfinite(self.qpos).all(1) & np.isfinite(self.qvel).all(1)
        if not stable.all():
            bad = np.flatnonzero(~stable)
            qpos, qvel = self.qpos[bad], self.qvel[bad]
            qpos[~np.isfinite(qpos).all(1)] = self.world.model.qpos0
            qvel[:] = 0.0
            self.qpos[bad], self.qvel[bad] = qpos, qvel
            self.batch.forward(bad, stage=mujoco.mjtStage.mjSTAGE_VEL)
        sim = self.sim_state()
        ref = self.ref_state(0)
        terms, err, fell = self._kernels[2](sim, ref, self.cfg.reward)
        if self.cfg.recovery_reward and self.cfg.push_rate > 0:
            grace = torch.from_numpy(self.in_grace())[:, None]
            terms["reward"] = torch.where(grace, recovery_reward(sim, ref).to(terms["reward"].dtype), terms["reward"])
        err = err.numpy()
        terminated = fell.numpy() | (err.max(1) > self.drift_limit()) | ~stable
        last = self.bank.length[self.clip] - 1
        truncated = ~terminated & ((self.t >= last) | (self.t0 + self.ep_len + 1 >= last))  # a warped clip lasts no longer than its own frames
        reward = terms["reward"].float() * torch.from_numpy(stable[:, None]).float()
        self.ep_return += reward.numpy().mean(1)
        self.ep_err += err.mean(1)
        self.ep_len += 1
        info = {f"reward/{k}": float(v.mean()) for k, v in terms.items()}
        info["mpjpe_m"] = float(err.mean())
        done = terminated | truncated
        if not done.any():
            return self._observe(sim, self.ref_state(1)), reward, terminated, truncated, info
        # One observation after the resets (most steps end some episode), for every env and,
        # in extra rows, for the truncated episodes' last states against their old clips
        # (read before the resets move their clocks), to bootstrap their values.
        ids, trunc = np.flatnonzero(done), np.flatnonzero(truncated)
        last, last_ref = _rows(sim, trunc), self.ref_state(1, trunc)
        info["done_ids"] = ids
        if not stable.all():
            info["unstable_ids"] = np.flatnonzero(~stable)
        self._record(ids, terminated[ids], ~stable[ids])
        self.reset_envs(ids)
        fresh = self.sim_state(ids)  # only the reset envs have moved since `sim`
        for x, y in zip((sim.pos, sim.rot, sim.linvel, sim.angvel), (fresh.pos, fresh.rot, fresh.linvel, fresh.angvel)):
            x[ids] = y
        if not len(trunc):
            return self._observe(sim, self.ref_state(1)), reward, terminated, truncated, info
        obs = self._observe(_cat(sim, last), _cat(self.ref_state(1), last_ref))
        info["final_obs"], info["trunc_ids"] = obs[self.cfg.num_envs :], trunc
        return obs[: self.cfg.num_envs], reward, terminated, truncated, info

    def _warp_clock(self) -> None:
        """Advance each env's reference by one frame, or for the envs with `warp` by the 0, 1
        or 2 frames (an online time warp, never backwards) that bring both agents' reference
        pelvises nearest the simulated ones on the floor, one frame unless another is nearer
        by WARP_MARGIN_M: a pair that walks slower than its clip (a driver lagging behind an
        approach) has the clip wait for it instead of losing it past `max_drift`."""
        w = np.flatnonzero(self.warp)
        now = self.qpos[w][:, self.qpos_idx][..., :2]  # (k, 2 agents, xy)
        cost = np.stack([np.linalg.norm(self.bank.qpos[self.bank.frame(self.clip[w], self.t[w] + s)][..., :2] - now, axis=-1).mean(-1)
                         for s in WARP_STEPS], 1)  # fmt: skip
        cost[:, WARP_STEPS.index(1)] -= WARP_MARGIN_M
        step = np.ones(len(self.t), dtype=np.int64)
        step[w] = np.asarray(WARP_STEPS)[cost.argmin(1)]
        self.t += step

    def drift_limit(self) -> np.ndarray:
        """Per env, the mean body position error (m) past which its episode ends: `max_drift`,
        or `push_drift` within `push_grace_s` of the env's last shove."""
        after = self.cfg.max_drift if self.cfg.push_drift is None else self.cfg.push_drift
        return np.where(self.in_grace(), after, self.cfg.max_drift)

    def in_grace(self) -> np.ndarray:
        """Per env, whether its last shove was within `push_grace_s`."""
        return self.t - self.shoved_t <= round(self.cfg.push_grace_s / self._control_dt)

    def shove(self, which: np.ndarray) -> np.ndarray:
        """Shove one agent (drawn at random) in each env where `which` is set: its pelvis gets a
        horizontal velocity of a speed in `push_mps`, in a random direction. Returns the
        velocity changes (n, 2, 3)."""
        ids = np.flatnonzero(which)
        dv = np.zeros((len(ids), 2, 3))
        if not len(ids):
            return dv
        angle = self.rng.uniform(0.0, 2 * np.pi, len(ids))
        speed = self.rng.uniform(*self.cfg.push_mps, len(ids))
        dv[np.arange(len(ids)), self.rng.integers(0, 2, len(ids)), :2] = np.stack([np.cos(angle), np.sin(angle)], -1) * speed[:, None]
        qvel = self.qvel[ids]
        for a in range(2):
            qvel[:, self.qvel_idx[a][:3]] += dv[:, a]
        self.qvel[ids] = qvel
        self.batch.forward(ids, stage=mujoco.mjtStage.mjSTAGE_VEL)
        self.shoved_t[ids] = self.t[ids]
        return dv

    def _record(self, ids: np.ndarray, failed: np.ndarray, unstable: np.ndarray) -> None:
        for i, f, u in zip(ids, failed, unstable):
            c = self.clip[i]
            self.fail_rate[c] = 0.9 * self.fail_rate[c] + 0.1 * float(f)
            self.finished.append({
                "clip": int(c), "failed": bool(f), "start": int(self.t0[i]), "length": int(self.ep_len[i]),
                "return": float(self.ep_return[i]), "mpjpe_m": float(self.ep_err[i] / max(self.ep_len[i], 1)),
                "unstable": bool(u),
            })  # fmt: skip

    def pop_finished(self) -> list[dict]:
        out, self.finished = self.finished, []
        return out
