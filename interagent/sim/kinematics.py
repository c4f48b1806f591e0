"""Batched forward kinematics of one humanoid, read from its compiled MJCF.

`forward(qpos, qvel)` maps MuJoCo generalised coordinates of one agent, shape (..., 35) and
(..., 34), to the world pose and velocity of the 15 body frames (the paper's "joints"): the
same quantities MuJoCo calls xpos, xmat and, through mj_objectVelocity, the body-origin
velocity. Free-joint conventions follow MuJoCo: qvel[0:3] is the world linear velocity of the
pelvis origin, qvel[3:6] its angular velocity in the pelvis frame. Hinges sit at their body's
origin and compose intrinsically in MJCF order.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np
import torch

from interagent import rotations as R
from interagent.sim import constants as C


@dataclass(frozen=True)
class BodyState:
    """World-frame body frames of one or more agents: pos (..., 15, 3), rot (..., 15, 3, 3),
    linvel and angvel (..., 15, 3) at the body origins."""

    pos: torch.Tensor
    rot: torch.Tensor
    linvel: torch.Tensor
    angvel: torch.Tensor


@dataclass(frozen=True)
class Skeleton:
    parent: tuple[int, ...]  # parent body index, -1 for the pelvis
    offset: np.ndarray  # (15, 3) body position in its parent frame
    local_rot: np.ndarray  # (15, 3, 3) body orientation in its parent frame
    hinges: tuple[tuple[int, ...], ...]  # per body: the DoF indices of its hinges, innermost last
    dof_range: np.ndarray  # (28, 2) radians
    hinge_axes: np.ndarray  # (28, 3): each DoF's hinge axis, in DOF_NAMES order


@lru_cache(maxsize=1)
def skeleton() -> Skeleton:
    model = mujoco.MjModel.from_xml_path(str(C.HUMANOID_XML))
    ids = [model.body(n).id for n in C.BODY_NAMES]
    parent, offset, local_rot, hinges = [], [], [], []
    hinge_axes = np.zeros((C.N_DOF, 3))
    for bid in ids:
        pid = int(model.body_parentid[bid])
        parent.append(ids.index(pid) if pid in ids else -1)
        offset.append(model.body_pos[bid].copy())
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, model.body_quat[bid])
        local_rot.append(m.reshape(3, 3))
        body_hinges = []
        for j in range(model.body_jntadr[bid], model.body_jntadr[bid] + model.body_jntnum[bid]):
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
                assert np.allclose(model.jnt_pos[j], 0), "hinges must sit at the body origin"
                d = C.DOF_INDEX[model.joint(j).name]
                body_hinges.append(d)
                hinge_axes[d] = model.jnt_axis[j]
        hinges.append(tuple(body_hinges))
    dof_range = np.array([model.joint(n).range for n in C.DOF_NAMES])
    return Skeleton(tuple(parent), np.array(offset), np.array(local_rot), tuple(hinges), dof_range, hinge_axes)


@lru_cache(maxsize=1)
def _tree() -> tuple[np.ndarray, ...]:
    """The skeleton as arrays for `forward`: `body_of` each hinge's body and `order` its place
    among that body's hinges (0: next to the parent); `chain` (15, 15): 1 where column k is row
    b or one of its ancestors (a sum along each body's path from the pelvis); `parent` with the
    pelvis its own; `owner` (15, 28): 1 where the hinge is the body's."""
    sk = skeleton()
    body_of = np.zeros(C.N_DOF, int)
    order = np.zeros(C.N_DOF, int)
    for b, dofs in enumerate(sk.hinges):
        for k, d in enumerate(dofs):
            body_of[d], order[d] = b, k
    chain = np.zeros((C.N_BODIES, C.N_BODIES))
    for b in range(C.N_BODIES):
        k = b
        while k >= 0:
            chain[b, k] = 1.0
            k = sk.parent[k]
    parent = np.array([max(p, 0) for p in sk.parent])
    owner = np.zeros((C.N_BODIES, C.N_DOF))
    owner[body_of, np.arange(C.N_DOF)] = 1.0
    return body_of, order, chain, parent, owner


def forward(qpos, qvel=None) -> BodyState:
    """(..., 35) qpos and optional (..., 34) qvel of one agent -> BodyState (float64 in, float64
    out), as MuJoCo's xpos, xmat and body-origin velocities.

    Bodies and hinges on the leading axis, vectorised wherever the tree allows (only the
    rotations and positions are chained body by body, two products each): a body's rotation is
    its parent's times its local rotation and its hinges' (Rodrigues, all 28 in one call); its
    angular velocity the pelvis's plus, along its path from the pelvis, each hinge's world axis
    times its rate; its linear velocity the pelvis's plus, along its path, w_parent x (p_body -
    p_parent). A third of the operations of chaining every quantity body by body: on the few
    frames of a closed-loop step the operations' overhead is the cost."""
    sk = skeleton()
    body_of, _, chain, parent, owner = (torch.as_tensor(a) for a in _tree())
    qpos = R.as_torch(qpos)
    dtype, lead = qpos.dtype, qpos.shape[:-1]
    qpos = qpos.reshape(-1, qpos.shape[-1]).T  # (35, N)
    qvel = torch.zeros((C.QVEL_PER_AGENT, qpos.shape[1]), dtype=dtype) if qvel is None else R.as_torch(qvel).reshape(-1, C.QVEL_PER_AGENT).T
    axes = torch.as_tensor(sk.hinge_axes, dtype=dtype)
    hinge_rot = R.axis_angle_to_matrix(axes[:, None].expand(-1, qpos.shape[1], 3), qpos[7:])  # (28, N, 3, 3)
    local_rot = torch.as_tensor(sk.local_rot, dtype=dtype)
    # per hinge: its body's local rotation @ the body's earlier hinges; per body: @ all of them
    before, own = [None] * C.N_DOF, []
    for b, dofs in enumerate(sk.hinges):
        m = local_rot[b]
        for d in dofs:
            before[d] = m.expand(hinge_rot.shape[1:])
            m = m @ hinge_rot[d]
        own.append(m)
    rot, pos = [R.quat_to_matrix(qpos[3:7].T)], [qpos[:3].T]
    offset = torch.as_tensor(sk.offset, dtype=dtype)
    for b in range(1, C.N_BODIES):
        p = sk.parent[b]
        rot.append(rot[p] @ own[b])
        pos.append(pos[p] + rot[p] @ offset[b])
    rot, pos = torch.stack(rot), torch.stack(pos)  # (15, N, 3, 3), (15, N, 3)
    axis_world = (rot[parent[body_of]] @ (torch.stack(before) @ axes[:, None, :, None]))[..., 0]  # (28, N, 3): each hinge's axis in the world
    spin = torch.tensordot(owner.to(dtype), axis_world * qvel[6:, :, None], 1)  # (15, N, 3): each body's hinges' spin
    ang = (rot[0] @ qvel[3:6].T[..., None])[..., 0] + torch.tensordot(chain.to(dtype), spin, 1)
    lever = torch.linalg.cross(ang[parent], pos - pos[parent], dim=-1)  # the pelvis's own: 0
    lin = qvel[:3].T + torch.tensordot(chain.to(dtype), lever, 1)
    return BodyState(*(a.movedim(0, 1).reshape(lead + a.shape[:1] + a.shape[2:]) for a in (pos, rot, lin, ang)))


def body_state_from_mujoco(model: mujoco.MjModel, data: mujoco.MjData, body_ids) -> BodyState:
    """Read the same quantities from MuJoCo's own arrays (after mj_forward / mj_step)."""
    body_ids = np.asarray(body_ids)
    vel = np.zeros((len(body_ids), 6))
    for k, b in enumerate(body_ids):
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, int(b), vel[k], 0)
    return BodyState(
        torch.from_numpy(data.xpos[body_ids].copy()),
        torch.from_numpy(data.xmat[body_ids].reshape(-1, 3, 3).copy()),
        torch.from_numpy(vel[:, 3:].copy()),
        torch.from_numpy(vel[:, :3].copy()),
    )
