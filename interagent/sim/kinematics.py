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


def forward(qpos, qvel=None) -> BodyState:
    """(..., 35) qpos and optional (..., 34) qvel of one agent -> BodyState (float64 in, float64 out)."""
    sk = skeleton()
    qpos = R.as_torch(qpos)
    qvel = torch.zeros(qpos.shape[:-1] + (C.QVEL_PER_AGENT,), dtype=qpos.dtype) if qvel is None else R.as_torch(qvel)
    dtype = qpos.dtype
    offset = torch.as_tensor(sk.offset, dtype=dtype)
    local_rot = torch.as_tensor(sk.local_rot, dtype=dtype)
    dof, dof_vel = qpos[..., 7:], qvel[..., 6:]
    # Every hinge's rotation in one Rodrigues call (..., 28, 3, 3): a call per hinge was most
    # of this function's time on small batches.
    axes = torch.as_tensor(sk.hinge_axes, dtype=dtype)
    hinge_rot = R.axis_angle_to_matrix(axes.expand(dof.shape + (3,)), dof)
    pos, rot, lin, ang = [], [], [], []
    for b, p in enumerate(sk.parent):
        if p < 0:
            rb = R.quat_to_matrix(qpos[..., 3:7])
            pb, vb = qpos[..., :3], qvel[..., :3]
            wb = (rb @ qvel[..., 3:6, None])[..., 0]
        else:
            pb = pos[p] + (rot[p] @ offset[b][:, None])[..., 0]
            vb = lin[p] + torch.linalg.cross(ang[p], pb - pos[p], dim=-1)
            rb = rot[p] @ local_rot[b]
            wb = ang[p]
            for d in sk.hinges[b]:
                wb = wb + (rb @ axes[d]) * dof_vel[..., d, None]
                rb = rb @ hinge_rot[..., d, :, :]
        pos.append(pb)
        rot.append(rb)
        lin.append(vb)
        ang.append(wb)
    return BodyState(torch.stack(pos, -2), torch.stack(rot, -3), torch.stack(lin, -2), torch.stack(ang, -2))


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
