"""Inter-DiT's predicted states, followed by the tracker: the execution mode "tracked".

The paper executes the action stream of Inter-DiT's window as PD targets. Its window also
predicts the proprioception stream of the next m frames (Eq. "state": pelvis height, body
positions, 6D orientations and velocities in each agent's heading frame). In the mode
"tracked" those predicted states become a short reference motion that the shipped tracking
policy follows, the way the generate-then-track baselines follow a clip: the pair does what
the model predicts it does, and the tracker, trained with the interaction-graph reward to
follow such references from wherever the pair is, keeps it on its feet. Beyond the paper; the mode "actions" is the paper's.

From a window to a reference (`plan_qpos`), per agent, anchored at the simulated state when
the window was sampled (frame 0):

* heading: psi_k = psi_{k-1} + dt (w_{k-1} + w_k) / 2, w the pelvis's vertical angular rate
  (the heading frame turns about z only, so its z rate is the world's);
* pelvis: x_k = x_{k-1} + dt (R(psi_{k-1}) v_{k-1} + R(psi_k) v_k) / 2 on the floor, the
  predicted pelvis height above it;
* body orientations: R(psi_k) times the predicted ones (6D, Gram-Schmidt);
* joint angles: each body's rotation in its parent's frame (the heading cancels), the three
  hinges of a ball joint as y-x-z Euler angles (of the two branches and 2-pi shifts, the one
  nearest the current pose's angles, limit violations costing 3 per radian, as `motion.rig`), the
  knees' and elbows' one hinge about +-y; clipped to the joint ranges.

The reference's body states then come from forward kinematics and finite-difference
velocities, as every reference bank's (`tracking.reference.ReferenceBank`), so the tracker
sees what it was trained on. It reads the reference one frame ahead (`tracking.env
.observation`) and acts around the reference's joint angles.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from interagent import rotations as R
from interagent.features import PROPRIO_SLICES
from interagent.motion.rig import yxz_branches
from interagent.rules import DEFAULT_FOLLOW_SHARE, EXECUTIONS, HOLD_AFTER_CLOCK
from interagent.sim import constants as C
from interagent.sim.kinematics import BodyState, forward, skeleton
from interagent.tracking.env import observation

DT = 1.0 / C.CONTROL_HZ


def world_body_states(world) -> BodyState:
    """Both agents' simulated body states (1, 2, 15, ·) float32 from a `sim.scene.World`, of its
    current state: `mj_step` leaves the body frames and velocities of the state before its last
    substep, so they are brought up to date first (what the tracker's batched training
    environment reads after every step)."""
    import mujoco

    from interagent.tracking.env import body_index, body_states

    d = world.data
    mujoco.mj_forward(world.model, d)
    raw = [torch.from_numpy(np.array(x))[None] for x in (d.xpos, d.xmat, d.cvel, d.subtree_com)]
    return BodyState(*body_states(*raw, *body_index(world)))


def checked_execution(execution: str, follower) -> str:
    """`execution` if it is one of EXECUTIONS and, tracked or blended, has its `StateFollower`."""
    if execution not in EXECUTIONS:
        raise ValueError(f"unknown execution {execution!r}; executions: {', '.join(EXECUTIONS)}")
    if execution != "actions" and follower is None:
        raise ValueError(f"the {execution} execution needs the tracker to follow the predicted states (a plan_tracking.StateFollower)")
    return execution


LEGS = np.array([name.split("_")[1] in ("hip", "knee", "ankle") for name in C.DOF_NAMES])
"""The hinges of the hips, knees and ankles: what the blended execution hands partly to the tracker."""


def execution_weights(execution: str, follow_share: float = DEFAULT_FOLLOW_SHARE) -> np.ndarray:
    """Per hinge (28,), the tracker's share w of the executed PD target
    q* = (1 - w) q*_model + w q*_tracker: 0 everywhere for "actions" (the paper), 1 everywhere
    for "tracked", and `follow_share` on the legs for "blended" (the arms, torso and neck keep
    the model's actions)."""
    if not 0.0 <= follow_share <= 1.0:
        raise ValueError(f"the follow share must be in [0, 1], got {follow_share}")
    checked_execution(execution, follower=True)
    return {"actions": np.zeros(C.N_DOF), "tracked": np.ones(C.N_DOF), "blended": np.where(LEGS, follow_share, 0.0)}[execution]


def blend_targets(model: np.ndarray, tracker: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(1 - w) model + w tracker per hinge; exactly one of them where w is 0 or 1 (the other may
    be non-finite there: a window's bad actions do not reach a tracked pair)."""
    return np.where(w >= 1.0, tracker, np.where(w <= 0.0, model, (1.0 - w) * model + w * tracker))


@lru_cache(maxsize=1)
def _hinge_groups() -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]:
    """The bodies that carry hinges, in two groups: (bodies, parents, DoF indices (n, k)) for
    the ball joints (k = 3, y-x-z) and for the knees' and elbows' one hinge (k = 1)."""
    sk = skeleton()
    groups = []
    for k in (3, 1):
        bodies = [b for b, p in enumerate(sk.parent) if p >= 0 and len(sk.hinges[b]) == k]
        groups.append((np.array(bodies), np.array([sk.parent[b] for b in bodies]), np.array([sk.hinges[b] for b in bodies])))
    return tuple(groups)


def _joint_angles(rot: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Body rotations (..., 15, 3, 3) in the world -> hinge angles (..., 28), the ball joints'
    branch chosen nearest `current` (..., 28)."""
    sk = skeleton()
    out = np.zeros(rot.shape[:-3] + (C.N_DOF,))
    (balls, ball_parents, ball_dofs), (hinges, hinge_parents, hinge_dofs) = _hinge_groups()
    local = sk.local_rot[balls].swapaxes(-1, -2) @ np.swapaxes(rot[..., ball_parents, :, :], -1, -2) @ rot[..., balls, :, :]  # the hinges' product
    ang = np.arctan2(local[..., 0, 2], local[..., 2, 2]), np.arcsin(np.clip(-local[..., 1, 2], -1, 1)), np.arctan2(local[..., 1, 0], local[..., 1, 1])
    cands = _branches(np.stack(ang, -1))  # (6, ..., bodies, 3)
    lim = sk.dof_range[ball_dofs]  # (bodies, 3, 2)
    over = (np.maximum(lim[..., 0] - cands, 0) + np.maximum(cands - lim[..., 1], 0)).sum(-1)
    cost = 3.0 * over + np.abs(cands - current[..., ball_dofs]).sum(-1)
    out[..., ball_dofs] = np.take_along_axis(cands, cost.argmin(0)[None, ..., None], 0)[0]
    local = sk.local_rot[hinges].swapaxes(-1, -2) @ np.swapaxes(rot[..., hinge_parents, :, :], -1, -2) @ rot[..., hinges, :, :]
    d = hinge_dofs[:, 0]  # one hinge about +-y
    out[..., d] = np.sign(sk.hinge_axes[d, 1]) * np.arctan2(local[..., 0, 2], local[..., 0, 0])
    return np.clip(out, sk.dof_range[:, 0], sk.dof_range[:, 1])


def _branches(ang: np.ndarray) -> np.ndarray:
    """Both y-x-z triples of each rotation, each wrapped and with y also shifted by -+2 pi
    (only y's range reaches past +-pi): (6, ..., 3)."""
    both = (yxz_branches(ang) + np.pi) % (2 * np.pi) - np.pi
    return np.concatenate([both + np.array([s, 0.0, 0.0]) for s in (0.0, -2 * np.pi, 2 * np.pi)])


def plan_qpos(proprio: np.ndarray, qpos_now: np.ndarray, qvel_now: np.ndarray) -> np.ndarray:
    """Predicted proprioception (N, 2, m, 223), raw units, of the m frames after states
    qpos_now (N, 2, 35) / qvel_now (N, 2, 34) -> the reference's qpos (N, m, 2, 35); see the
    module's docstring."""
    p = np.asarray(proprio, np.float64).transpose(0, 2, 1, 3)  # (N, m, 2, 223)
    n, m = p.shape[:2]
    qpos_now, qvel_now = np.asarray(qpos_now, np.float64), np.asarray(qvel_now, np.float64)
    pelvis = R.quat_to_matrix(torch.from_numpy(qpos_now[..., 3:7])).numpy()  # (N, 2, 3, 3); the free joint's qvel: world linear, pelvis-frame angular
    psi0 = R.heading(torch.from_numpy(pelvis)).numpy()  # (N, 2)
    w_now = np.einsum("naij,naj->nai", pelvis, qvel_now[..., 3:6])[..., 2]
    w = np.concatenate([w_now[:, None], p[..., PROPRIO_SLICES["angvel"]][..., 2]], 1)  # (N, m+1, 2): the pelvis comes first
    psi = psi0[:, None] + np.concatenate([np.zeros((n, 1, 2)), np.cumsum(DT * (w[:, 1:] + w[:, :-1]) / 2, 1)], 1)
    yaw = R.yaw_matrix(torch.from_numpy(psi)).numpy()  # (N, m+1, 2, 3, 3)
    v_world = np.concatenate([qvel_now[:, None, :, :3], np.einsum("nkaij,nkaj->nkai", yaw[:, 1:], p[..., PROPRIO_SLICES["linvel"]][..., :3])], 1)
    step = DT * (v_world[:, 1:] + v_world[:, :-1]) / 2
    xy = qpos_now[:, None, :, :2] + np.cumsum(step[..., :2], 1)  # (N, m, 2, 2)
    rot_h = R.sixd_to_matrix(torch.from_numpy(p[..., PROPRIO_SLICES["rot6d"]].reshape(n, m, 2, C.N_BODIES, 6))).numpy()
    rot = yaw[:, 1:, :, None] @ rot_h  # (N, m, 2, 15, 3, 3)
    out = np.zeros((n, m, 2, C.QPOS_PER_AGENT))
    out[..., :2], out[..., 2] = xy, p[..., 0]
    out[..., 3:7] = R.matrix_to_quat(torch.from_numpy(rot[..., 0, :, :])).numpy()
    out[..., 7:] = _joint_angles(rot, np.broadcast_to(qpos_now[:, None, :, 7:], (n, m, 2, C.N_DOF)))  # every frame's branches nearest the current pose
    return out


def reference_states(ref_qpos: np.ndarray) -> tuple[BodyState, np.ndarray]:
    """Reference qpos (N, m, 2, 35) -> its body states (N, m, 2, 15, ·) float32 with forward
    differences as velocities (the last frame's repeated), as `ReferenceBank` builds them, and
    its qvel (N, m, 2, 34)."""
    q = torch.from_numpy(np.asarray(ref_qpos, np.float64))
    if q.shape[1] < 2:
        v = torch.zeros(q.shape[:-1] + (C.QVEL_PER_AGENT,), dtype=q.dtype)
    else:
        quat = q[..., 3:7]
        ang = R.quat_to_axis_angle(R.quat_mul(R.quat_conj(quat[:, :-1]), quat[:, 1:])) / DT
        lin = (q[:, 1:, :, :3] - q[:, :-1, :, :3]) / DT
        dof = (q[:, 1:, :, 7:] - q[:, :-1, :, 7:]) / DT
        v = torch.cat([lin, ang, dof], -1)
        v = torch.cat([v, v[:, -1:]], 1)
    bs = forward(q, v)
    return BodyState(*(x.float() for x in (bs.pos, bs.rot, bs.linvel, bs.angvel))), v.numpy()


def hold_step(cfg, follows: bool) -> int | None:
    """The control steps into a prompt after which the tracker holds the pair standing
    (`rules.HOLD_AFTER_CLOCK`): the model config's prompt clock, `clock_s`, in steps; None (it
    never does) for a model without a clock or an execution without the tracker (`follows`)."""
    return int(round(cfg.clock_s * C.CONTROL_HZ)) if HOLD_AFTER_CLOCK and cfg.clock_s > 0 and follows else None


def standing_reference(qpos_now: np.ndarray) -> np.ndarray:
    """States qpos_now (N, 2, 35) -> a one-frame reference (N, 1, 2, 35): the rest pose every
    clip starts from (its joint angles, pelvis height and upright pelvis), each agent where it
    stands and facing where it faces."""
    from interagent.motion.rest_pose import rest_qpos

    q = np.asarray(qpos_now, np.float64)
    rest = rest_qpos()
    rot_now, rot_rest = (R.quat_to_matrix(torch.from_numpy(x[..., 3:7])) for x in (q, rest))
    turn = R.yaw_matrix(R.heading(rot_now) - R.heading(rot_rest))  # (N, 2, 3, 3): the rest heading onto the current one
    out = np.broadcast_to(rest, q.shape).copy()
    out[..., :2] = q[..., :2]
    out[..., 3:7] = R.matrix_to_quat(turn @ rot_rest).numpy()
    return out[:, None]


def toward_rest(start: np.ndarray, rest: np.ndarray, w) -> np.ndarray:
    """qpos (..., 35) a share `w` (broadcast against (..., 1)) of the way from `start` to
    `rest` (`standing_reference`'s, where `start` stands): the joint angles and the pelvis
    height linearly, its orientation by the normalised linear blend of the quaternions (the
    nearer sign), the pelvis's place on the floor as it is: how `tracking.reference.settle_clip`
    passes from a pose of the data to the rest pose. (The balance guard holds the rest pose at
    once: passing to it over 0.5 s held fewer shoved pairs up, lab notes "The balance guard".)"""
    start, rest, w = np.asarray(start, np.float64), np.asarray(rest, np.float64), np.asarray(w, np.float64)
    quat = np.where((start[..., 3:7] * rest[..., 3:7]).sum(-1, keepdims=True) < 0, -start[..., 3:7], start[..., 3:7])
    out = (1 - w) * start + w * rest
    quat = (1 - w) * quat + w * rest[..., 3:7]
    out[..., 3:7] = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    out[..., :2] = start[..., :2]
    return out


class StateFollower:
    """The tracker following planned reference frames: `plan(proprio, qpos, qvel)` turns N
    sampled windows into references, `targets(me, rows, k)` gives rows' PD targets for their
    k-th planned frame, `me` their simulated body states (k, 2, 15, ·)."""

    def __init__(self, tracker, env_cfg):
        self.tracker, self.scale = tracker, env_cfg.action_scale
        r = skeleton().dof_range
        self.lo, self.hi = r[:, 0], r[:, 1]
        self.qpos: np.ndarray | None = None  # (N, m, 2, 35)
        self.body: BodyState | None = None

    def plan(self, rows: np.ndarray, proprio: np.ndarray, qpos_now: np.ndarray, qvel_now: np.ndarray, total: int) -> None:
        """New references for `rows` (of `total`) from their windows' raw proprioception."""
        self._store(rows, plan_qpos(proprio, qpos_now, qvel_now), total)

    def hold(self, rows: np.ndarray, qpos_now: np.ndarray, total: int) -> None:
        """Rows' references become the rest pose held still where each agent stands
        (`standing_reference`), every planned frame alike: what the tracker follows once the
        prompt's clock has run out (`rules.HOLD_AFTER_CLOCK`)."""
        m = 1 if self.qpos is None else self.qpos.shape[1]
        self._store(rows, np.repeat(standing_reference(qpos_now), m, axis=1), total)

    def follow(self, rows: np.ndarray, ref_qpos: np.ndarray, total: int) -> None:
        """Rows' references become the frames ref_qpos (k, m, 2, 35), e.g. a clip's (the lead-in)."""
        self._store(rows, np.asarray(ref_qpos, np.float64), total)

    def _store(self, rows: np.ndarray, q: np.ndarray, total: int) -> None:
        body, _ = reference_states(q)
        if self.qpos is None or self.qpos.shape[0] != total or self.qpos.shape[1] != q.shape[1]:
            self.qpos = np.zeros((total,) + q.shape[1:])
            self.body = BodyState(*(torch.zeros((total,) + x.shape[1:]) for x in (body.pos, body.rot, body.linvel, body.angvel)))
        self.qpos[rows] = q
        idx = torch.from_numpy(np.asarray(rows))
        for mine, new in zip((self.body.pos, self.body.rot, self.body.linvel, self.body.angvel), (body.pos, body.rot, body.linvel, body.angvel)):
            mine[idx] = new

    def targets(self, me: BodyState, rows: np.ndarray, k: np.ndarray) -> np.ndarray:
        """PD targets (len(rows), 2, 28) of `rows` following their planned frame `k` (per row)."""
        rows, k = np.asarray(rows), np.asarray(k)
        r, kk = torch.from_numpy(rows), torch.from_numpy(k)
        ref = BodyState(*(x[r, kk] for x in (self.body.pos, self.body.rot, self.body.linvel, self.body.angvel)))
        with torch.inference_mode():
            action = self.tracker.act(observation(me, ref), deterministic=True).numpy()
        return np.clip(self.qpos[rows, k][..., 7:] + self.scale * action, self.lo, self.hi)
