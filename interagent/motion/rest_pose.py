"""The rest pose every clip of the library starts from, where every closed-loop episode
starts too: knees a little bent, arms at rest, soles on the floor."""

from __future__ import annotations

import functools

import numpy as np

from interagent.motion.performer import face_to_face, look_at_each_other
from interagent.rules import REST_GAP
from interagent.sim import constants as C


def rest_pair_qpos(distance: float = REST_GAP, height: float = 0.9125) -> np.ndarray:
    """qpos (2, 35) of the pair standing face to face `distance` m apart (agent 0 at -x) in the
    rest pose every clip starts from. The closed loop starts here, in the states the data
    begins with; MuJoCo's zero pose (legs straight, arms hanging) lies about 4 normalised
    units from every state in the data."""
    a, b = face_to_face(np.arange(2) / C.CONTROL_HZ, distance, height)  # the foot planner needs two frames
    look_at_each_other(a, b)
    solved = [perf.solve() for perf in (a, b)]
    return np.stack([np.concatenate([s["root_pos"][0], s["root_quat"][0], s["dof"][0]]) for s in solved]).astype(np.float64)


def rest_qpos(gap: float = REST_GAP) -> np.ndarray:
    """`rest_pair_qpos(gap)`, solved once per gap (to the mm); a copy the caller may change."""
    return _solved(round(gap, 3)).copy()


@functools.cache
def _solved(gap: float) -> np.ndarray:
    return rest_pair_qpos(gap)


def rest_clip(gap: float = REST_GAP, seconds: float = 10.0, clip_id: str = "standing"):
    """A clip of the rest pair `gap` m apart held still for `seconds` (at least two frames), of
    kind "standing": the reference a standing tracker follows."""
    from interagent.motion.clip import MotionClip

    q = np.repeat(rest_qpos(gap)[None], max(2, int(round(seconds * C.CONTROL_HZ))), 0)
    return MotionClip(clip_id, "standing", ["(standing)"], q[..., :3], q[..., 3:7], q[..., 7:])
