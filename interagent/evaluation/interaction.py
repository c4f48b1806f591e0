"""Interaction tests: did the pair act out an interaction of the prompt's kind?

One small pure function per kind of the motion library reads the world body-origin positions
of both agents, `pos` of shape (T, 2, 15, 3) (frames at 30 Hz, the bodies of
`constants.BODY_NAMES`, metres, z up), and says whether the interaction happened. Tests are
symmetric in the agents (either may be the one who acts, as in the library) and in the hands
(clips use the right hand or the left). They ask for what a viewer would call the
interaction, not for the library's exact choreography: the right hands meet for a handshake,
a hand goes above the head for a wave, the gap closes for an approach, and so on (each
docstring says its rule and thresholds). Falls are not their business: "acted out and
standing" (`acted_out_and_standing`) combines a test with the fall rule.

The thresholds were set on the library's val clips and checked on three sets
(`interagent eval interactions`): the test clips, the tracker's rollouts of them, and a
pair standing still at the kind's start gap (which must fail every test).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from interagent.sim import constants as C

FPS = C.CONTROL_HZ
B = C.BODY_INDEX
PELVIS, TORSO, HEAD = B["pelvis"], B["torso"], B["head"]
HANDS = (B["right_hand"], B["left_hand"])
FEET = (B["right_foot"], B["left_foot"])
SHOULDERS = (B["right_upper_arm"], B["left_upper_arm"])
MEET_M = 0.22
"""Two hands meet when their body origins (the wrists) are this close: the hand spheres
(radius 0.04 m, 0.03 m past the wrist) then touch or nearly; simulated hands that grip stay
0.16-0.18 m apart, kinematic clips reach 0.12-0.14 m."""
HAND_UP_M = 0.15
"""A hand counts as raised over the head this far above the head body's origin (the neck joint)."""

# ---- helpers over (T, 2, 15, 3) ----------------------------------------------------------------


def _dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a - b, axis=-1)


def _hdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance on the floor plane."""
    return np.linalg.norm(a[..., :2] - b[..., :2], axis=-1)


def _longest_run(mask: np.ndarray) -> int:
    """Length in frames of the longest run of True in a 1-D mask."""
    best = run = 0
    for m in np.asarray(mask, dtype=bool):
        run = run + 1 if m else 0
        best = max(best, run)
    return best


def _held(mask: np.ndarray, seconds: float) -> bool:
    """True when `mask` (T,) holds for at least `seconds` without a break."""
    return _longest_run(mask) >= max(1, int(round(seconds * FPS)))


def _hand_pairs(pos: np.ndarray) -> np.ndarray:
    """(T, 2, 2) distances between agent 0's hand i and agent 1's hand j."""
    h0, h1 = pos[:, 0, HANDS], pos[:, 1, HANDS]  # (T, 2, 3)
    return _dist(h0[:, :, None], h1[:, None, :])


def _hands_meet(pos: np.ndarray, within: float, low: float, high: float, seconds: float) -> bool:
    """Some hand of one agent within `within` m of some hand of the other, both hands between
    heights `low` and `high` m, for `seconds` without a break."""
    d = _hand_pairs(pos)
    z0, z1 = pos[:, 0, HANDS, 2], pos[:, 1, HANDS, 2]  # (T, 2)
    height_ok = ((z0[:, :, None] > low) & (z0[:, :, None] < high) & (z1[:, None, :] > low) & (z1[:, None, :] < high))
    ok = (d < within) & height_ok
    return any(_held(ok[:, i, j], seconds) for i in range(2) for j in range(2))


def _gap(pos: np.ndarray) -> np.ndarray:
    """(T,) pelvis-to-pelvis distance on the floor plane."""
    return _hdist(pos[:, 0, PELVIS], pos[:, 1, PELVIS])


def _above_head(pos: np.ndarray, margin: float) -> np.ndarray:
    """(T, 2, 2) whether each agent's right and left hand is `margin` m above its own head."""
    return pos[:, :, HANDS, 2] > pos[:, :, HEAD, 2][..., None] + margin


def _reaches(pos: np.ndarray, actor: int, target_body: int, within: float) -> np.ndarray:
    """(T,) distance-test mask: some hand of `actor` within `within` m of the partner's body."""
    other = 1 - actor
    d = _dist(pos[:, actor, HANDS], pos[:, other, target_body][:, None])  # (T, 2)
    return (d < within).any(-1)


def _max_orbit(pos: np.ndarray) -> float:
    v = pos[:, 1, PELVIS, :2] - pos[:, 0, PELVIS, :2]
    ang = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
    return float(np.ptp(ang)) if len(ang) else 0.0


def _tilt(pos: np.ndarray) -> np.ndarray:
    """(T, 2) angle (rad) of the pelvis-to-head line from the vertical, less its first-frame value."""
    v = pos[:, :, HEAD] - pos[:, :, PELVIS]
    tilt = np.arctan2(np.linalg.norm(v[..., :2], axis=-1), v[..., 2])
    return tilt - tilt[:1]


# ---- the tests, one per kind -------------------------------------------------------------------


def handshake(pos: np.ndarray) -> bool:
    """A hand of each agent within 0.22 m of the other's (MEET_M), at 0.75-1.3 m (in front of
    the waist or chest), held for 0.5 s."""
    return _hands_meet(pos, MEET_M, 0.75, 1.3, 0.5)


def high_five(pos: np.ndarray) -> bool:
    """A hand of each agent within 0.27 m of the other's, both above 1.35 m (raised over the
    shoulders), for 0.1 s: a slap in passing, looser than a held hand."""
    return _hands_meet(pos, 0.27, 1.35, 3.0, 0.1)


def hug(pos: np.ndarray) -> bool:
    """The torsos within 0.45 m of each other on the floor plane and both hands of one agent
    within 0.3 m of the partner's torso, held for 0.5 s."""
    close = _hdist(pos[:, 0, TORSO], pos[:, 1, TORSO]) < 0.45
    arms = []
    for a in (0, 1):
        d = _dist(pos[:, a, HANDS], pos[:, 1 - a, TORSO][:, None])  # (T, 2)
        arms.append((d < 0.3).all(-1))
    return _held(close & (arms[0] | arms[1]), 0.5)


def wave(pos: np.ndarray) -> bool:
    """A hand of one agent 0.15 m or more above its head body's origin (the neck joint; the
    top of the head is 0.21 m up) for 0.5 s."""
    up = _above_head(pos, HAND_UP_M).any(-1)  # (T, 2)
    return any(_held(up[:, a], 0.5) for a in (0, 1))


def bow(pos: np.ndarray) -> bool:
    """The pelvis-to-head line of one agent tilts 0.4 rad (23 degrees) further from the vertical
    than at the start (the upper body bends), while the pelvis stays above 0.7 m (a bow, not
    a crouch or a fall), for 0.3 s."""
    ok = (_tilt(pos) > 0.4) & (pos[:, :, PELVIS, 2] > 0.7)
    return any(_held(ok[:, a], 0.3) for a in (0, 1))


def push(pos: np.ndarray) -> bool:
    """Both hands of one agent within 0.3 m of the partner's torso at once, and the partner's
    pelvis moves 0.15 m away from the pusher's start over the episode."""
    for a in (0, 1):
        d = _dist(pos[:, a, HANDS], pos[:, 1 - a, TORSO][:, None])  # (T, 2)
        touch = (d < 0.3).all(-1)
        if not touch.any():
            continue
        away = _hdist(pos[:, 1 - a, PELVIS], pos[:1, a, PELVIS]) - _hdist(pos[0, 1 - a, PELVIS], pos[0, a, PELVIS])
        if away.max() > 0.15:
            return True
    return False


def punch(pos: np.ndarray) -> bool:
    """A hand of one agent within 0.3 m of the partner's torso while it is in front of the
    attacker (further from the attacker's pelvis than 0.35 m), with the hand moving towards the
    partner at 1.2 m/s or faster in the 0.2 s before."""
    for a in (0, 1):
        for h in HANDS:
            d = _dist(pos[:, a, h], pos[:, 1 - a, TORSO])  # (T,)
            out = _hdist(pos[:, a, h], pos[:, a, PELVIS]) > 0.35
            hit = np.flatnonzero((d < 0.3) & out)
            if hit.size == 0:
                continue
            speed = -np.gradient(d) * FPS  # closing speed, m/s
            win = max(1, int(round(0.2 * FPS)))
            if any(speed[max(0, t - win) : t + 1].max() > 1.2 for t in hit):
                return True
    return False


def kick(pos: np.ndarray) -> bool:
    """A foot of one agent rises above 0.2 m (a step lifts it about 0.15 m) and, while up,
    comes 0.2 m closer to the partner's pelvis on the floor plane than it started."""
    for a in (0, 1):
        for f in FEET:
            up = pos[:, a, f, 2] > 0.2
            d = _hdist(pos[:, a, f], pos[:, 1 - a, PELVIS])
            if (up & (d < d[0] - 0.2)).any():
                return True
    return False


def dance(pos: np.ndarray) -> bool:
    """Each hand of one agent within 0.25 m of a hand of the other (two hand pairs held) for
    1.5 s in all, and the pair turns 45 degrees about its middle."""
    d = _hand_pairs(pos)
    both = ((d[:, 0, 1] < 0.25) & (d[:, 1, 0] < 0.25)) | ((d[:, 0, 0] < 0.25) & (d[:, 1, 1] < 0.25))
    return both.sum() >= 1.5 * FPS and _max_orbit(pos) > np.radians(45)


def approach(pos: np.ndarray) -> bool:
    """The gap between the pelvises closes by 0.7 m or more, to 1.5 m or less."""
    g = _gap(pos)
    return bool(g[-1] < 1.5 and g[0] - g.min() > 0.7)


def clap(pos: np.ndarray) -> bool:
    """A hand of each agent within 0.25 m of the other's, the hands at 0.5-1.45 m, at least
    twice, the meetings 0.5 s or more apart (a rhythm, not one touch)."""
    d = _hand_pairs(pos).min(axis=(1, 2))
    z = pos[:, :, HANDS, 2]
    meet = (d < 0.25) & (z.max(axis=(1, 2)) < 1.45) & (z.min(axis=(1, 2)) > 0.5)
    frames = np.flatnonzero(meet)
    if frames.size == 0:
        return False
    starts = frames[np.r_[True, np.diff(frames) > 1]]
    return bool(len(starts) >= 2 and starts[-1] - starts[0] >= 0.5 * FPS)


def point(pos: np.ndarray) -> bool:
    """A hand of one agent 0.45 m or more from its own shoulder, the shoulder-to-hand line
    within 25 degrees of the line to the partner's head, for 0.5 s."""
    for a in (0, 1):
        for s, h in zip(SHOULDERS, HANDS):
            arm = pos[:, a, h] - pos[:, a, s]
            aim = pos[:, 1 - a, HEAD] - pos[:, a, s]
            n = np.linalg.norm(arm, axis=-1)
            cos = (arm * aim).sum(-1) / np.maximum(n * np.linalg.norm(aim, axis=-1), 1e-9)
            if _held((n > 0.45) & (cos > np.cos(np.radians(25))), 0.5):
                return True
    return False


def circle(pos: np.ndarray) -> bool:
    """The line between the pelvises turns 60 degrees or more while the gap stays 0.6-2 m
    (the pair orbit each other)."""
    g = _gap(pos)
    return _max_orbit(pos) > np.radians(60) and bool((g > 0.6).all() and (g < 2.0).all())


def pat_shoulder(pos: np.ndarray) -> bool:
    """A hand of one agent within 0.15 m of one of the partner's shoulders, for 0.3 s."""
    for a in (0, 1):
        near = np.zeros(len(pos), dtype=bool)
        for s in SHOULDERS:
            near |= _reaches(pos, a, s, 0.15)
        if _held(near, 0.3):
            return True
    return False


def hand_over(pos: np.ndarray) -> bool:
    """A hand of each agent within 0.22 m of the other's at 0.75-1.3 m for 0.3 s (the object
    passes where the hands meet)."""
    return _hands_meet(pos, MEET_M, 0.75, 1.3, 0.3)


def fist_bump(pos: np.ndarray) -> bool:
    """A hand of each agent within 0.22 m of the other's at 0.8-1.35 m, for 0.1 s."""
    return _hands_meet(pos, MEET_M, 0.8, 1.35, 0.1)


def celebrate(pos: np.ndarray) -> bool:
    """Both hands of one agent raised as for a wave (0.15 m above the head body's origin) for 0.5 s."""
    up = _above_head(pos, HAND_UP_M).all(-1)  # (T, 2)
    return any(_held(up[:, a], 0.5) for a in (0, 1))


TESTS: dict[str, Callable[[np.ndarray], bool]] = {
    "handshake": handshake,
    "hug": hug,
    "high_five": high_five,
    "wave": wave,
    "bow": bow,
    "push": push,
    "punch": punch,
    "kick": kick,
    "dance": dance,
    "approach": approach,
    "clap": clap,
    "point": point,
    "circle": circle,
    "pat_shoulder": pat_shoulder,
    "hand_over": hand_over,
    "fist_bump": fist_bump,
    "celebrate": celebrate,
}


def acted_out(kind: str, pos: np.ndarray) -> bool:
    """Whether the pair's body positions (T, 2, 15, 3) pass the test of `kind`."""
    if kind not in TESTS:
        raise KeyError(f"no interaction test for kind {kind!r}; kinds: {', '.join(TESTS)}")
    p = np.asarray(pos, dtype=np.float64)
    if p.ndim != 4 or p.shape[1:] != (C.N_AGENTS, C.N_BODIES, 3):
        raise ValueError(f"body positions must have shape (T, 2, {C.N_BODIES}, 3), got {tuple(p.shape)}")
    if len(p) < 2 or not np.isfinite(p).all():
        return False
    return bool(TESTS[kind](p))


def acted_out_and_standing(kind: str, pos: np.ndarray, fell: bool) -> bool:
    """The headline figure of a closed-loop episode: the kind's test passes and nobody fell."""
    return (not fell) and acted_out(kind, pos)
