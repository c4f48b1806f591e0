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

    def rows(self, index) -> BodyState:
        """The leading-axis rows `index` keeps (indices or a boolean mask, NumPy or torch)."""
        i = torch.as_tensor(np.asarray(index))
        return BodyState(self.pos[i], self.rot[i], self.linvel[i], self.angvel[i])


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


@dataclass(frozen=True)
class _Plan:
    """The skeleton laid out for `forward`: the hinges by slot (the bodies with a first hinge
    and those hinges' DoF indices, then with a second, a third) and the bodies grouped by depth
    in the tree, so that each slot's and each depth's bodies are handled by one batch of array
    operations."""

    slots: tuple[tuple[np.ndarray, np.ndarray], ...]  # per hinge slot, innermost first: (bodies, DoF indices)
    levels: tuple[tuple[np.ndarray, np.ndarray], ...]  # per depth >= 1: (bodies, their parents)


@lru_cache(maxsize=1)
def _plan() -> _Plan:
    sk = skeleton()
    slots = []
    for k in range(max(len(h) for h in sk.hinges)):
        bodies = [b for b, h in enumerate(sk.hinges) if len(h) > k]
        slots.append((np.array(bodies), np.array([sk.hinges[b][k] for b in bodies])))
    depth = [0] * C.N_BODIES
    for b, p in enumerate(sk.parent):  # parents come before their children in BODY_NAMES
        depth[b] = 0 if p < 0 else depth[p] + 1
    levels = []
    for d in range(1, max(depth) + 1):
        bodies = np.array([b for b in range(C.N_BODIES) if depth[b] == d])
        levels.append((bodies, np.array([sk.parent[b] for b in bodies])))
    return _Plan(tuple(slots), tuple(levels))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (np.cross costs more than the rest of a small call)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def forward(qpos, qvel=None) -> BodyState:
    """(..., 35) qpos and optional (..., 34) qvel of one agent -> BodyState of torch tensors in
    the input's float type (float64 in, float64 out).

    Each body's frame is its parent's, moved by its offset and turned by its fixed orientation
    and then its hinges in MJCF order; its angular velocity adds each hinge's axis, turned into
    the world, times the hinge's rate, and its origin's velocity is the parent's plus the
    parent's angular velocity crossed with the lever between the origins. The bodies of one
    depth in the tree are placed together (four batches after the pelvis), in numpy: on the
    closed loop's few frames a tensor library's per-operation cost was most of the time."""
    sk, plan = skeleton(), _plan()
    dtype = qpos.dtype if isinstance(qpos, torch.Tensor) else torch.from_numpy(np.asarray(qpos)[..., :0]).dtype
    q = np.asarray(qpos.detach().cpu() if isinstance(qpos, torch.Tensor) else qpos, np.float64)
    lead = q.shape[:-1]
    if qvel is None:
        v = np.zeros(lead + (C.QVEL_PER_AGENT,))
    else:
        v = np.asarray(qvel.detach().cpu() if isinstance(qvel, torch.Tensor) else qvel, np.float64)
    hinge_rot = R.axis_angle_to_matrix(sk.hinge_axes, q[..., 7:])  # (..., 28, 3, 3)
    rates = v[..., 6:]
    # Each body's rotation and angular velocity relative to its parent's frame, (..., 15, 3, 3) / (..., 15, 3).
    local = np.array(np.broadcast_to(sk.local_rot, lead + (C.N_BODIES, 3, 3)))
    spin = np.zeros(lead + (C.N_BODIES, 3))
    for bodies, dofs in plan.slots:
        turn = local[..., bodies, :, :]
        spin[..., bodies, :] += (turn @ sk.hinge_axes[dofs][:, :, None])[..., 0] * rates[..., dofs, None]
        local[..., bodies, :, :] = turn @ hinge_rot[..., dofs, :, :]
    pos, lin, ang = (np.empty(lead + (C.N_BODIES, 3)) for _ in range(3))
    rot = np.empty(lead + (C.N_BODIES, 3, 3))
    root = R.quat_to_matrix(q[..., 3:7])
    pos[..., 0, :], rot[..., 0, :, :], lin[..., 0, :] = q[..., :3], root, v[..., :3]
    ang[..., 0, :] = (root @ v[..., 3:6, None])[..., 0]
    for bodies, parents in plan.levels:
        rp, wp = rot[..., parents, :, :], ang[..., parents, :]
        lever = (rp @ sk.offset[bodies][:, :, None])[..., 0]
        pos[..., bodies, :] = pos[..., parents, :] + lever
        lin[..., bodies, :] = lin[..., parents, :] + _cross(wp, lever)
        rot[..., bodies, :, :] = rp @ local[..., bodies, :, :]
        ang[..., bodies, :] = wp + (rp @ spin[..., bodies, :, None])[..., 0]
    return BodyState(*(torch.from_numpy(x).to(dtype) for x in (pos, rot, lin, ang)))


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
