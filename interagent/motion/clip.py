"""A two-person kinematic reference clip: root trajectory plus 28 joint angles per agent."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from interagent.sim import constants as C


class MotionFormatError(ValueError):
    """A clip file or array that does not have the expected layout."""


@dataclass
class MotionClip:
    """Frames are at `fps` (30). Arrays are float32; agent axis second.

    root_pos  (T, 2, 3)  pelvis position in the world, metres, z up
    root_quat (T, 2, 4)  pelvis orientation, unit quaternion (w, x, y, z)
    dof       (T, 2, 28) hinge angles in C.DOF_NAMES order, radians
    """

    clip_id: str
    kind: str
    texts: list[str]
    root_pos: np.ndarray
    root_quat: np.ndarray
    dof: np.ndarray
    fps: float = float(C.CONTROL_HZ)
    params: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.root_pos = np.asarray(self.root_pos, dtype=np.float32)
        self.root_quat = np.asarray(self.root_quat, dtype=np.float32)
        self.dof = np.asarray(self.dof, dtype=np.float32)
        t = self.root_pos.shape[0]
        expect = {"root_pos": (t, 2, 3), "root_quat": (t, 2, 4), "dof": (t, 2, C.N_DOF)}
        for name, shape in expect.items():
            if getattr(self, name).shape != shape:
                raise MotionFormatError(
                    f"clip {self.clip_id!r}: {name} has shape {getattr(self, name).shape}, expected {shape}"
                )
        if t < 2:
            raise MotionFormatError(f"clip {self.clip_id!r} has {t} frames; at least 2 are needed")
        for name in expect:
            if not np.all(np.isfinite(getattr(self, name))):
                raise MotionFormatError(f"clip {self.clip_id!r}: {name} holds NaN or inf")

    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def seconds(self) -> float:
        return (self.num_frames - 1) / self.fps

    def qpos(self) -> np.ndarray:
        """MuJoCo generalised positions per frame and agent, (T, 2, 35), float64."""
        return np.concatenate([self.root_pos, self.root_quat, self.dof], axis=-1).astype(np.float64)

    def summary(self) -> dict:
        """What `motions show` prints: id, kind, texts, length and parameters."""
        return {"clip_id": self.clip_id, "kind": self.kind, "texts": self.texts, "frames": self.num_frames,
                "seconds": round(self.seconds, 3), "params": self.params}  # fmt: skip

    def to_arrays(self) -> dict[str, np.ndarray]:
        meta = {"clip_id": self.clip_id, "kind": self.kind, "texts": self.texts, "fps": self.fps, "params": self.params}
        return {
            "root_pos": self.root_pos,
            "root_quat": self.root_quat,
            "dof": self.dof,
            "meta": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
        }

    @classmethod
    def from_arrays(cls, arrays, source: str = "<arrays>") -> MotionClip:
        try:
            meta = json.loads(bytes(np.asarray(arrays["meta"], dtype=np.uint8)).decode())
            return cls(
                clip_id=meta["clip_id"],
                kind=meta["kind"],
                texts=list(meta["texts"]),
                root_pos=arrays["root_pos"],
                root_quat=arrays["root_quat"],
                dof=arrays["dof"],
                fps=float(meta["fps"]),
                params=dict(meta.get("params", {})),
            )
        except MotionFormatError:
            raise
        except (KeyError, ValueError, TypeError) as err:
            raise MotionFormatError(f"{source}: not a motion clip ({err})") from err

    def save(self, path: str | Path) -> None:
        np.savez_compressed(path, **self.to_arrays())

    @classmethod
    def load(cls, path: str | Path) -> MotionClip:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"motion clip file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as arrays:
                return cls.from_arrays(arrays, source=str(path))
        except (OSError, ValueError) as err:
            if isinstance(err, MotionFormatError):
                raise
            raise MotionFormatError(f"{path}: not a readable motion clip ({err})") from err


def clip_qvel(clip: MotionClip) -> np.ndarray:
    """Generalised velocities (T, 2, 34) of a clip by finite differences (last frame repeated),
    in MuJoCo's conventions: root linear velocity in the world, root angular velocity in the
    pelvis frame, hinge rates."""
    import torch

    from interagent import rotations as R

    fps = clip.fps
    q = torch.from_numpy(clip.root_quat.astype(np.float64))
    dq = R.quat_mul(R.quat_conj(q[:-1]), q[1:])  # pelvis-frame rotation from t to t + 1
    ang = R.quat_to_axis_angle(dq).numpy() * fps
    lin = np.diff(clip.root_pos.astype(np.float64), axis=0) * fps
    dof = np.diff(clip.dof.astype(np.float64), axis=0) * fps
    v = np.concatenate([lin, ang, dof], -1)
    return np.concatenate([v, v[-1:]], 0)
