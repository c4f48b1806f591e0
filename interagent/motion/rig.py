"""A kinematic rig for authoring reference motions: analytic two-bone IK for arms and legs,
y-x-z Euler decomposition matching the MJCF hinge order, and ground alignment.

Everything is numpy, vectorised over frames. Frames follow the MJCF: a limb's local -z runs
along the bone, elbows bend the forearm towards the upper arm's local +x, knees bend the shin
towards the thigh's local -x.
"""

from __future__ import annotations

import numpy as np

from interagent.sim import constants as C
from interagent.sim.kinematics import skeleton

# Bone lengths from the MJCF (metres).
UPPER_ARM = 0.28  # shoulder -> elbow
FOREARM = 0.28  # elbow -> centre of the hand sphere (0.25 to the wrist + 0.03)
THIGH = 0.42
SHIN = 0.41
ANKLE_HEIGHT = 0.07  # ankle above the sole when the foot is flat
TORSO_OFFSET = np.array([0.0, 0.0, 0.12])  # pelvis -> torso (abdomen joints)
SHOULDER = {"right": np.array([0.0, -0.19, 0.26]), "left": np.array([0.0, 0.19, 0.26])}  # in torso
HIP = {"right": np.array([0.0, -0.09, -0.03]), "left": np.array([0.0, 0.09, -0.03])}  # in pelvis
SOLE_CORNERS = np.array([[x, y, -0.07] for x in (-0.045, 0.135) for y in (-0.045, 0.045)])  # foot frame


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def rot_x(a):
    a = np.asarray(a, dtype=np.float64)
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], -1).reshape(a.shape + (3, 3))


def rot_y(a):
    a = np.asarray(a, dtype=np.float64)
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(a.shape + (3, 3))


def rot_z(a):
    a = np.asarray(a, dtype=np.float64)
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(a.shape + (3, 3))


def euler_yxz(y, x, z) -> np.ndarray:
    """R = R_y(y) R_x(x) R_z(z): the rotation of a body with three hinges in MJCF order."""
    return rot_y(y) @ rot_x(x) @ rot_z(z)


def decompose_yxz(r: np.ndarray) -> np.ndarray:
    """Inverse of `euler_yxz`: (..., 3, 3) -> (..., 3) angles (y, x, z), x in [-pi/2, pi/2]."""
    y = np.arctan2(r[..., 0, 2], r[..., 2, 2])
    x = np.arcsin(np.clip(-r[..., 1, 2], -1.0, 1.0))
    z = np.arctan2(r[..., 1, 0], r[..., 1, 1])
    return np.stack([y, x, z], -1)


def wrap_angle(a):
    """Angles wrapped to [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def yxz_branches(ang: np.ndarray) -> np.ndarray:
    """Both y-x-z triples of each rotation: angles (..., 3) -> (2, ..., 3), the given (y, x, z) and
    the other branch (y + pi, pi - x, z + pi). Each is one rotation; at x = +-pi/2 only y -+ z is."""
    other = ang + np.array([np.pi, 0.0, np.pi])
    other[..., 1] = np.pi - ang[..., 1]
    return np.stack([ang, other])


def pick_within(cands: np.ndarray, limits: np.ndarray, violation_cost: float = 3.0) -> np.ndarray:
    """Choose among candidate y-x-z triples (K, ..., 3), e.g. `yxz_branches`, one per rotation.

    Each candidate is wrapped to [-pi, pi) and also tried with y shifted by -+2 pi (only y's
    range reaches past +-pi). For one rotation (K, 3) the least violation of `limits` (3, 2)
    wins, then the smallest angles. For a sequence of frames (K, T, 3) the choice stays
    continuous in time: the first frame as for one rotation, every later frame the candidate
    nearest the previous frame's angles, with a violation costing only `violation_cost` (3)
    times its size: a branch switch is a jump of the PD targets, worse for tracking than a pose
    clipped at a limit. Near the singular pose (x = +-90 deg, limb pointing straight sideways)
    this keeps a limb on one branch. Returns (..., 3), not clipped.
    """
    cands_out = []
    for cand in cands:
        c = wrap_angle(cand)
        for shift in (0.0, -2 * np.pi, 2 * np.pi):  # only y's range reaches past +-pi
            cands_out.append(c + np.array([shift, 0.0, 0.0]))
    cands = np.stack(cands_out)  # (3K, ..., 3)
    over = (np.maximum(limits[:, 0] - cands, 0) + np.maximum(cands - limits[:, 1], 0)).sum(-1)
    if cands.ndim == 2:
        return cands[np.argmin(over * 100 + np.abs(cands).sum(-1))]
    out = np.empty(cands.shape[1:])
    prev = np.zeros(3)
    for f in range(cands.shape[1]):
        if f == 0:
            k = np.argmin(over[:, f] * 100 + np.abs(cands[:, f]).sum(-1))
        else:
            k = np.argmin(over[:, f] * violation_cost + np.abs(cands[:, f] - prev).sum(-1))
        out[f] = prev = cands[k, f]
    return out


def decompose_yxz_within(r: np.ndarray, limits: np.ndarray, violation_cost: float = 3.0) -> np.ndarray:
    """`decompose_yxz` for a sequence of frames (T, 3, 3) that stays continuous in time.

    Every rotation has two y-x-z solutions, (y, x, z) and (y + pi, pi - x, z + pi), each
    wrappable by 2 pi: `pick_within` chooses among them against `limits` (3, 2).
    """
    return pick_within(yxz_branches(decompose_yxz(r)), limits, violation_cost)


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) (w, x, y, z), w >= 0."""
    w = np.sqrt(np.maximum(1 + r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2], 0)) / 2
    x = np.copysign(np.sqrt(np.maximum(1 + r[..., 0, 0] - r[..., 1, 1] - r[..., 2, 2], 0)) / 2, r[..., 2, 1] - r[..., 1, 2])
    y = np.copysign(np.sqrt(np.maximum(1 - r[..., 0, 0] + r[..., 1, 1] - r[..., 2, 2], 0)) / 2, r[..., 0, 2] - r[..., 2, 0])
    z = np.copysign(np.sqrt(np.maximum(1 - r[..., 0, 0] - r[..., 1, 1] + r[..., 2, 2], 0)) / 2, r[..., 1, 0] - r[..., 0, 1])
    q = np.stack([w, x, y, z], -1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) (w, x, y, z) quaternions, normalised here -> (..., 3, 3) rotation matrices."""
    w, x, y, z = np.moveaxis(_unit(np.asarray(q, dtype=float)), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)  # fmt: skip


def two_bone(target: np.ndarray, len1: float, len2: float, pole: np.ndarray, bend_sign: float):
    """Place a two-bone limb rooted at the origin so its tip reaches `target` (..., 3).

    `pole` (..., 3) is the preferred direction of the middle joint (elbow or knee) off the
    root-tip line. Returns (rotation of the first bone's frame (..., 3, 3), middle-joint
    angle (...), reach error (...)). The first bone lies along its local -z; the second bends
    towards local +x times `bend_sign` (+1 elbows, -1 knees).
    """
    dist = np.linalg.norm(target, axis=-1)
    reach = np.clip(dist, abs(len1 - len2) + 1e-3, len1 + len2 - 1e-4)
    d = _unit(target)
    cos_mid = np.clip((len1**2 + len2**2 - reach**2) / (2 * len1 * len2), -1.0, 1.0)
    mid = np.pi - np.arccos(cos_mid)
    cos_root = np.clip((len1**2 + reach**2 - len2**2) / (2 * len1 * reach), -1.0, 1.0)
    n = pole - np.sum(pole * d, -1, keepdims=True) * d
    fallback = np.cross(d, np.array([0.0, 0.0, 1.0]))
    n = np.where(np.linalg.norm(n, axis=-1, keepdims=True) < 1e-6, fallback, n)
    n = _unit(n)
    sin_root = np.sqrt(1 - cos_root**2)
    u = cos_root[..., None] * d + sin_root[..., None] * n  # first bone direction
    bend = _unit(-n + np.sum(n * u, -1, keepdims=True) * u)  # where the second bone turns to
    x_axis = bend * bend_sign
    z_axis = -u
    y_axis = np.cross(z_axis, x_axis)
    rot = np.stack([x_axis, y_axis, z_axis], -1)
    return rot, mid, np.abs(dist - reach)


def _limits(names) -> np.ndarray:
    rng = skeleton().dof_range
    return np.array([rng[C.DOF_INDEX[n]] for n in names])


def solve_arm(target_in_torso: np.ndarray, side: str, pole: np.ndarray | None = None):
    """Shoulder (y, x, z) and elbow angles that put the hand centre at `target_in_torso` (T, 3).
    Returns (angles (T, 4) clipped to the joint ranges, reach error (T,))."""
    s = -1.0 if side == "right" else 1.0
    if pole is None:
        pole = np.array([-0.25, 0.55 * s, -0.8])
    pole = np.broadcast_to(pole, target_in_torso.shape)
    rot, elbow, err = two_bone(target_in_torso - SHOULDER[side], UPPER_ARM, FOREARM, pole, +1.0)
    lim = _limits([f"{side}_shoulder_y", f"{side}_shoulder_x", f"{side}_shoulder_z", f"{side}_elbow"])
    ang = np.concatenate([decompose_yxz_within(rot, lim[:3]), elbow[..., None]], -1)
    return np.clip(ang, lim[:, 0], lim[:, 1]), err


def solve_leg(ankle_in_pelvis: np.ndarray, foot_rot_in_pelvis: np.ndarray, side: str, pole: np.ndarray | None = None):
    """Hip (y, x, z), knee and ankle (y, x, z) angles that put the ankle at `ankle_in_pelvis`
    (T, 3) with the foot oriented `foot_rot_in_pelvis` (T, 3, 3). Returns ((T, 7), error (T,))."""
    if pole is None:
        pole = np.array([1.0, 0.0, 0.0])
    pole = np.broadcast_to(pole, ankle_in_pelvis.shape)
    names = [f"{side}_hip_y", f"{side}_hip_x", f"{side}_hip_z", f"{side}_knee",
             f"{side}_ankle_y", f"{side}_ankle_x", f"{side}_ankle_z"]  # fmt: skip
    lim = _limits(names)
    rot, knee, err = two_bone(ankle_in_pelvis - HIP[side], THIGH, SHIN, pole, -1.0)
    hip = np.clip(decompose_yxz_within(rot, lim[:3]), lim[:3, 0], lim[:3, 1])
    shin_rot = euler_yxz(*np.moveaxis(hip, -1, 0)) @ rot_y(knee)
    ankle = decompose_yxz_within(np.swapaxes(shin_rot, -1, -2) @ foot_rot_in_pelvis, lim[4:])
    ang = np.concatenate([hip, knee[..., None], ankle], -1)
    return np.clip(ang, lim[:, 0], lim[:, 1]), err


def arm_fk(angles: np.ndarray, side: str) -> np.ndarray:
    """Hand centre in the torso frame for arm angles (..., 4) = shoulder (y, x, z), elbow."""
    shoulder_rot = euler_yxz(angles[..., 0], angles[..., 1], angles[..., 2])
    forearm = rot_y(-angles[..., 3]) @ np.array([0.0, 0.0, -FOREARM])
    return SHOULDER[side] + np.einsum("...ab,...b->...a", shoulder_rot, np.array([0.0, 0.0, -UPPER_ARM]) + forearm)


def sole_heights(root_pos: np.ndarray, root_quat: np.ndarray, dof: np.ndarray) -> np.ndarray:
    """Lowest sole corner height of each foot, (...,) per foot -> (..., 2) [right, left]."""
    from interagent.sim.kinematics import forward

    qpos = np.concatenate([root_pos, root_quat, dof], -1).astype(np.float64)
    bs = forward(qpos)
    out = []
    for name in ("right_foot", "left_foot"):
        b = C.BODY_INDEX[name]
        pos, rot = bs.pos[..., b, :].numpy(), bs.rot[..., b, :, :].numpy()
        corners = pos[..., None, :] + np.einsum("...ab,cb->...ca", rot, SOLE_CORNERS)
        out.append(corners[..., 2].min(-1))
    return np.stack(out, -1)


def smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def envelope(t, t_in: float, t_peak: float, t_hold_end: float, t_out: float):
    """0 before t_in, eases to 1 at t_peak, holds until t_hold_end, eases to 0 at t_out."""
    up = smoothstep((t - t_in) / max(t_peak - t_in, 1e-6))
    down = 1 - smoothstep((t - t_hold_end) / max(t_out - t_hold_end, 1e-6))
    return np.minimum(up, down)
