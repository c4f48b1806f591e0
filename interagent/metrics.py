"""Physical plausibility metrics of simulated two-person motion, from world-frame body positions.

All metrics read body-origin positions of shape (2, 15, 3) per frame (2 agents, the 15 bodies of
`constants.BODY_NAMES`, world xyz in metres, z up, floor at z = 0), sampled every `dt` seconds.

The *sole height* of a foot is the height of its foot-body origin minus the height of that origin
above the bottom of its sole box when the humanoid stands in the world's reset pose (measured once
from MuJoCo, see `foot_origin_height`); it ignores foot tilt, which is small in contact. Per frame
and agent the *lowest sole height* is the minimum over the two feet. The metrics follow the usual
definitions of physics-based motion papers (PhysDiff, PHC):

- ``floating_mm``: mean over frames and agents of max(0, lowest sole height - 5 mm), in mm: how far
  the lower foot hovers above the floor beyond a 5 mm tolerance.
- ``penetration_mm``: mean over frames and agents of max(0, -lowest sole height), in mm: how deep
  the lower foot sinks below the floor.
- ``skating_mm``: mean horizontal (xy) displacement of a foot between two consecutive frames, in mm,
  averaged over the foot-frame pairs where that foot is in contact (sole height under 2 cm in both
  frames); 0 when no foot is ever in contact.
- ``jerk``: mean magnitude of the third finite difference of the body positions divided by dt^3,
  in m/s^3, over every body, agent and window of 4 consecutive frames; 0 with fewer than 4 frames.
- ``frames``: number of frames.

`PhysicalMetrics` accumulates them frame by frame (O(1) per frame, used live by the studio);
`physical_metrics` computes the same numbers for a whole (T, 2, 15, 3) sequence at once.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from interagent.sim import constants as C
from interagent.sim.kinematics import forward
from interagent.sim.scene import build_world

FLOAT_TOLERANCE_M = 0.005
"""Sole heights up to this count as touching the floor for `floating_mm`."""
CONTACT_HEIGHT_M = 0.02
"""A foot is in contact when its sole height is below this (in both frames, for `skating_mm`)."""
FEET = np.array([C.BODY_INDEX["right_foot"], C.BODY_INDEX["left_foot"]])
FRAME_SHAPE = (C.N_AGENTS, C.N_BODIES, 3)


@lru_cache(maxsize=1)
def foot_origin_height() -> float:
    """Height (m) of a foot-body origin above the bottom of its sole box in the standing reset pose.

    Built once from the MuJoCo world: mean over the four feet of xpos_z minus the lowest z of the
    foot box geom. The reset pose stands on the floor, so this is also the foot-origin height there.
    """
    world = build_world()
    m, d = world.model, world.data
    heights = []
    for agent in world.agents:
        for body in agent.body_ids[FEET]:
            geoms = [g for g in agent.geom_ids if m.geom_bodyid[g] == body]
            bottoms = [d.geom_xpos[g, 2] - np.abs(d.geom_xmat[g].reshape(3, 3)[2]) @ m.geom_size[g] for g in geoms]
            heights.append(d.xpos[body, 2] - min(bottoms))
    return float(np.mean(heights))


def _check(x: np.ndarray, shape: tuple[int | None, ...], what: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, x.shape)):
        expected = "(" + ", ".join("T" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{what} must have shape {expected}, got {tuple(x.shape)}")
    return x


def _sole_heights(body_pos: np.ndarray) -> np.ndarray:
    """(..., 2, 15, 3) body positions -> (..., 2, 2) sole heights of the right and left foot."""
    return body_pos[..., FEET, 2] - foot_origin_height()


class PhysicalMetrics:
    """Incremental accumulator of the module's metrics: `add` one (2, 15, 3) frame per control step.

    Keeps running sums and the last 3 frames only; `summary()` equals `physical_metrics` of the
    stacked frames (up to floating-point summation order).
    """

    def __init__(self, dt: float = 1.0 / C.CONTROL_HZ) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.dt = float(dt)
        self.reset()

    def reset(self) -> None:
        self._recent: list[np.ndarray] = []  # last <= 3 frames, oldest first
        self._frames = 0
        self._floating = 0.0  # sums in metres over frame-agents
        self._penetration = 0.0
        self._skating = 0.0  # sum over in-contact foot-frame pairs
        self._skating_n = 0
        self._jerk = 0.0  # sum of |third difference| in metres over body-windows
        self._jerk_n = 0

    def add(self, body_pos: np.ndarray) -> None:
        """Add one frame of world body positions, shape (2, 15, 3), metres."""
        p = _check(body_pos, FRAME_SHAPE, "body_pos").copy()
        h = _sole_heights(p)
        low = h.min(-1)
        self._floating += float(np.maximum(0.0, low - FLOAT_TOLERANCE_M).sum())
        self._penetration += float(np.maximum(0.0, -low).sum())
        self._frames += 1
        if self._recent:
            prev = self._recent[-1]
            contact = (h < CONTACT_HEIGHT_M) & (_sole_heights(prev) < CONTACT_HEIGHT_M)
            step = np.linalg.norm(p[:, FEET, :2] - prev[:, FEET, :2], axis=-1)
            self._skating += float(step[contact].sum())
            self._skating_n += int(contact.sum())
        if len(self._recent) == 3:
            d3 = np.diff(np.stack([*self._recent, p]), n=3, axis=0)[0]
            self._jerk += float(np.linalg.norm(d3, axis=-1).sum())
            self._jerk_n += d3.shape[0] * d3.shape[1]
            self._recent.pop(0)
        self._recent.append(p)

    def summary(self) -> dict:
        """floating_mm, skating_mm, jerk (m/s^3), penetration_mm (floats) and frames (int)."""
        n = max(self._frames * C.N_AGENTS, 1)
        return {
            "floating_mm": 1000.0 * self._floating / n,
            "skating_mm": 1000.0 * self._skating / self._skating_n if self._skating_n else 0.0,
            "jerk": self._jerk / self._jerk_n / self.dt**3 if self._jerk_n else 0.0,
            "penetration_mm": 1000.0 * self._penetration / n,
            "frames": self._frames,
        }


def physical_metrics(body_pos: np.ndarray, dt: float = 1.0 / C.CONTROL_HZ) -> dict:
    """The module's metrics of a whole sequence of world body positions, shape (T, 2, 15, 3)."""
    p = _check(body_pos, (None, *FRAME_SHAPE), "body_pos")
    if dt <= 0:
        raise ValueError(f"dt must be positive, got {dt}")
    if len(p) == 0:
        return {"floating_mm": 0.0, "skating_mm": 0.0, "jerk": 0.0, "penetration_mm": 0.0, "frames": 0}
    h = _sole_heights(p)  # (T, 2, 2)
    low = h.min(-1)  # (T, 2)
    contact = (h[1:] < CONTACT_HEIGHT_M) & (h[:-1] < CONTACT_HEIGHT_M)
    step = np.linalg.norm(np.diff(p[:, :, FEET, :2], axis=0), axis=-1)  # (T-1, 2, 2)
    jerk = np.linalg.norm(np.diff(p, n=3, axis=0), axis=-1) if len(p) >= 4 else np.zeros(0)
    return {
        "floating_mm": 1000.0 * float(np.maximum(0.0, low - FLOAT_TOLERANCE_M).mean()),
        "skating_mm": 1000.0 * float(step[contact].mean()) if contact.any() else 0.0,
        "jerk": float(jerk.mean()) / dt**3 if jerk.size else 0.0,
        "penetration_mm": 1000.0 * float(np.maximum(0.0, -low).mean()),
        "frames": len(p),
    }


def body_positions_from_qpos(qpos: np.ndarray) -> np.ndarray:
    """(T, 2, 35) MuJoCo qpos of both agents -> (T, 2, 15, 3) world body-origin positions (batched FK)."""
    q = _check(qpos, (None, C.N_AGENTS, C.QPOS_PER_AGENT), "qpos")
    return forward(q).pos.numpy()


def motion_extent(qpos: np.ndarray, top: int = 5) -> float:
    """How much a pair moves: per agent, the range (max - min, rad) of each of its 28 joint
    angles over the sequence, the mean of the `top` largest, averaged over the two agents.
    qpos (T, 2, 35). A pair that stands still scores about 0; waving an arm scores about the
    arm's swing. Read against the same figure of the library's clips of the prompt's kind:
    falls are rare in a pair that hardly moves, so a fall rate needs this beside it."""
    q = _check(np.asarray(qpos, dtype=np.float64), (None, 2, C.QPOS_PER_AGENT), "qpos")[:, :, 7:]
    ranges = np.ptp(q, axis=0) if len(q) else np.zeros((2, C.N_DOF))  # (2, 28)
    return float(np.sort(ranges, axis=-1)[:, -top:].mean())


def pelvis_gap(qpos: np.ndarray) -> float:
    """Metres between the two pelvises on the floor plane, one pair state qpos (2, 35): with
    its value at an episode's start and end it tells whether an approach walk got anywhere."""
    q = _check(np.asarray(qpos, dtype=np.float64), (2, C.QPOS_PER_AGENT), "qpos")
    return float(np.linalg.norm(q[0, :2] - q[1, :2]))


def interpenetration_mm(qpos: np.ndarray, world=None) -> float:
    """How deep the two bodies sink into each other: per frame, the deepest penetration (mm)
    among the contacts between a geom of agent 0 and a geom of agent 1, averaged over frames
    (0 for a frame without such a contact). qpos (T, 2, 35), read by `mj_forward` in `world`
    (a `sim.scene.World` to reuse across calls; a new one by default), so a kinematic clip and
    a simulated episode are measured alike."""
    import mujoco

    q = _check(qpos, (None, C.N_AGENTS, C.QPOS_PER_AGENT), "qpos")
    if len(q) == 0:
        return 0.0
    world = world or build_world()
    m, d = world.model, world.data
    owner = np.full(m.ngeom, -1)
    for k, agent in enumerate(world.agents):
        owner[agent.geom_ids] = k
    depth = np.zeros(len(q))
    for t, frame in enumerate(q):
        world.set_qpos(frame)
        mujoco.mj_forward(m, d)
        for c in d.contact[: d.ncon]:
            if owner[c.geom1] >= 0 and owner[c.geom2] >= 0 and owner[c.geom1] != owner[c.geom2] and c.dist < 0:
                depth[t] = max(depth[t], -c.dist)
    return 1000.0 * float(depth.mean())
