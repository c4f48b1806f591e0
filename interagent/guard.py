"""The balance guard: an agent about to fall is handed to a balance policy until it stands steady.

Beyond the paper. Inter-DiT drives the pair open to whatever its windows do; a shove, or a
window that tips an agent over, ends in a fall. The guard watches every agent at every control
step and, once a fall is under way, has a tracking policy hold that agent in the rest pose
where it stood when taken (upright, facing where it faced: `plan_tracking.standing_reference`),
taking all of its PD targets, while the model goes on driving the other agent. It hands the
agent back once it has stood calm for `rules.GUARD_RELEASE_S`.

A fall is under way (`at_risk`) when the capture point leaves the feet: the point
xi = c + v sqrt(z_c / g) on the floor (the linear inverted pendulum's), c and v the mean of the
agent's body origins' positions and velocities (a proxy of its centre of mass), z_c its height,
lies more than `rules.GUARD_CAPTURE_M` from the midpoint of the feet. On the main model's val
episodes no episode without a fall takes it past 0.20 m, while two thirds of a second before a
fall it is 0.26-0.49 m out; the body's lean does not part them as well (a bow leans 25 degrees
and stands; lab notes, "The balance guard").

The policy is `checkpoints/balance.safetensors` where it exists (the tracker fine-tuned with
shoves on the rest pose held still: `track train --standing`), else the tracker.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from interagent.rules import GUARD_CALM_FACTOR, GUARD_CAPTURE_M, GUARD_JOLT_MPS, GUARD_RELEASE_S
from interagent.sim import constants as C
from interagent.sim.kinematics import BodyState

G = 9.81
BALANCE_FILE = "balance.safetensors"
"""The balance policy's file among the checkpoints (or beside an Inter-DiT checkpoint)."""
_FEET = [C.BODY_INDEX["right_foot"], C.BODY_INDEX["left_foot"]]


def capture_offset(pos, linvel) -> np.ndarray:
    """Body positions and linear velocities (..., 15, 3) in the world -> the capture point's
    distance (m) from the feet's midpoint on the floor, (...)."""
    pos, linvel = np.asarray(pos, np.float64), np.asarray(linvel, np.float64)
    com, vel = pos.mean(-2), linvel.mean(-2)
    capture = com[..., :2] + vel[..., :2] * np.sqrt(np.maximum(com[..., 2:3], 0.1) / G)
    return np.linalg.norm(capture - pos[..., _FEET, :2].mean(-2), axis=-1)


def mean_velocity(linvel) -> np.ndarray:
    """Body linear velocities (..., 15, 3) -> their mean on the floor (..., 2): what `velocity_change` compares."""
    return np.asarray(linvel, np.float64)[..., :2].mean(-2)


def velocity_change(before, now) -> np.ndarray:
    """How much (m/s) the mean floor velocity changed between two control steps
    (`mean_velocity`'s, (..., 2)); 0 where `before` is unknown (NaN)."""
    change = np.linalg.norm(np.asarray(now, np.float64) - np.asarray(before, np.float64), axis=-1)
    return np.nan_to_num(change, nan=0.0)


CAUGHT_FRAMES = 16
"""Frames of a take's segment (`caught_segments`): the half second the guard's policy settles from."""


def caught_segments(qpos: np.ndarray, caught, frames: int = CAUGHT_FRAMES) -> list[tuple[int, int, np.ndarray]]:
    """(agent, step, both agents' states (frames, 2, 35)) up to each take of an episode (qpos
    (T, 2, 35), `caught` its (agent, control step) pairs, `BatchedController.run`'s
    `guard_caught`): the last `frames` states the guard read before it took the agent, what a
    balance policy is trained to settle from (`tracking.reference.caught_settle_clips`). Takes
    too early in the episode for `frames` states are left out."""
    return [(int(a), int(s), np.asarray(qpos[s - frames : s], np.float32)) for a, s in caught if frames <= s <= len(qpos)]


def save_takes(path: str | Path, episodes: list[dict]) -> dict:
    """Write the guard's takes of `episodes` (`dit eval` figures, each with its qpos, which is
    dropped from them here) to `path` (.npz): `segments` (n, 16, 2, 35), the states up to each
    take (`caught_segments`), and `kinds`, `texts`, `agents`, `steps` of each; what `track train
    --settle-caught` reads (`tracking.reference.caught_settle_clips`)."""
    segments, rows = [], []
    for e in episodes:
        for agent, step, seg in caught_segments(e.pop("qpos"), e.get("guard_caught", [])):
            segments.append(seg)
            rows.append((e["kind"], e["text"], agent, step))
    out = Path(path).with_suffix(".npz")
    out.parent.mkdir(parents=True, exist_ok=True)
    seg = np.stack(segments) if segments else np.zeros((0, CAUGHT_FRAMES, 2, C.QPOS_PER_AGENT), np.float32)
    np.savez(out, segments=seg, kinds=np.array([r[0] for r in rows]), texts=np.array([r[1] for r in rows]),
             agents=np.array([r[2] for r in rows], np.int64), steps=np.array([r[3] for r in rows], np.int64))  # fmt: skip
    return {"file": str(out), "takes": len(rows)}


def policy_candidates(folder: str | Path) -> list[Path]:
    """Where the guard's policy is looked for, in order: balance.safetensors in `folder`, then
    among the shipped checkpoints, then the tracker there (`control.follower_beside`'s)."""
    from interagent import paths

    folders = [Path(folder), paths.checkpoint_dir()]
    return [f / name for name in (BALANCE_FILE, "tracker.safetensors") for f in folders]


def at_risk(offset, factor: float = 1.0):
    """Whether a fall is under way: the capture point beyond `factor` GUARD_CAPTURE_M from the
    feet (factor < 1: the calm test of a release)."""
    return np.asarray(offset) > factor * GUARD_CAPTURE_M


class BalanceGuard:
    """Per agent of N rows, whether the balance policy holds it. Every control step:
    `update(rows, me, qpos_now, free)` with the rows' body states (k, 2, 15, ·) and qpos
    (k, 2, 35) gives the held mask (k, 2); `targets(me, rows)` the held agents' PD targets
    (k, 2, 28; the others' rows are the policy's too, to be masked). `taken` counts, per
    agent, how often it was taken since its row's `reset`; `jolt_max` is the largest change of
    its mean floor velocity within one step since then (m/s)."""

    def __init__(self, policy, env_cfg, rows: int, release_s: float = GUARD_RELEASE_S, jolt_limit: float = GUARD_JOLT_MPS):
        from interagent.sim.kinematics import skeleton

        self.policy, self.scale = policy, env_cfg.action_scale
        r = skeleton().dof_range
        self.lo, self.hi = r[:, 0], r[:, 1]
        self.release = max(1, int(round(release_s * C.CONTROL_HZ)))
        self.jolt_limit = float(jolt_limit)  # inf: shoves are taken only once the capture point is out
        self.on = np.zeros((rows, 2), bool)
        self.calm = np.zeros((rows, 2), np.int64)  # control steps calm since taken
        self.taken = np.zeros((rows, 2), np.int64)
        self.velocity = np.full((rows, 2, 2), np.nan)  # each agent's mean floor velocity at its last update
        self.jolt_max = np.zeros((rows, 2))
        self.ref_q = np.zeros((rows, 2, C.QPOS_PER_AGENT))  # each agent's held pose, set when taken
        self.ref = BodyState(*(torch.zeros((rows, 2, C.N_BODIES) + s) for s in ((3,), (3, 3), (3,), (3,))))

    @classmethod
    def beside(cls, path: str | Path, rows: int) -> BalanceGuard:
        """The guard for the Inter-DiT checkpoint at `path`: the first of `policy_candidates`
        of its folder that exists."""
        from interagent.tracking.policy import load_tracker

        candidates = policy_candidates(Path(path).parent)
        policy_file = next((f for f in candidates if f.is_file()), None)
        if policy_file is None:
            raise FileNotFoundError(f"the balance guard needs a balance policy or the tracker: none of {', '.join(map(str, candidates))} exists")
        policy, env_cfg, _ = load_tracker(policy_file)
        guard = cls(policy, env_cfg, rows)
        guard.policy_file = str(policy_file)
        return guard

    def reset(self, rows) -> None:
        self.on[rows], self.calm[rows], self.taken[rows] = False, 0, 0
        self.velocity[rows], self.jolt_max[rows] = np.nan, 0.0

    def update(self, rows, me: BodyState, qpos_now: np.ndarray, free=None) -> np.ndarray:
        """The held mask (k, 2) of `rows` after reading their body states `me` and qpos
        `qpos_now`; `free` (k, 2), where given, marks the agents it may take (not a replayed
        or otherwise held one)."""
        from interagent.plan_tracking import reference_states, standing_reference

        rows = np.asarray(rows)
        offset = capture_offset(me.pos.numpy(), me.linvel.numpy())
        velocity = mean_velocity(me.linvel.numpy())
        change = velocity_change(self.velocity[rows], velocity)
        self.velocity[rows], self.jolt_max[rows] = velocity, np.maximum(self.jolt_max[rows], change)
        risk = at_risk(offset) | (change > self.jolt_limit)
        if free is not None:
            risk &= np.asarray(free, bool)
        on = self.on[rows]
        newly = risk & ~on
        calm = np.where(at_risk(offset, GUARD_CALM_FACTOR), 0, self.calm[rows] + 1)
        on = (on | risk) & ~(on & ~risk & (calm >= self.release))
        if newly.any():  # the newly taken agents' held pose: the rest pose where each stands now
            r, a = np.nonzero(newly)
            q = standing_reference(np.asarray(qpos_now)[r])[:, 0]  # (j, 2, 35)
            body, _ = reference_states(q[:, None])
            ids = rows[r]
            self.ref_q[ids, a] = q[np.arange(len(r)), a]
            for mine, new in zip((self.ref.pos, self.ref.rot, self.ref.linvel, self.ref.angvel), (body.pos, body.rot, body.linvel, body.angvel)):
                mine[torch.from_numpy(ids), torch.from_numpy(a)] = new[torch.arange(len(r)), 0, torch.from_numpy(a)]
            self.taken[rows] += newly
        self.on[rows], self.calm[rows] = on, np.where(on & ~newly, calm, 0)
        return on.copy()

    def step(self, rows, me: BodyState, qpos_now: np.ndarray, free, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One control step of `rows` (`update` with their body states, qpos and free agents):
        `targets` (k, 2, 28) with every hinge of each agent the guard holds set by its policy,
        and the held mask (k, 2). What every closed loop calls."""
        rows = np.asarray(rows)
        held = self.update(rows, me, qpos_now, free)
        if held.any():
            j = np.flatnonzero(held.any(1))
            targets = targets.copy()
            targets[j] = np.where(held[j][..., None], self.targets(me.rows(j), rows[j], held[j]), targets[j])
        return targets, held

    def targets(self, me: BodyState, rows, held: np.ndarray) -> np.ndarray:
        """The policy's PD targets (k, 2, 28) of `rows` holding their `held` agents (k, 2) in
        their held poses; a partner not held is its own reference (where it is), and its
        targets are to be masked out."""
        from interagent.tracking.env import observation

        idx, keep = torch.from_numpy(np.asarray(rows)), torch.from_numpy(np.asarray(held, bool))
        ref = BodyState(*(torch.where(keep.reshape(keep.shape + (1,) * (x.dim() - 2)), x[idx], now)
                          for x, now in zip((self.ref.pos, self.ref.rot, self.ref.linvel, self.ref.angvel), (me.pos, me.rot, me.linvel, me.angvel))))  # fmt: skip
        with torch.inference_mode():
            action = self.policy.act(observation(me, ref), deterministic=True).numpy()
        return np.clip(self.ref_q[np.asarray(rows)][..., 7:] + self.scale * action, self.lo, self.hi)
