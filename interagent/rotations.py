"""Rotation helpers on torch tensors (batched over any leading axes); numpy arrays go through
`as_torch` / `like`, except in `quat_to_matrix` and `axis_angle_to_matrix`, which take either
kind natively (the closed loop's forward kinematics runs in numpy, where a tensor library's
per-operation cost would be most of a small call's time).

Quaternions are (w, x, y, z), as in MuJoCo. The 6D representation of a rotation matrix is its
first two columns (Zhou et al. 2019), flattened column by column: (r00, r10, r20, r01, r11, r21).
"""

from __future__ import annotations

import numpy as np
import torch


def as_torch(x) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x
    return torch.from_numpy(np.ascontiguousarray(x))


def like(out: torch.Tensor, ref):
    """Return `out` as the same kind of array as `ref` (numpy in, numpy out)."""
    if isinstance(ref, torch.Tensor):
        return out
    return out.numpy()


def _unstack(x):
    """The last axis's entries of a tensor or an array."""
    return x.unbind(-1) if isinstance(x, torch.Tensor) else tuple(np.moveaxis(x, -1, 0))


def _stack(parts, ref):
    """Stack on a new last axis, as the kind of array `ref` is."""
    return torch.stack(parts, dim=-1) if isinstance(ref, torch.Tensor) else np.stack(parts, -1)


def quat_to_matrix(q):
    """(..., 4) quaternions, normalised here -> (..., 3, 3) rotation matrices; tensor or array."""
    norm = q.norm(dim=-1, keepdim=True) if isinstance(q, torch.Tensor) else np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = _unstack(q / norm)
    m = _stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        q,
    )  # fmt: skip
    return m.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions with w >= 0."""
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Magnitudes from the diagonal, signs from the off-diagonal terms (stable for all angles).
    w = torch.sqrt(torch.clamp(1 + m00 + m11 + m22, min=0)) / 2
    x = torch.sqrt(torch.clamp(1 + m00 - m11 - m22, min=0)) / 2
    y = torch.sqrt(torch.clamp(1 - m00 + m11 - m22, min=0)) / 2
    z = torch.sqrt(torch.clamp(1 - m00 - m11 + m22, min=0)) / 2
    x = torch.copysign(x, m[..., 2, 1] - m[..., 1, 2])
    y = torch.copysign(y, m[..., 0, 2] - m[..., 2, 0])
    z = torch.copysign(z, m[..., 1, 0] - m[..., 0, 1])
    q = torch.stack([w, x, y, z], dim=-1)
    return q / q.norm(dim=-1, keepdim=True)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    return q * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) -> rotation vector (..., 3), angle in [0, pi] (the shorter way round)."""
    q = q * torch.where(q[..., :1] < 0, -1.0, 1.0)
    v = q[..., 1:]
    s = v.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(s, q[..., :1])
    scale = torch.where(s > 1e-9, angle / s.clamp_min(1e-12), torch.full_like(s, 2.0))
    return v * scale


def matrix_angle(m: torch.Tensor) -> torch.Tensor:
    """Rotation angle of (..., 3, 3) matrices, radians in [0, pi]."""
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    return torch.arccos(torch.clamp((tr - 1) / 2, -1.0, 1.0))


def axis_angle_to_matrix(axis, angle):
    """Rodrigues: unit axes (..., 3), angles (...) broadcast with them -> (..., 3, 3); tensors
    or arrays (e.g. a skeleton's K hinge axes (K, 3) with angles (..., K))."""
    x, y, z = _unstack(axis)
    c, s = (torch.cos(angle), torch.sin(angle)) if isinstance(angle, torch.Tensor) else (np.cos(angle), np.sin(angle))
    t = 1 - c
    m = _stack(
        [
            c + x * x * t, x * y * t - z * s, x * z * t + y * s,
            y * x * t + z * s, c + y * y * t, y * z * t - x * s,
            z * x * t - y * s, z * y * t + x * s, c + z * z * t,
        ],
        angle,
    )  # fmt: skip
    return m.reshape(angle.shape + (3, 3))


def yaw_matrix(yaw: torch.Tensor) -> torch.Tensor:
    """Rotation about +z by `yaw` (...) -> (..., 3, 3)."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    zero, one = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], dim=-1).reshape(yaw.shape + (3, 3))


def heading(rot: torch.Tensor) -> torch.Tensor:
    """Yaw of a body's forward (+x) axis projected on the floor: (..., 3, 3) -> (...)."""
    return torch.atan2(rot[..., 1, 0], rot[..., 0, 0])


def matrix_to_6d(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns."""
    return torch.cat([m[..., :, 0], m[..., :, 1]], dim=-1)


def sixd_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Inverse of `matrix_to_6d` by Gram-Schmidt; any (..., 6) gives a proper rotation."""
    a, b = d6[..., :3], d6[..., 3:]
    c0 = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    b = b - (c0 * b).sum(-1, keepdim=True) * c0
    c1 = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    c2 = torch.linalg.cross(c0, c1, dim=-1)
    return torch.stack([c0, c1, c2], dim=-1)
