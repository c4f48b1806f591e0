"""One agent's authored timeline -> joint angles, root trajectory and planted feet.

A `Performer` holds per-frame intentions in the world frame (where the pelvis goes and faces,
how the spine bends, where each hand should be, where to look) and turns them into MuJoCo
coordinates with the rig's IK. Feet come from a footstep planner that keeps each foot planted
until the pelvis has moved away from it, then swings it to its new place, one foot at a time
(with `double_support` seconds of both feet planted between swings, if set); a planted foot
does not slide. With `sway` set, the pelvis shifts over the supporting foot: sideways by a
share of the way (`balance="share"`), or onto the path of an inverted pendulum balanced over
the planned support (`balance="lipm"`, sideways and along the walk). The root height is
finally shifted so that the lowest sole corner touches the floor in every frame.
"""

from __future__ import annotations

import numpy as np

from interagent.motion import rig
from interagent.sim import constants as C

SIDES = ("right", "left")
REST_ARM = {"right": np.array([0.05, -0.12, 0.0, 0.25]), "left": np.array([0.05, 0.12, 0.0, 0.25])}
_ARM_DOFS = {s: [f"{s}_shoulder_y", f"{s}_shoulder_x", f"{s}_shoulder_z", f"{s}_elbow"] for s in SIDES}
FACE = np.array([0.0, 0.0, 0.44])  # the face, in the torso frame (head pivot 0.34 + 0.1)
_LEG_DOFS = {s: [f"{s}_hip_y", f"{s}_hip_x", f"{s}_hip_z", f"{s}_knee", f"{s}_ankle_y", f"{s}_ankle_x", f"{s}_ankle_z"] for s in SIDES}


def _idx(names):
    return [C.DOF_INDEX[n] for n in names]


class Performer:
    """Intentions of one agent over `t` (T,) seconds. Arrays may be edited in place by a kind."""

    def __init__(self, t: np.ndarray, xy, yaw, pelvis_height: float = 0.9):
        n = len(t)
        self.t = t
        self.xy = np.broadcast_to(np.asarray(xy, dtype=np.float64), (n, 2)).copy()
        self.yaw = np.broadcast_to(np.asarray(yaw, dtype=np.float64), (n,)).copy()
        self.height = np.full(n, pelvis_height)
        self.pitch = np.zeros(n)  # pelvis forward lean, radians
        self.spine = np.zeros((n, 3))  # abdomen (y, x, z)
        self.neck = np.zeros((n, 3))  # neck (y, x, z), added to the look-at angles
        self.look_at: np.ndarray | None = None  # (T, 3) world point to look at
        self.arm = {s: np.tile(REST_ARM[s], (n, 1)) for s in SIDES}
        self.reach_world: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # side -> (targets, weight)
        self.reach_torso: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.elbow_pole: dict[str, np.ndarray] = {}  # side -> preferred elbow direction, torso frame
        self.foot_offset = {"right": np.array([0.0, -0.1]), "left": np.array([0.0, 0.1])}  # heading frame
        self.foot_override: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # side -> (ankle targets, weight)
        self.step_time = 0.4  # seconds per swing
        self.step_height = 0.07
        self.double_support = 0.0  # seconds both feet stay planted between two swings
        self.sway = 0.0  # how far the pelvis shifts over the supporting foot (see `balance`)
        self.balance = "share"  # "share": sway is the share of the way; "lipm": sway scales the pendulum's offset
        self.playback = 1.0  # the clip plays `t` this many times faster (its seconds are t / playback)

    # ---- authoring helpers -------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.t)

    def reach(self, side: str, target, weight, frame: str = "world", pole=None) -> None:
        """Move a hand towards `target` (3,) or (T, 3) with `weight` (T,) in [0, 1]; `pole` is
        where the elbow should point (torso frame), default down, out and back."""
        if pole is not None:
            self.elbow_pole[side] = np.asarray(pole, dtype=np.float64)
        target = np.broadcast_to(np.asarray(target, dtype=np.float64), (self.n, 3)).copy()
        weight = np.broadcast_to(np.asarray(weight, dtype=np.float64), (self.n,)).copy()
        (self.reach_world if frame == "world" else self.reach_torso)[side] = (target, weight)

    def frames(self, xy: np.ndarray | None = None):
        """World pose of the pelvis and the torso per frame: (root_pos, R_root, torso_pos, R_torso),
        with the pelvis at `xy` (T, 2) if given, else at the planned `self.xy`."""
        root_rot = rig.rot_z(self.yaw) @ rig.rot_y(self.pitch)
        root_pos = np.concatenate([self.xy if xy is None else xy, self.height[:, None]], -1)
        torso_rot = root_rot @ rig.euler_yxz(self.spine[:, 0], self.spine[:, 1], self.spine[:, 2])
        torso_pos = root_pos + root_rot @ rig.TORSO_OFFSET
        return root_pos, root_rot, torso_pos, torso_rot

    def torso_point(self, local) -> np.ndarray:
        """A point given in this agent's torso frame, in the world, per frame (T, 3)."""
        _, _, tp, tr = self.frames()
        return tp + np.einsum("tab,b->ta", tr, np.asarray(local, dtype=np.float64))

    def shoulder_point(self, side: str, up: float = 0.0) -> np.ndarray:
        return self.torso_point(rig.SHOULDER[side] + np.array([0.0, 0.0, up]))

    # ---- solving -----------------------------------------------------------------------
    def plan_feet(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ankle positions (T, 2, 3), foot yaw (T, 2) and a planted flag (T, 2), [right, left]."""
        n, dt = self.n, float(self.t[1] - self.t[0])
        swing_frames = max(int(round(self.step_time / dt)), 4)

        def nominal(f: int, s: int) -> np.ndarray:
            f = min(f, n - 1)
            c, si = np.cos(self.yaw[f]), np.sin(self.yaw[f])
            off = self.foot_offset[SIDES[s]]
            return self.xy[f] + np.array([c * off[0] - si * off[1], si * off[0] + c * off[1]])

        plant = [nominal(0, 0), nominal(0, 1)]
        plant_yaw = [self.yaw[0], self.yaw[0]]
        pos = np.zeros((n, 2, 3))
        fyaw = np.zeros((n, 2))
        planted = np.ones((n, 2), dtype=bool)
        swing = None  # (side, start frame, from xy, to xy, from yaw, to yaw)
        rest = max(int(round(self.double_support / dt)), 0)
        free_from = 0  # the first frame a new swing may start
        f = 0
        while f < n:
            if swing is None and f >= free_from:
                ahead = f + swing_frames
                err = [np.linalg.norm(nominal(ahead, s) - plant[s]) + 0.25 * abs(_wrap(self.yaw[min(ahead, n - 1)] - plant_yaw[s])) for s in range(2)]
                s = int(np.argmax(err))
                if err[s] > 0.05 and f < n - swing_frames // 2:
                    target = nominal(ahead + swing_frames // 2, s)
                    swing = (s, f, plant[s].copy(), target, plant_yaw[s], self.yaw[min(ahead, n - 1)])
            for s in range(2):
                pos[f, s, :2], fyaw[f, s] = plant[s], plant_yaw[s]
            if swing is not None:
                s, f0, a, b, ya, yb = swing
                u = (f - f0 + 1) / swing_frames
                w = rig.smoothstep(u)
                pos[f, s, :2] = a + (b - a) * w
                fyaw[f, s] = ya + _wrap(yb - ya) * w
                pos[f, s, 2] = self.step_height * np.sin(np.pi * min(u, 1.0))
                planted[f, s] = False
                if u >= 1.0:
                    plant[s], plant_yaw[s] = b, yb
                    swing = None
                    free_from = f + 1 + rest
            f += 1
        pos[..., 2] += rig.ANKLE_HEIGHT
        return pos, fyaw, planted

    def solve(self) -> dict[str, np.ndarray]:
        """-> dict(root_pos (T, 3), root_quat (T, 4), dof (T, 28), planted (T, 2), reach_error (T,))."""
        n = self.n
        dof = np.zeros((n, C.N_DOF))
        feet, foot_yaw, planted = self.plan_feet()
        xy = self.xy + self.sway * self._balance_offset(feet, planted) if self.sway else None
        root_pos, root_rot, torso_pos, torso_rot = self.frames(xy)
        dof[:, _idx(["abdomen_y", "abdomen_x", "abdomen_z"])] = self.spine
        neck = self.neck.copy()
        if self.look_at is not None:
            head = torso_pos + np.einsum("tab,b->ta", torso_rot, np.array([0.0, 0.0, 0.44]))
            d = np.einsum("tba,tb->ta", torso_rot, self.look_at - head)
            neck[:, 2] += np.arctan2(d[:, 1], d[:, 0])
            neck[:, 0] += np.arctan2(-d[:, 2], np.hypot(d[:, 0], d[:, 1]))
        dof[:, _idx(["neck_y", "neck_x", "neck_z"])] = neck
        reach_error = np.zeros(n)
        for side in SIDES:
            # Reaching blends hand *positions* (the base pose's hand towards each target, layer
            # by layer, on a line kept clear of the shoulder), then solves IK: the hand neither
            # sweeps the overshooting arc of blended joint angles nor passes through the shoulder.
            base = self.arm[side]
            hand = rig.arm_fk(base, side)
            weight_max = np.zeros(n)
            for table, in_world in ((self.reach_torso, False), (self.reach_world, True)):
                if side not in table:
                    continue
                target, weight = table[side]
                local = np.einsum("tba,tb->ta", torso_rot, target - torso_pos) if in_world else target
                hand = _blend_about(rig.SHOULDER[side], hand, local, weight)
                weight_max = np.maximum(weight_max, weight)
            angles = base
            if weight_max.any():
                ik, err = rig.solve_arm(hand, side, self.elbow_pole.get(side))
                beta = np.clip(weight_max / 0.2, 0.0, 1.0)[:, None]
                angles = base + beta * (ik - base)
                reach_error = np.maximum(reach_error, err * (weight_max > 0.99))
            dof[:, _idx(_ARM_DOFS[side])] = angles
        for k, side in enumerate(SIDES):
            ankle = feet[:, k]
            if side in self.foot_override:
                target, weight = self.foot_override[side]
                ankle = ankle + weight[:, None] * (target - ankle)
                planted[:, k] &= weight < 1e-3
            local = np.einsum("tba,tb->ta", root_rot, ankle - root_pos)
            foot_rot = np.swapaxes(root_rot, -1, -2) @ rig.rot_z(foot_yaw[:, k])
            legs, _ = rig.solve_leg(local, foot_rot, side)
            dof[:, _idx(_LEG_DOFS[side])] = legs
        root_quat = rig.matrix_to_quat(root_rot)
        lowest = rig.sole_heights(root_pos, root_quat, dof).min(-1)
        root_pos = root_pos.copy()
        root_pos[:, 2] -= lowest
        return {"root_pos": root_pos, "root_quat": root_quat, "dof": dof, "planted": planted, "reach_error": reach_error}

    def _balance_offset(self, feet, planted) -> np.ndarray:
        dt = float(self.t[1] - self.t[0])
        if self.balance == "lipm":
            return _pendulum_offset(self.xy, feet, planted, dt / self.playback, float(np.mean(self.height)))
        return _support_shift(self.xy, self.yaw, feet, planted, dt)


def face_to_face(t, d: float, height: float) -> tuple[Performer, Performer]:
    """Two performers over `t` standing `d` m apart, facing each other: the actor at x = -d/2
    facing +x, the partner at +d/2 facing -x."""
    a = Performer(t, [-d / 2, 0.0], 0.0, height)
    b = Performer(t, [d / 2, 0.0], np.pi, height)
    return a, b


def look_at_each_other(a: Performer, b: Performer) -> None:
    a.look_at = b.torso_point(FACE)
    b.look_at = a.torso_point(FACE)


def _support_centre(feet, planted) -> np.ndarray:
    """(T, 2): the planted foot in single support, the feet's midpoint in double support."""
    w = planted.astype(np.float64)
    w[w.sum(1) == 0] = 1.0
    return (feet[..., :2] * w[..., None]).sum(1) / w.sum(1)[:, None]


def _across(offset, yaw) -> np.ndarray:
    """The part of offsets (T, 2) across the heading."""
    side = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
    return (offset * side).sum(-1, keepdims=True) * side


def _pendulum_offset(xy, feet, planted, dt: float, height: float, g: float = 9.81) -> np.ndarray:
    """Offset (T, 2) from the authored path to the pelvis path of a linear inverted pendulum
    (Kajita et al. 2003) of the pelvis height whose centre of pressure p is the planted ankle
    in single support and the ankles' midpoint in double support: x with x - x'' h / g = p,
    at rest on p at both ends (one dense solve of its tridiagonal system). x'' = (g / h)(x - p)
    is then an acceleration the support can make, sideways and along the walk alike: the pelvis sways
    +-3-4 cm over feet 10 cm apart at 0.6 s a step, starts by falling towards the first
    step and stops over the last ones, where the authored path (a smoothstep at up to
    0.8 m/s) would need the centre of pressure far outside the feet."""
    p = _support_centre(feet, planted)
    n, c = len(p), height / (g * dt * dt)
    a = np.diag(np.full(n, 1 + 2 * c)) - c * (np.eye(n, k=1) + np.eye(n, k=-1))
    a[0, :], a[-1, :] = 0.0, 0.0  # ends: on the centre of pressure
    a[0, 0] = a[-1, -1] = 1.0
    return np.linalg.solve(a, p) - xy


def _support_shift(xy, yaw, feet, planted, dt: float, lead_s: float = 0.08) -> np.ndarray:
    """Sideways offset (T, 2) from the pelvis to the centre of support: the planted foot in
    single support, the feet's midpoint in double support. Smoothed over `lead_s` so the weight
    moves over the stance foot just before the other one lifts, as in walking; only the part
    across the heading is kept, so the pelvis sways and does not surge."""
    centre = _support_centre(feet, planted)
    half = 3 * int(round(lead_s / dt))
    k = np.arange(-half, half + 1)
    kernel = np.exp(-0.5 * (k * dt / lead_s) ** 2)
    kernel /= kernel.sum()
    pad = np.pad(centre - xy, ((half, half), (0, 0)), mode="edge")
    offset = np.stack([np.convolve(pad[:, i], kernel, mode="valid") for i in range(2)], -1)
    return _across(offset, yaw)


def _blend_about(centre: np.ndarray, p0: np.ndarray, p1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Points between p0 and p1 (T, 3) by weight w (T,): along the straight line, but pushed out
    to at least the interpolated distance from `centre` (capped at 0.3 m), so a hand never
    passes through its own shoulder and never overshoots the line's far end."""
    p = p0 + w[:, None] * (p1 - p0)
    v = p - centre
    r = np.linalg.norm(v, axis=-1)
    r_min = np.minimum((1 - w) * np.linalg.norm(p0 - centre, axis=-1) + w * np.linalg.norm(p1 - centre, axis=-1), 0.3)
    return centre + v * (np.maximum(r, r_min) / np.maximum(r, 1e-9))[:, None]


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi
