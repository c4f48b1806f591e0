"""InterHuman dataset loader (the released layout), with conversion to our Z-up frame.

Layout under `root`::

    annots/<id>.txt                          text descriptions, one per line (blank lines dropped)
    motions_processed/person1/<id>.npy       (T, 492) float per frame, 30 fps, Y up:
    motions_processed/person2/<id>.npy         columns 0-65 = 22 SMPL joint positions (x, y, z), metres;
                                               186-311 = 6D joint rotations; the rest is left alone
    split/{train,val,test,ignore_list}.txt   one id per line (also accepted directly under root)

Axes: InterHuman is Y up with SMPL's canonical person facing +z, left +x. `yup_to_zup` maps
(x, y, z) -> (z, x, y), a cyclic permutation, i.e. a proper rotation (det +1), so a person facing +z
in the data faces +x in ours with its left on +y, exactly like our humanoid in its zero pose.

Errors: a missing root or sub-directory, split file or annots file raises FileNotFoundError; an
unknown id (no annots and no motion file, or not a plain file name) raises KeyError; a malformed
array (not 2-D, width != 492, NaN/inf, fewer than 2 frames, person1/person2 length mismatch) or an
empty annots file raises MotionFormatError. Every message names the file or id.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from interagent.motion.clip import MotionClip, MotionFormatError
from interagent.motion.retarget import Retargeter, RetargetResult

N_COLUMNS = 492
JOINT_COLUMNS = slice(0, 66)  # 22 joints x (x, y, z)
ROT6D_COLUMNS = slice(186, 312)  # 21 joints x 6, not used by the retargeter
SPLITS = ("train", "val", "test")
PERSONS = ("person1", "person2")
FPS = 30.0

YUP_TO_ZUP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # zup = YUP_TO_ZUP @ yup


def yup_to_zup(points: np.ndarray) -> np.ndarray:
    """(..., 3) InterHuman Y-up coordinates -> our Z-up frame: (x, y, z) -> (z, x, y)."""
    return np.asarray(points)[..., [2, 0, 1]]


def zup_to_yup(points: np.ndarray) -> np.ndarray:
    """Inverse of `yup_to_zup`: (x, y, z) -> (y, z, x)."""
    return np.asarray(points)[..., [1, 2, 0]]


class InterHumanDataset:
    """Read-only view of an InterHuman directory; nothing is loaded until asked for."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        for d in (self.root, self.root / "annots", *(self.root / "motions_processed" / p for p in PERSONS)):
            if not d.is_dir():
                raise FileNotFoundError(f"InterHuman directory not found: {d}")

    # -- splits and texts -----------------------------------------------------------------------
    def _list_file(self, name: str) -> Path | None:
        for cand in (self.root / "split" / f"{name}.txt", self.root / f"{name}.txt"):
            if cand.is_file():
                return cand
        return None

    def _read_list(self, name: str, required: bool = True) -> list[str]:
        path = self._list_file(name)
        if path is None:
            if required:
                raise FileNotFoundError(f"InterHuman split file not found: {self.root / 'split' / name}.txt "
                                        f"(nor {self.root / name}.txt)")  # fmt: skip
            return []
        return list(dict.fromkeys(line.strip() for line in path.read_text().splitlines() if line.strip()))

    def ids(self, split: str) -> list[str]:
        """Clip ids of `split` ('train', 'val' or 'test') in file order, minus ignore_list.txt (optional)."""
        if split not in SPLITS:
            raise KeyError(f"unknown InterHuman split {split!r}; expected one of {SPLITS}")
        ignored = set(self._read_list("ignore_list", required=False))
        return [i for i in self._read_list(split) if i not in ignored]

    def ignored(self) -> list[str]:
        return self._read_list("ignore_list", required=False)

    def _paths(self, clip_id: str) -> tuple[Path, Path, Path]:
        clip_id = str(clip_id)
        if not clip_id or Path(clip_id).name != clip_id or clip_id in (".", ".."):
            raise KeyError(f"invalid InterHuman clip id {clip_id!r}")
        annots = self.root / "annots" / f"{clip_id}.txt"
        p1, p2 = (self.root / "motions_processed" / p / f"{clip_id}.npy" for p in PERSONS)
        if not (annots.exists() or p1.exists() or p2.exists()):
            raise KeyError(f"unknown InterHuman clip id {clip_id!r}: no {annots.name} in annots/ and no {p1.name} "
                           f"in motions_processed/ under {self.root}")  # fmt: skip
        return annots, p1, p2

    def texts(self, clip_id: str) -> list[str]:
        path = self._paths(clip_id)[0]
        if not path.is_file():
            raise FileNotFoundError(f"InterHuman annotation file not found for clip {clip_id!r}: {path}")
        lines = [ln.strip() for ln in path.read_text(encoding="utf-8", errors="replace").splitlines()]
        lines = [ln for ln in lines if ln]
        if not lines:
            raise MotionFormatError(f"{path}: no text descriptions")
        return lines

    # -- motion ---------------------------------------------------------------------------------
    def raw(self, clip_id: str) -> tuple[np.ndarray, np.ndarray]:
        """The two (T, 492) float32 arrays as stored, validated."""
        _, *paths = self._paths(clip_id)
        arrays = []
        for path in paths:
            if not path.is_file():
                raise FileNotFoundError(f"InterHuman motion file not found for clip {clip_id!r}: {path}")
            try:
                a = np.load(path, allow_pickle=False)
            except (OSError, ValueError) as err:
                raise MotionFormatError(f"{path}: not a readable .npy array ({err})") from err
            if a.ndim != 2 or a.shape[1] != N_COLUMNS or not np.issubdtype(a.dtype, np.number):
                raise MotionFormatError(f"{path}: array of shape {a.shape} ({a.dtype}), expected (T, {N_COLUMNS})")
            if a.shape[0] < 2:
                raise MotionFormatError(f"{path}: {a.shape[0]} frames; at least 2 are needed")
            if not np.all(np.isfinite(a[:, JOINT_COLUMNS])):
                raise MotionFormatError(f"{path}: joint positions hold NaN or inf")
            arrays.append(a.astype(np.float32, copy=False))
        if arrays[0].shape[0] != arrays[1].shape[0]:
            raise MotionFormatError(f"clip {clip_id!r}: {paths[0]} has {arrays[0].shape[0]} frames but {paths[1]} has "
                                    f"{arrays[1].shape[0]}")  # fmt: skip
        return arrays[0], arrays[1]

    def joints(self, clip_id: str) -> np.ndarray:
        """SMPL-22 joint positions (T, 2, 22, 3), float64, metres, in our Z-up frame."""
        p1, p2 = self.raw(clip_id)
        yup = np.stack([p1[:, JOINT_COLUMNS], p2[:, JOINT_COLUMNS]], axis=1).reshape(len(p1), 2, 22, 3)
        return yup_to_zup(yup.astype(np.float64))

    def retarget(self, clip_id: str, retargeter: Retargeter | None = None, **kwargs) -> RetargetResult:
        return (retargeter or Retargeter()).retarget(self.joints(clip_id), **kwargs)

    def load_clip(self, clip_id: str, retargeter: Retargeter | None = None, **kwargs) -> MotionClip:
        """Texts + retargeted motion as a MotionClip (kind 'interhuman', 30 fps); the scale and the
        fitting error are in clip.params."""
        texts = self.texts(clip_id)
        clip = self.retarget(clip_id, retargeter, **kwargs).to_clip(str(clip_id), texts, kind="interhuman")
        clip.fps = FPS
        return clip
