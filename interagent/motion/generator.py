"""The procedural generator of the two-person interaction clips (the motion library's source).

Every kind is a small choreography function `(t_nominal, p) -> (actor, partner)` of two
`Performer`s, where `p` holds the sampled parameters (distance, speed, hand, amplitude, delay,
...) and `t_nominal = t * speed`. The actor starts at x = -d/2 facing +x, the partner at
+d/2 facing -x; `generate` then swaps the agents when the partner is the one who acts in the
text ("who acts"), turns the whole pair by a random yaw, and solves both with the rig.
Seconds below are nominal (at speed 1).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from interagent import rotations as R
from interagent.motion import rig
from interagent.motion.clip import MotionClip
from interagent.motion.performer import FACE, Performer, face_to_face, look_at_each_other
from interagent.motion.texts import TRAIN, fill
from interagent.sim import constants as C

env = rig.envelope
# Versions 2 and 3 changed only the `approach` walk (below); every other kind is the same clip
# for clip. Older versions still build (`motions build --version 1`): version 1 is the library
# the shipped Inter-DiT models' rollouts were collected on.
GENERATOR_VERSION = 3
VERSIONS = (1, 2, 3)
FPS = C.CONTROL_HZ
GUARD = {"right": np.array([0.24, -0.11, 0.34]), "left": np.array([0.24, 0.11, 0.34])}  # fists, torso frame
SIGN = {"right": -1.0, "left": 1.0}  # which side of the own body (y) a hand is on
OTHER = {"right": "left", "left": "right"}


def _move(perf: Performer, dx, forward: bool = True) -> None:
    """Shift a performer along its own facing direction by dx (T,) metres."""
    yaw = perf.yaw
    perf.xy += np.stack([np.cos(yaw), np.sin(yaw)], -1) * np.asarray(dx)[:, None]


def _guard(perf: Performer, weight=1.0) -> None:
    for s in ("right", "left"):
        perf.reach(s, GUARD[s], weight, frame="torso")


# ---- the kinds ---------------------------------------------------------------------------


def handshake(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    h = p["hand"]
    z = 0.98 + 0.05 * p["amp"] - 0.05
    shake = 0.035 * p["amp"] * np.sin(2 * np.pi * 2.2 * t) * env(t, 1.5, 1.8, 2.9, 3.2)
    for perf, dx, delay in ((a, -0.04, 0.0), (b, 0.04, p["delay"])):
        w = env(t, 0.4 + delay, 1.4, 3.2, 4.0)
        perf.reach(h, np.stack([np.full_like(t, dx), np.zeros_like(t), z + shake], -1), w)
        perf.spine[:, 0] = 0.12 * w
    look_at_each_other(a, b)
    return a, b


def high_five(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    h = p["hand"]
    z = 1.62 + 0.06 * p["amp"]
    for perf, dx, delay in ((a, -0.04, 0.0), (b, 0.04, p["delay"] * 0.3)):
        w = env(t, 0.5 + delay, 1.3, 1.45, 2.2)
        perf.reach(h, [dx, 0.0, z], w)
        perf.spine[:, 0] = 0.1 * w
    look_at_each_other(a, b)
    return a, b


def hug(t, p):
    """The actor's arms go over the partner's shoulders, the partner's around the actor's
    waist; hands travel round the partner's sides (an arc in the partner's torso frame)."""
    d_far = p["distance"] + 0.6
    a, b = face_to_face(t, d_far, p["height"])
    close = rig.smoothstep((t - 0.5) / 1.3) - rig.smoothstep((t - 4.3) / 1.2) * 0.7
    _move(a, 0.3 * close)
    _move(b, 0.3 * close)
    # The partner wraps after the actor and lets go first, so its arms pass under the actor's.
    for me, other, z, lag, elbow_up in ((a, b, 0.42, 0.0, 0.3), (b, a, 0.0, 0.5, -0.8)):
        lift = env(t, 0.2 + lag, 1.0 + lag, 3.8 - lag, 4.6 - lag)
        wrap = rig.smoothstep((t - 0.7 - lag) / 1.1) - rig.smoothstep((t - 3.6 + lag) / 0.8)
        for s in ("right", "left"):
            side = -SIGN[s]  # my right hand goes round the partner's left side (its +y)
            ang = np.radians(75 + 70 * wrap)
            rad = 0.3 - 0.1 * wrap
            local = np.stack([rad * np.cos(ang), side * rad * np.sin(ang), np.full_like(t, z)], -1)
            me.reach(s, _torso_points(other, local), lift, pole=[-0.2, SIGN[s], elbow_up])
        me.spine[:, 0] = 0.12 * lift
        me.pitch = 0.08 * lift
        me.neck[:, 2] = 0.45 * wrap
        me.foot_offset = {"right": np.array([-0.08, -0.11]), "left": np.array([-0.08, 0.11])}  # lean in
    look_at_each_other(a, b)
    return a, b


def _torso_points(perf: Performer, local: np.ndarray) -> np.ndarray:
    """Per-frame points (T, 3) given in a performer's torso frame, in the world."""
    _, _, tp, tr = perf.frames()
    return tp + np.einsum("tab,tb->ta", tr, local)


def _pose_arm(perf: Performer, side: str, pose: np.ndarray, weight: np.ndarray) -> None:
    """Blend an arm towards joint angles `pose` (T, 4) = shoulder (y, x, z), elbow, in joint space
    (used for raised-arm gestures, where IK would pass through the shoulder's singular pose)."""
    perf.arm[side] = perf.arm[side] + weight[:, None] * (pose - perf.arm[side])


def wave(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    h = p["hand"]
    f = 1.6 + 0.8 * p["amp"] - 0.8
    for perf, delay in ((a, 0.0), (b, p["delay"] * 1.5)):
        w = env(t, 0.3 + delay, 1.0 + delay, 3.2 + delay, 3.9 + delay)
        swing = 0.35 * p["amp"] * np.sin(2 * np.pi * f * (t - delay))
        side = SIGN[h]
        pose = np.stack([np.full_like(t, -2.3), np.full_like(t, 0.35 * side), -side * (0.3 + swing), np.full_like(t, 0.8)], -1)
        _pose_arm(perf, h, pose, w)
    look_at_each_other(a, b)
    return a, b


def bow(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    for perf, delay in ((a, 0.0), (b, p["delay"])):
        w = env(t, 0.4 + delay, 1.4 + delay, 2.2 + delay, 3.3 + delay)
        perf.pitch = (0.2 + 0.12 * p["amp"]) * w
        perf.spine[:, 0] = (0.3 + 0.2 * p["amp"]) * w
        perf.neck[:, 0] = 0.25 * w
        _move(perf, -0.05 * w)
        lean = perf.pitch + perf.spine[:, 0]
        for s in ("right", "left"):
            perf.arm[s][:, 0] = 0.05 - 0.8 * lean
    return a, b


def push(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    back = (0.3 + 0.25 * p["amp"]) * rig.smoothstep((t - 1.0) / 1.1)
    _move(a, 0.2 * rig.smoothstep((t - 0.3) / 1.0))
    _move(b, -back)
    b.spine[:, 0] = -0.2 * env(t, 1.0, 1.3, 1.6, 2.4)
    for s in ("right", "left"):
        b.arm[s][:, 0] = 0.05 - 0.5 * env(t, 1.0, 1.3, 1.7, 2.6)
    w = env(t, 0.4, 1.0, 1.3, 2.0)
    for s in ("right", "left"):
        a.reach(s, b.torso_point([0.15, -SIGN[s] * 0.09, 0.2]), w)  # b's chest, a's hand side
    a.spine[:, 0] = 0.2 * w
    look_at_each_other(a, b)
    return a, b


def punch(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    h = p["hand"]
    hit = env(t, 1.3, 1.55, 2.0, 3.0)
    b.spine[:, 0] = (0.3 + 0.15 * p["amp"]) * hit
    b.pitch = 0.1 * hit
    _move(b, -0.18 * rig.smoothstep((t - 1.3) / 0.6))
    for s in ("right", "left"):
        b.reach(s, [0.17, SIGN[s] * 0.07, 0.04], env(t, 1.35, 1.7, 2.4, 3.2), frame="torso")
    _guard(a, env(t, 0.2, 0.8, 3.0, 3.6))
    strike = env(t, 1.0, 1.28, 1.38, 1.85)
    a.reach(h, b.torso_point([0.13, 0.0, 0.04]), strike)
    a.spine[:, 2] = -SIGN[h] * 0.3 * strike  # turn the shoulder into the punch
    look_at_each_other(a, b)
    return a, b


def kick(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    h = p["hand"]  # the kicking leg
    stance = OTHER[h]
    _guard(a, env(t, 0.2, 0.7, 2.6, 3.2))
    shift = env(t, 0.3, 0.9, 2.0, 2.6)
    a.xy[:, 1] += SIGN[stance] * 0.08 * shift
    a.spine[:, 0] = -0.15 * shift
    lift = env(t, 0.9, 1.35, 1.55, 2.1)
    reach = min(p["distance"] - 0.32, 0.7)
    target = np.stack([a.xy[:, 0] + reach, np.full_like(t, SIGN[h] * 0.1), np.full_like(t, 0.42 + 0.1 * p["amp"])], -1)
    a.foot_override[h] = (target, lift)
    _move(b, -0.15 * rig.smoothstep((t - 1.35) / 0.6))
    for s in ("right", "left"):
        b.reach(s, [0.22, SIGN[s] * 0.1, -0.04], env(t, 1.0, 1.4, 2.2, 2.9), frame="torso")
    look_at_each_other(a, b)
    return a, b


def _orbit(t, d, omega, t0: float = 0.5):
    """Angle of the actor around the pair's midpoint; the pair turns from t0 on."""
    ramp = np.clip((t - t0) / 1.0, 0, 1)
    return omega * np.cumsum(ramp) * (t[1] - t[0])


def _place_on_orbit(a: Performer, b: Performer, d: float, theta) -> None:
    a.xy = np.stack([-np.cos(theta), -np.sin(theta)], -1) * d / 2
    b.xy = -a.xy
    a.yaw, b.yaw = theta.copy(), theta + np.pi


def dance(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    theta = _orbit(t, p["distance"], p["direction"] * (0.5 + 0.5 * p["amp"]))
    _place_on_orbit(a, b, p["distance"], theta)
    sway = 0.05 * np.sin(2 * np.pi * 0.5 * t)
    w = env(t, 0.0, 0.6, t[-1] - 0.8, t[-1])
    for k, hold_y in enumerate((-0.22, 0.22)):  # a's right with b's left, a's left with b's right
        local = np.stack([np.zeros_like(t), np.full_like(t, hold_y) + sway, np.full_like(t, 0.95)], -1)
        hold = np.einsum("tab,tb->ta", rig.rot_z(theta), local)
        along = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(t)], -1) * 0.035
        a.reach("right" if k == 0 else "left", hold - along, w)
        b.reach("left" if k == 0 else "right", hold + along, w)
    for perf in (a, b):
        perf.spine[:, 1] = 0.08 * np.sin(2 * np.pi * 0.5 * t)
    look_at_each_other(a, b)
    return a, b


# version -> (start gap over the final distance, its growth with amp, mean walking speed m/s,
# seconds per swing, double support s, sideways sway). Version 1 walked 1-1.75 m per agent at
# 0.9 m/s (1.35 at the peak) in 0.38 s swings with no double support and no sway: 158 steps a
# minute with both feet never planted together, which no tracker learnt in 10M steps (0 % of
# the clips). Version 2 walks 0.5-0.9 m at 0.45 m/s in 0.45 s swings, both feet planted for
# 0.15 s between them, the pelvis swaying 0.8 of the way over the stance foot; no tracker
# learnt it either. No support can balance that pelvis path: as an inverted pendulum it needs
# its centre of pressure 0.4 m out to the side (the sway, +-8 cm at up to 0.58 m/s) and
# 0.1-0.15 m behind the rear heel (it sets off at once). Version 3 walks the same steps with
# the pelvis path of a pendulum balanced over them (`balance="lipm"`): +-3-4 cm of sway, up to
# 0.6-0.7 m/s, the centre of pressure never off the planted ankles.
_APPROACH_GAIT = {1: (2.0, 1.5, 0.9, 0.38, 0.0, 0.0), 2: (1.0, 0.8, 0.45, 0.45, 0.15, 0.8), 3: (1.0, 0.8, 0.45, 0.45, 0.15, 1.0)}


def approach(t, p):
    gap, gap_amp, speed, step_time, double_support, sway = _APPROACH_GAIT[p["version"]]
    d_far = p["distance"] + gap + gap_amp * p["amp"]
    a, b = face_to_face(t, d_far, p["height"] - 0.02)
    dist = (d_far - p["distance"]) / 2
    for perf, delay in ((a, 0.0), (b, p["delay"])):
        walk_time = dist / speed
        s = rig.smoothstep((t - 0.3 - delay) / walk_time)
        _move(perf, dist * s)
        phase = 2 * np.pi * dist * s / 1.1
        for side in ("right", "left"):
            perf.arm[side][:, 0] += 0.3 * SIGN[side] * np.sin(phase)
        perf.step_time, perf.double_support, perf.sway = step_time, double_support, sway
        perf.balance = "lipm" if p["version"] >= 3 else "share"
    look_at_each_other(a, b)
    return a, b


def clap(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    period = 1.2
    cyc = (t - 0.6) / period
    active = env(t, 0.3, 0.6, t[-1] - 0.9, t[-1] - 0.3)
    frac = np.mod(cyc, 1.0)
    own = np.where(cyc >= 0, np.exp(-((frac - 0.25) / 0.09) ** 2), 0.0)
    partner = np.where(cyc >= 0, np.exp(-((frac - 0.75) / 0.09) ** 2), 0.0)
    for me, dx in ((a, -0.035), (b, 0.035)):
        for s in ("right", "left"):
            ready = np.array([0.22, SIGN[s] * 0.16, 0.2])
            together = np.array([0.3, SIGN[s] * 0.04, 0.2])
            me.reach(s, ready + own[:, None] * (together - ready), active, frame="torso")
        # a's right meets b's left on one side of the pair (world -y), and the other way round.
        hold = {"right": -0.15, "left": 0.15} if me is a else {"left": -0.15, "right": 0.15}
        for s, y in hold.items():
            me.reach(s, [dx, y, 1.15], partner * active)
    look_at_each_other(a, b)
    return a, b


def point(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    h = p["hand"]
    shoulder = a.shoulder_point(h)
    aim = b.torso_point(FACE) - shoulder
    target = shoulder + 0.6 * aim / np.linalg.norm(aim, axis=-1, keepdims=True)
    a.reach(h, target, env(t, 0.5, 1.1, 2.8, 3.4))
    w = env(t, 1.0 + p["delay"], 1.6 + p["delay"], 3.0, 3.6)
    for s in ("right", "left"):
        b.reach(s, [0.15, SIGN[s] * 0.26, 0.45], w, frame="torso")
    _move(b, -0.1 * rig.smoothstep((t - 1.0) / 0.8))
    look_at_each_other(a, b)
    return a, b


def circle(t, p):
    a, b = face_to_face(t, p["distance"], p["height"] - 0.05)
    theta = _orbit(t, p["distance"], p["direction"] * (0.35 + 0.35 * p["amp"]), t0=0.3)
    _place_on_orbit(a, b, p["distance"], theta)
    for perf in (a, b):
        _guard(perf, env(t, 0.0, 0.5, t[-1], t[-1] + 1))
        perf.foot_offset = {"right": np.array([-0.1, -0.13]), "left": np.array([0.1, 0.13])}
        perf.height += 0.015 * np.sin(2 * np.pi * 1.2 * t)
        perf.spine[:, 0] = 0.12
        perf.step_time = 0.35
    look_at_each_other(a, b)
    return a, b


def pat_shoulder(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    h = p["hand"]
    pat = 0.035 * np.maximum(np.sin(2 * np.pi * 2.4 * t), 0) * env(t, 1.2, 1.3, 2.6, 2.7)
    target = b.torso_point([0.02, -SIGN[h] * 0.17, 0.36]) + np.stack([0 * t, 0 * t, pat], -1)
    a.reach(h, target, env(t, 0.4, 1.2, 2.8, 3.5))
    look_at_each_other(a, b)
    b.look_at = a.torso_point(FACE) * 0.5 + b.torso_point([0.0, -SIGN[h] * 0.3, 0.3]) * 0.5
    return a, b


def hand_over(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    h = p["hand"]
    meet = np.array([0.0, 0.05 * SIGN[h], 1.0])
    a.reach(h, meet + [-0.04, 0, 0], env(t, 0.4, 1.2, 2.5, 3.2))
    take = env(t, 1.0 + p["delay"], 1.8 + p["delay"], 2.4 + p["delay"], 2.6 + p["delay"])
    keep = rig.smoothstep((t - 2.4 - p["delay"]) / 1.0)
    chest = b.torso_point([0.25, SIGN[OTHER[h]] * 0.05, 0.12])
    target = (meet + [0.04, 0, 0]) * (1 - keep[:, None]) + chest * keep[:, None]
    b.reach(OTHER[h], target, np.maximum(take, keep * env(t, 2.0, 2.4, t[-1] - 0.9, t[-1] - 0.2)))
    look_at_each_other(a, b)
    a.look_at = a.look_at * 0.5 + meet * 0.5
    return a, b


def fist_bump(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    h = p["hand"]
    for perf, dx, delay in ((a, -0.045, 0.0), (b, 0.045, p["delay"] * 0.3)):
        w = env(t, 0.5 + delay, 1.15, 1.35, 1.95)
        perf.reach(h, [dx, 0.0, 1.05 + 0.03 * p["amp"]], w)
    look_at_each_other(a, b)
    return a, b


def celebrate(t, p):
    a, b = face_to_face(t, p["distance"], p["height"])
    for perf, delay in ((a, 0.0), (b, p["delay"])):
        w = env(t, 0.4 + delay, 1.0 + delay, 3.2, 3.8)
        for s in ("right", "left"):
            wiggle = 0.25 * p["amp"] * np.sin(2 * np.pi * 1.5 * t + (0 if s == "right" else np.pi))
            pose = np.stack([np.full_like(t, -2.75) + wiggle, np.full_like(t, 0.35 * SIGN[s]), np.zeros_like(t), np.full_like(t, 0.35)], -1)
            _pose_arm(perf, s, pose, w)
        perf.spine[:, 0] = -0.08 * w
    look_at_each_other(a, b)
    return a, b


# name -> (choreography, nominal duration s, distance range m)
KINDS: dict[str, tuple[Callable, float, tuple[float, float]]] = {
    "handshake": (handshake, 4.5, (0.75, 0.95)),
    "hug": (hug, 6.0, (0.3, 0.36)),
    "high_five": (high_five, 3.0, (0.8, 1.0)),
    "wave": (wave, 5.0, (1.8, 3.0)),
    "bow": (bow, 4.5, (1.2, 1.8)),
    "push": (push, 4.0, (0.6, 0.72)),
    "punch": (punch, 4.0, (0.62, 0.72)),
    "kick": (kick, 3.5, (0.9, 1.05)),
    "dance": (dance, 7.0, (0.8, 0.95)),
    "approach": (approach, 6.5, (0.9, 1.2)),
    "clap": (clap, 5.0, (0.7, 0.85)),
    "point": (point, 4.0, (1.5, 2.5)),
    "circle": (circle, 6.0, (1.0, 1.4)),
    "pat_shoulder": (pat_shoulder, 4.0, (0.45, 0.55)),
    "hand_over": (hand_over, 4.5, (0.7, 0.9)),
    "fist_bump": (fist_bump, 3.0, (0.75, 0.9)),
    "celebrate": (celebrate, 4.5, (1.0, 1.6)),
}


def sample_params(kind: str, rng: np.random.Generator) -> dict:
    """Parameters that vary every clip of a kind: the same text never means one fixed motion."""
    if kind not in KINDS:
        raise KeyError(f"unknown interaction kind {kind!r}; known kinds: {', '.join(KINDS)}")
    lo, hi = KINDS[kind][2]
    return {
        "distance": float(rng.uniform(lo, hi)),
        "speed": float(rng.uniform(0.8, 1.25)),
        "hand": "right" if rng.random() < 0.7 else "left",
        "amp": float(rng.uniform(0.6, 1.4)),
        "delay": float(rng.uniform(0.1, 0.6)),
        "actor": int(rng.integers(2)),
        "direction": float(rng.choice([-1.0, 1.0])),
        "height": float(rng.uniform(0.9, 0.925)),
        "yaw": float(rng.uniform(-np.pi, np.pi)),
    }


def pick_texts(kind: str, hand: str, rng: np.random.Generator, n: int = 3) -> list[str]:
    pool = TRAIN[kind]
    idx = rng.choice(len(pool), size=min(n, len(pool)), replace=False)
    return [fill(pool[i], hand) for i in sorted(idx)]


def check_version(version: int) -> None:
    """Refuse a generator version that does not exist, naming those that do."""
    if version not in VERSIONS:
        raise ValueError(f"unknown motion generator version {version}; known: {', '.join(map(str, VERSIONS))}")


def generate(kind: str, params: dict, clip_id: str, texts: list[str], version: int = GENERATOR_VERSION) -> tuple[MotionClip, dict]:
    """Solve one clip as generator `version` authors it. Returns the clip and its diagnostics."""
    check_version(version)
    fn, duration, _ = KINDS[kind]
    speed = params["speed"]
    n = int(round(duration / speed * FPS)) + 1
    t_nominal = np.arange(n) / FPS * speed
    perfs = fn(t_nominal, dict(params, version=version))
    for perf in perfs:
        perf.playback = speed
    solved = [perf.solve() for perf in perfs]
    if params["actor"] == 1:
        solved = solved[::-1]
    root_pos = np.stack([s["root_pos"] for s in solved], 1)
    root_quat = np.stack([s["root_quat"] for s in solved], 1)
    dof = np.stack([s["dof"] for s in solved], 1)
    # Turn the whole pair about the vertical axis through the origin.
    yaw = params["yaw"]
    rz = rig.rot_z(np.array(yaw))
    root_pos = root_pos @ rz.T
    qz = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    root_quat = R.quat_mul(torch.from_numpy(qz).expand(root_quat.shape), torch.from_numpy(root_quat)).numpy()
    clip = MotionClip(clip_id, kind, texts, root_pos, root_quat, dof, float(FPS), dict(params, kind=kind))
    diag = {
        "planted": np.stack([s["planted"] for s in solved], 1),
        "reach_error_m": float(max(s["reach_error"].max() for s in solved)),
    }
    return clip, diag
