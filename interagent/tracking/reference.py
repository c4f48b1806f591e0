"""Reference motions as flat arrays for the tracking environments.

All clips of a split are concatenated frame by frame. Velocities come from finite differences
at 30 fps (MuJoCo conventions: root linear velocity in the world, root angular velocity in the
pelvis frame, hinge rates), and body states from the batched forward kinematics, so the
reference and the simulation are described by the same functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from interagent.motion.clip import MotionClip, clip_qvel
from interagent.sim.kinematics import forward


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


def library_bank(split: str, limit: int | None = None, path: str | None = None, kinds: list[str] | None = None) -> tuple[ReferenceBank, str]:
    """The reference bank of one split of the motion library at `path` (default: the newest),
    of some interaction kinds only if given (an unknown or empty kind is refused by name), and
    with `limit` N clips spread evenly over the split (and so over the kinds); with the
    library's version."""
    from interagent.motion.library import MotionLibrary

    lib = MotionLibrary.open(path) if path else MotionLibrary.open_default()
    ids = lib.clip_ids(split)
    if kinds:
        by_kind = {k: lib.clip_ids(split, kind=k) for k in kinds}
        if unknown := [k for k, v in by_kind.items() if not v]:
            raise ValueError(f"no {split} clips of kind(s) {', '.join(unknown)} in the motion library")
        ids = [c for v in by_kind.values() for c in v]
    if limit and limit < len(ids):
        ids = [ids[i] for i in np.unique(np.linspace(0, len(ids) - 1, limit).round().astype(int))]
    return ReferenceBank.from_clips([lib.get(c) for c in ids]), lib.manifest["version"]


STANDING_VERSION = "standing"
"""The data version of `standing_bank`, recorded with a policy trained on it."""


def standing_bank(clips: int = 12, seconds: float = 10.0) -> tuple[ReferenceBank, str]:
    """A reference bank of the rest pose held still, `clips` pairs at start gaps spread over
    0.6-2.8 m (where the library's kinds start), each `seconds` long: what a balance policy
    trained with shoves follows (`track train --standing`), the pose the balance guard holds."""
    return ReferenceBank.from_clips(_standing_clips(clips, seconds)), STANDING_VERSION


def _standing_clips(clips: int = 12, seconds: float = 10.0) -> list[MotionClip]:
    from interagent.motion.rest_pose import rest_clip

    return [rest_clip(float(gap), seconds, f"standing_{i:02d}") for i, gap in enumerate(np.linspace(0.6, 2.8, clips))]


SETTLE_VERSION = "settle"
"""The data version of `settle_bank`, recorded with a policy trained on it."""


def settle_clip(clip: MotionClip, frame: int, lead_s: float = 0.5, blend_s: float = 0.5, hold_s: float = 2.0) -> MotionClip:
    """`lead_s` of `clip` up to `frame`, then its pose blended over `blend_s` into the rest pose
    where each agent stands at `frame` (`plan_tracking.standing_reference`), held for `hold_s`:
    what the balance guard asks of an agent it takes mid-act (`plan_tracking.toward_rest`)."""
    from interagent.plan_tracking import standing_reference, toward_rest

    q = clip.qpos().astype(np.float64)
    lead = q[max(0, frame - int(round(lead_s * clip.fps))) : frame + 1]
    rest = standing_reference(q[frame][None])[0, 0]
    w = np.linspace(0.0, 1.0, max(2, int(round(blend_s * clip.fps))) + 1)[1:, None, None]
    blend = toward_rest(q[frame][None], rest[None], w)
    hold = np.repeat(rest[None], max(2, int(round(hold_s * clip.fps))), 0)
    out = np.concatenate([lead, blend, hold]).astype(np.float32)
    return MotionClip(f"{clip.clip_id}_settle{frame}", "standing", ["(standing)"], out[..., :3], out[..., 3:7], out[..., 7:], fps=clip.fps)


def caught_settle_clips(files: list[str], min_gap: float = 0.55) -> list[MotionClip]:
    """A `settle_clip` from the end of every segment of the `dit eval --catches` files (the
    states up to each take of the balance guard in a model's closed loop, `guard.caught_segments`)
    whose pelvises are at least `min_gap` m apart there: the half second before the take, then
    settling into the rest pose where the pair stands. A file given twice counts twice."""
    from interagent.metrics import pelvis_gap

    out = []
    for n, f in enumerate(files):
        try:
            segments = np.load(f)["segments"]
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"{f} is not a file of the guard's takes (dit eval --guard --catches FILE): {e}") from None
        for i, q in enumerate(segments):
            if pelvis_gap(q[-1]) >= min_gap:
                clip = MotionClip(f"caught{n}_{i:04d}", "standing", ["(standing)"], q[..., :3], q[..., 3:7], q[..., 7:])
                out.append(settle_clip(clip, len(q) - 1))
    return out


def settle_bank(clips: int = 240, seed: int = 0, min_gap: float = 0.55, path: str | None = None, caught: list[str] | None = None) -> tuple[ReferenceBank, str]:
    """A reference bank of `settle_clip`s from `clips` train clips of the motion library spread
    over its kinds, each cut at a random frame where the pelvises are at least `min_gap` m
    apart (the rest pose needs the room), together with `standing_bank`'s clips: the
    references of a balance policy that must come to rest from any pose of the data, shoved
    (`track train --settle`); with `caught`, also `caught_settle_clips` of those files (the
    states a model's closed loop hands the guard, `--settle-caught`)."""
    from interagent.metrics import pelvis_gap
    from interagent.motion.library import MotionLibrary

    lib = MotionLibrary.open(path) if path else MotionLibrary.open_default()
    ids = lib.clip_ids("train")
    ids = [ids[i] for i in np.unique(np.linspace(0, len(ids) - 1, min(clips, len(ids))).round().astype(int))]
    rng = np.random.default_rng(seed)
    out = []
    for c in ids:
        clip = lib.get(c)
        q = clip.qpos()
        room = np.flatnonzero([pelvis_gap(f) >= min_gap for f in q])
        if len(room):
            out.append(settle_clip(clip, int(rng.choice(room))))
    return ReferenceBank.from_clips(out + caught_settle_clips(caught or [], min_gap) + _standing_clips()), SETTLE_VERSION

