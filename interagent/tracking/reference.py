"""Reference motions as flat arrays for the tracking environments.

All clips of a split are concatenated frame by frame. Velocities come from finite differences
at 30 fps (MuJoCo conventions: root linear velocity in the world, root angular velocity in the
pelvis frame, hinge rates), and body states from the batched forward kinematics, so the
reference and the simulation are described by the same functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from interagent import rotations as R
from interagent.motion.clip import MotionClip
from interagent.sim.kinematics import forward


def clip_qvel(clip: MotionClip) -> np.ndarray:
    """Generalised velocities (T, 2, 34) of a clip by finite differences (last frame repeated)."""
    fps = clip.fps
    q = torch.from_numpy(clip.root_quat.astype(np.float64))
    dq = R.quat_mul(R.quat_conj(q[:-1]), q[1:])  # pelvis-frame rotation from t to t + 1
    ang = R.quat_to_axis_angle(dq).numpy() * fps
    lin = np.diff(clip.root_pos.astype(np.float64), axis=0) * fps
    dof = np.diff(clip.dof.astype(np.float64), axis=0) * fps
    v = np.concatenate([lin, ang, dof], -1)
    return np.concatenate([v, v[-1:]], 0)


@dataclass
class ReferenceBank:
    """Frames of many clips: qpos (F, 2, 35), qvel (F, 2, 34), body states (F, 2, 15, ·)."""

    clip_ids: list[str]
    kinds: list[str]
    start: np.ndarray  # (n_clips,) first frame of each clip
    length: np.ndarray  # (n_clips,)
    qpos: np.ndarray
    qvel: np.ndarray
    body_pos: np.ndarray
    body_rot: np.ndarray
    body_linvel: np.ndarray
    body_angvel: np.ndarray

    @classmethod
    def from_clips(cls, clips: list[MotionClip]) -> ReferenceBank:
        if not clips:
            raise ValueError("a reference bank needs at least one clip")
        qpos = np.concatenate([c.qpos() for c in clips])
        qvel = np.concatenate([clip_qvel(c) for c in clips])
        bs = forward(qpos, qvel)
        lengths = np.array([c.num_frames for c in clips])
        return cls(
            clip_ids=[c.clip_id for c in clips],
            kinds=[c.kind for c in clips],
            start=np.concatenate([[0], np.cumsum(lengths)[:-1]]),
            length=lengths,
            qpos=qpos,
            qvel=qvel,
            body_pos=bs.pos.float().numpy(),  # float32: what the rewards and observations use
            body_rot=bs.rot.float().numpy(),
            body_linvel=bs.linvel.float().numpy(),
            body_angvel=bs.angvel.float().numpy(),
        )

    @property
    def n_clips(self) -> int:
        return len(self.clip_ids)

    def frame(self, clip: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Global frame index of frame t of each clip, clamped to the clip's last frame."""
        return self.start[clip] + np.minimum(t, self.length[clip] - 1)
