"""How hard a shove the tracker survives while it holds the pair standing: `interagent track balance`.

The pair stands in the rest pose every clip starts from, the tracker following that pose held
(a clip that never moves), and both agents are shoved at once, each with the same speed along
the same direction of its own heading frame: *backward* (away from the partner), *forward*
(towards it) or *sideways* (to its left). An episode passes when nobody falls within the
seconds after the shove. Every closed loop that hands an agent to the tracker to catch it
(pushes in the studio, the push target of the act-out figures) needs this skill first.
"""

from __future__ import annotations

import numpy as np

from interagent.motion.clip import MotionClip
from interagent.rules import REST_GAP
from interagent.sim import constants as C

DIRECTIONS = {"backward": (-1.0, 0.0), "forward": (1.0, 0.0), "sideways": (0.0, 1.0)}
"""A shove's direction in each agent's heading frame (x: towards the partner, y: its left)."""
SPEEDS = (0.1, 0.2, 0.3, 0.45, 0.6, 0.9)


class StandingSource:
    """A clip source (`retrieval.TrackedClipController`) whose clip, whatever the prompt, is
    the rest pose `gap` m apart held for `seconds`."""

    name = "standing"

    def __init__(self, seconds: float = 10.0, gap: float = REST_GAP):
        from interagent.motion.rest_pose import rest_clip

        self.clip = rest_clip(gap, seconds)

    def clip_for(self, prompt: str, seed: int = 0) -> tuple[MotionClip, dict]:
        return self.clip, {"clip": "standing"}


def shove_velocities(direction: str, speed: float) -> list[np.ndarray]:
    """Both agents' world velocities (3,) for a shove of `speed` m/s along `direction` in each
    one's heading frame; agent 0 faces +x, agent 1 faces -x (the rest pair's layout)."""
    if direction not in DIRECTIONS:
        raise ValueError(f"unknown shove direction {direction!r}; directions: {', '.join(DIRECTIONS)}")
    fx, fy = DIRECTIONS[direction]
    return [np.array([fx * speed, fy * speed, 0.0]), np.array([-fx * speed, -fy * speed, 0.0])]


def balance_probe(tracker_file, speeds=SPEEDS, directions=tuple(DIRECTIONS), at_s: float = 1.0, after_s: float = 4.0) -> dict:
    """Per direction and speed whether the standing pair shoved at `at_s` stays up for `after_s`
    more seconds, and per direction the fastest shove survived with every slower one survived too."""
    from interagent.baselines.retrieval import TrackedClipController
    from interagent.batched_control import Job
    from interagent.tracking.policy import load_tracker

    tracker, env_cfg, meta = load_tracker(tracker_file)
    seconds = at_s + after_s
    controller = TrackedClipController(tracker, env_cfg, StandingSource(seconds + 1.0), {"step": meta.get("env_steps")})
    step = int(round(at_s * C.CONTROL_HZ))
    out = {"tracker": str(tracker_file), "at_s": at_s, "after_s": after_s, "directions": {}}
    for direction in directions:
        jobs = [Job("(standing)", pushes=[(step, a, v) for a, v in enumerate(shove_velocities(direction, s))]) for s in speeds]
        rows = []
        for s, r in zip(speeds, controller.run(jobs, seconds)):
            first = min((f for f in r["fell_at_step"] if f is not None), default=None)
            rows.append({"mps": float(s), "fell": bool(r["fell"] or r["unstable"]), "fell_at_s": None if first is None else round(first / C.CONTROL_HZ, 2)})
        survived = 0.0
        for r in sorted(rows, key=lambda r: r["mps"]):
            if r["fell"]:
                break
            survived = r["mps"]
        out["directions"][direction] = {"survived_mps": survived, "shoves": rows}
    return out
