"""Physical checks of a kinematic two-person clip in the MuJoCo world.

* inter-agent penetration: the deepest contact between the two bodies, per frame (metres);
* body-floor penetration of anything but the feet;
* foot skating: horizontal speed of a foot while the planner holds it planted;
* floating: height of the lowest sole corner (0 by construction, reported as a guard);
* static balance: how far the centre of mass falls outside the feet on the ground;
* joint speed: the largest hinge angular velocity.
"""

from __future__ import annotations

import mujoco
import numpy as np

from interagent.motion.clip import MotionClip
from interagent.motion.rig import sole_heights
from interagent.sim import constants as C
from interagent.sim.kinematics import forward
from interagent.sim.scene import World, build_world

PENETRATION_TOL = 0.015  # deeper inter-agent contact than this is a violation (hands may touch)


class ClipChecker:
    """Holds one MuJoCo world and checks clips against it."""

    def __init__(self, world: World | None = None):
        self.world = world or build_world()
        m = self.world.model
        self.geom_agent = np.full(m.ngeom, -1)
        for k, a in enumerate(self.world.agents):
            self.geom_agent[a.geom_ids] = k
        feet = {self.world.model.body(p + n).id for p in C.AGENT_PREFIXES for n in ("right_foot", "left_foot")}
        self.is_foot = np.array([m.geom_bodyid[g] in feet for g in range(m.ngeom)])

    def contacts(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per frame: deepest inter-agent penetration and deepest non-foot floor penetration (m, >= 0)."""
        m, d = self.world.model, self.world.data
        inter = np.zeros(len(qpos))
        floor = np.zeros(len(qpos))
        for f in range(len(qpos)):
            self.world.set_qpos(qpos[f])
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
            for c in d.contact[: d.ncon]:
                g1, g2 = c.geom
                a1, a2 = self.geom_agent[g1], self.geom_agent[g2]
                if a1 >= 0 and a2 >= 0 and a1 != a2:
                    inter[f] = max(inter[f], -c.dist)
                elif (a1 < 0 and not self.is_foot[g2]) or (a2 < 0 and not self.is_foot[g1]):
                    floor[f] = max(floor[f], -c.dist)
        return inter, floor

    def check(self, clip: MotionClip, planted: np.ndarray) -> dict:
        qpos = clip.qpos()
        inter, floor = self.contacts(qpos)
        bs = forward(qpos)
        feet_xy = bs.pos[:, :, [C.BODY_INDEX["right_foot"], C.BODY_INDEX["left_foot"]], :2].numpy()  # (T, 2, 2, 2)
        step = np.linalg.norm(np.diff(feet_xy, axis=0), axis=-1)  # (T-1, 2 agents, 2 feet)
        both = planted[1:] & planted[:-1]
        skate = float(step[both].mean() * 1000) if both.any() else 0.0
        soles = sole_heights(clip.root_pos, clip.root_quat, clip.dof)  # (T, 2, 2)
        joint_speed = np.abs(np.diff(clip.dof, axis=0)).max() * clip.fps
        return {
            "penetration_m": float(inter.max()),
            "penetration_frames": int((inter > PENETRATION_TOL).sum()),
            "floor_penetration_m": float(floor.max()),
            "skate_mm_per_frame": skate,
            "float_mm": float(np.abs(soles.min(-1)).max() * 1000),
            "com_outside_m": float(self.com_outside(qpos, soles).max()),
            "max_joint_speed": float(joint_speed),
        }

    def com_outside(self, qpos: np.ndarray, soles: np.ndarray) -> np.ndarray:
        """Distance (m) of each agent's centre of mass, on the floor plane, outside a support
        capsule: the segment between the centres of the feet that touch the floor, widened by
        half a foot (7 cm). (T, 2). A static criterion: walking legitimately leaves it."""
        m, d = self.world.model, self.world.data
        out = np.zeros(qpos.shape[:2])
        pelvis = [a.body_ids[0] for a in self.world.agents]
        feet = [[a.body_ids[C.BODY_INDEX["right_foot"]], a.body_ids[C.BODY_INDEX["left_foot"]]] for a in self.world.agents]
        for f in range(len(qpos)):
            self.world.set_qpos(qpos[f])
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            for k in range(2):
                com = d.subtree_com[pelvis[k], :2]
                centres = [d.xpos[b, :2] + d.xmat[b].reshape(3, 3)[:2, 0] * 0.045 for b in feet[k]]
                down = [c for c, h in zip(centres, soles[f, k]) if h < 0.01] or centres
                out[f, k] = max(_dist_to_segment(com, down[0], down[-1]) - 0.07, 0.0)
        return out


def _dist_to_segment(p, a, b) -> float:
    ab = b - a
    t = 0.0 if ab @ ab < 1e-12 else float(np.clip((p - a) @ ab / (ab @ ab), 0, 1))
    return float(np.linalg.norm(p - (a + t * ab)))
