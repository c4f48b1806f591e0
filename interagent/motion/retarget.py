"""Fit the InterAgent humanoid to SMPL-22 joint positions (analytic, numpy, vectorised over frames).

Conventions
-----------
* Input: joint positions (T, N, 22, 3) or (T, 22, 3), metres, **Z up**, in SMPL-22 order (`SMPL_JOINTS`).
  (`interhuman.yup_to_zup` turns InterHuman's Y-up data into this frame.) Our humanoid faces +x, its
  left is +y; every 3-DoF joint is R = R_y(a) R_x(b) R_z(c) with the limb along -z of its body.
* Scale: one factor per clip, `s = sum(our bone lengths) / mean over persons of sum(median SMPL bone
  lengths)` over thighs, shins, upper arms and forearms. Joint angles come from bone
  *directions* only, so `s` only scales the root trajectory (both persons alike, keeping their
  relative geometry) and the SMPL skeleton against which the fitting error is measured.
* Root: position = s * SMPL pelvis; orientation from the pelvis triad: lateral axis from the right to
  the left hip, up from pelvis to spine1 (made orthogonal), forward = lateral x up, then corrected
  for the 13.8 degree backward lean of pelvis->spine1 in the SMPL rest pose.
* Root height (per clip, per person): after fitting, the whole clip is shifted vertically so that the
  lowest point of the lower foot (box sole) lies on z = 0 *on average over contact frames*: frames
  whose lowest sole is within `CONTACT_BAND` of the clip's 5th percentile. Jumps are kept.
  `floor="frame"` instead puts the lowest sole on z = 0 in every frame.
* Chain, each angle fitted to the pose of its already-fitted (clipped) parent:
  abdomen (3) from the direction from our torso pivot to the SMPL neck plus the shoulder line;
  neck (y, x; twist 0) from neck->head; shoulders (3) from the upper-arm direction, with the twist
  given by the forearm plane; elbows from the elbow angle; hips (3) from the thigh direction, the
  twist from the knee plane; knees from the knee angle; ankles (y, z; roll 0) from ankle->toe.
  With a (nearly) straight elbow or knee the plane is undefined (and SMPL's rest pose already bends
  them ~9 degrees, partly sideways): below `ARM_BEND` / `LEG_BEND` the twist is blended towards a
  reference, zero twist for arms, the toe direction less the rest toe-out for legs. The twist is
  measured on each of the two Euler branches of the swing, so "zero twist" means hinge z = 0 on the
  branch that is kept. Head and toe directions are corrected by their SMPL rest-pose angles (38
  degrees forward, 23 down). Rotation maths (rotations, Euler angles, quaternions) is `rig`'s.
* Limits and branches: every angle is clipped to the joint range of the compiled MuJoCo model
  (`jnt_range`). Every 3-DoF joint has two Euler triples per pose, (a, b, c) and (a + pi, pi - b,
  c + pi); they swap roles where the limb passes b = +-90 degrees (e.g. an arm raised sideways over
  the horizontal). Per person, over the clip's frames, `rig.pick_within` keeps the choice continuous
  in time: the first frame takes the least-violating triple, later frames the one nearest the previous
  frame's angles, limit violations costing `VIOLATION_COST` per radian (a branch switch is taken
  rather than clipping by more than about `BRANCH_CLIP`). At b = +-90 exactly, where only a -+ c is
  defined, a is kept from the frame before.
* Error: MuJoCo forward kinematics of the result vs the scaled, floor-shifted SMPL joints at the
  correspondences `BODY_TO_SMPL`, in mm (`RetargetResult.mpjpe_mm`, `.per_body_mm`).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from interagent.motion import rig
from interagent.motion.clip import MotionClip, MotionFormatError
from interagent.sim import constants as C

SMPL_JOINTS = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)  # fmt: skip
J = {name: i for i, name in enumerate(SMPL_JOINTS)}

# Our body origin <-> SMPL joint (our head body's origin is the neck pivot, our torso's sits at spine1).
BODY_TO_SMPL = {
    "pelvis": "pelvis", "torso": "spine1", "head": "neck",
    "right_upper_arm": "right_shoulder", "right_lower_arm": "right_elbow", "right_hand": "right_wrist",
    "left_upper_arm": "left_shoulder", "left_lower_arm": "left_elbow", "left_hand": "left_wrist",
    "right_thigh": "right_hip", "right_shin": "right_knee", "right_foot": "right_ankle",
    "left_thigh": "left_hip", "left_shin": "left_knee", "left_foot": "left_ankle",
}  # fmt: skip
SMPL_OF_BODY = np.array([J[BODY_TO_SMPL[b]] for b in C.BODY_NAMES])

# Bones for the scale factor: (SMPL joint, SMPL joint) ~ (our body, our body).
# (Limbs only: pelvis-neck is no rigid bone, it changes with spine flexion in SMPL and in our model.)
SCALE_BONES = tuple(
    (f"{s}_{a}", f"{s}_{b}")
    for s in ("left", "right")
    for a, b in (("hip", "knee"), ("knee", "ankle"), ("shoulder", "elbow"), ("elbow", "wrist"))
)

# Rest-pose angles of the SMPL neutral skeleton, in our body frames (rotations about y, radians).
SPINE1_PITCH = np.deg2rad(-13.8)  # pelvis->spine1 leans back
HEAD_PITCH = np.deg2rad(38.0)  # neck->head leans forward (head joint sits in front of the neck)
TOE_PITCH = np.deg2rad(23.0)  # ankle->toe ("foot" joint) points down
TOE_OUT = np.deg2rad(12.0)  # ... and outwards (left foot towards +y)
# SMPL's straight limbs are not straight: knees rest bent ~9 deg (partly sideways), elbows ~8 deg.
# So the bend plane sets the twist only past these bends (weight 0 -> 1), below it the reference does.
ARM_BEND = np.deg2rad((10.0, 25.0))
LEG_BEND = np.deg2rad((15.0, 35.0))
CONTACT_BAND = 0.03  # m, see module docstring
# Branch choice (`rig.pick_within`): switching Euler branch moves the three hinges by >= 2 pi in sum; that
# jump is taken rather than clipping a joint by more than about BRANCH_CLIP (rig's own weight, 3, would
# clip by up to ~2 rad: fine for tracking its own smooth IK, too lossy for fitting recorded poses).
BRANCH_CLIP = np.deg2rad(12.0)
VIOLATION_COST = 2 * np.pi / BRANCH_CLIP


# ----------------------------------------------------------- geometry (rotation maths: motion.rig)
def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1)


def frame_zy(z: np.ndarray, y_ref: np.ndarray) -> np.ndarray:
    """Rotation whose z column is along `z` and whose y column is `y_ref` made orthogonal to it."""
    z = rig._unit(z)
    y = rig._unit(y_ref - _dot(y_ref, z)[..., None] * z)
    return np.stack([np.cross(y, z), y, z], -1)


def _continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternion signs along axis 0 so that consecutive frames have a non-negative dot product."""
    flips = np.ones(q.shape[:-1])
    flips[1:] = np.where(_dot(q[1:], q[:-1]) < 0, -1.0, 1.0)
    return q * np.cumprod(flips, axis=0)[..., None]


# ----------------------------------------------------------------------------------------- results
@dataclass
class RetargetResult:
    """Retargeted motion for N persons over T frames, with the fitting error."""

    root_pos: np.ndarray  # (T, N, 3) metres, z up, floor-shifted
    root_quat: np.ndarray  # (T, N, 4) wxyz, sign-continuous over time
    dof: np.ndarray  # (T, N, 28) radians, C.DOF_NAMES order, inside the joint ranges
    scale: float  # our size / SMPL size (one per clip)
    height_offset: np.ndarray  # (N,) vertical shift added to s * SMPL (mean over frames for floor="frame")
    body_pos: np.ndarray  # (T, N, 15, 3) our body origins (MuJoCo FK of the result)
    target_pos: np.ndarray  # (T, N, 15, 3) the scaled, shifted SMPL joints they should match
    per_body_mm: dict  # body name -> mean position error, mm
    mpjpe_mm: float  # mean over frames, persons and bodies

    def to_clip(self, clip_id: str, texts: list[str], kind: str = "interhuman") -> MotionClip:
        if self.root_pos.shape[1] != C.N_AGENTS:
            raise MotionFormatError(f"clip {clip_id!r}: {self.root_pos.shape[1]} persons, expected {C.N_AGENTS}")
        params = {"scale": self.scale, "mpjpe_mm": self.mpjpe_mm, "height_offset": self.height_offset.tolist()}
        return MotionClip(clip_id, kind, list(texts), self.root_pos, self.root_quat, self.dof, params=params)


# -------------------------------------------------------------------------------------- retargeter
class Retargeter:
    """SMPL-22 positions -> humanoid root + 28 hinge angles. Holds one single-humanoid MuJoCo model."""

    def __init__(self, xml_path=C.HUMANOID_XML) -> None:
        self.model = mujoco.MjModel.from_xml_path(str(xml_path))
        self.data = mujoco.MjData(self.model)
        m = self.model
        joints = [m.joint(name) for name in C.DOF_NAMES]
        self.qadr = np.array([int(j.qposadr[0]) for j in joints])
        self.lo, self.hi = (np.array([float(m.jnt_range[j.id][k]) for j in joints]) for k in (0, 1))
        self.body_ids = np.array([m.body(name).id for name in C.BODY_NAMES])
        self.foot_geoms = np.array([m.geom(name).id for name in ("right_foot", "left_foot")])
        self.torso_offset = m.body("torso").pos.copy()  # torso pivot in the pelvis frame
        mujoco.mj_resetData(m, self.data)
        mujoco.mj_kinematics(m, self.data)
        rest = {name: self.data.xpos[m.body(name).id].copy() for name in C.BODY_NAMES}
        smpl_to_body = {v: k for k, v in BODY_TO_SMPL.items()}
        self.bone_length = sum(float(np.linalg.norm(rest[smpl_to_body[a]] - rest[smpl_to_body[b]]))
                               for a, b in SCALE_BONES)  # fmt: skip

    # -- public --------------------------------------------------------------------------------
    def scale_for(self, joints: np.ndarray) -> float:
        """Our bone length / SMPL bone length for joints (T, N, 22, 3): median over frames, mean over persons."""
        smpl = sum(np.median(np.linalg.norm(joints[:, :, J[a]] - joints[:, :, J[b]], axis=-1), axis=0)
                   for a, b in SCALE_BONES)  # fmt: skip
        return float(self.bone_length / np.mean(smpl))

    def retarget(self, joints: np.ndarray, floor: str = "clip", scale: float | None = None) -> RetargetResult:
        """Fit joints (T, N, 22, 3) or (T, 22, 3), metres, Z up. See the module docstring for the rules.
        floor: "clip" (one vertical shift per person) or "frame"; scale: overrides the per-clip factor."""
        P = np.asarray(joints, dtype=float)
        if P.ndim == 3:
            P = P[:, None]
        if P.ndim != 4 or P.shape[2:] != (22, 3) or P.shape[0] < 1:
            raise MotionFormatError(f"SMPL joints have shape {np.shape(joints)}, expected (T, N, 22, 3)")
        if not np.all(np.isfinite(P)):
            raise MotionFormatError("SMPL joints hold NaN or inf")
        if floor not in ("clip", "frame"):
            raise ValueError(f"floor must be 'clip' or 'frame', not {floor!r}")
        s = self.scale_for(P) if scale is None else float(scale)
        P = s * P
        T, N = P.shape[:2]
        out = {k: np.empty((T, N) + shape) for k, shape in
               (("root_pos", (3,)), ("root_quat", (4,)), ("dof", (C.N_DOF,)), ("body", (C.N_BODIES, 3)))}  # fmt: skip
        offsets = np.empty(N)
        target = P[:, :, SMPL_OF_BODY].copy()
        for n in range(N):
            R0, dof = self._fit(P[:, n])
            root, quat = P[:, n, 0].copy(), _continuous(rig.matrix_to_quat(R0))
            body, sole = self.forward(root, quat, dof)
            if floor == "clip":
                contact = sole <= np.percentile(sole, 5) + CONTACT_BAND
                dz = np.full(T, -sole[contact].mean())
            else:
                dz = -sole
            root[:, 2] += dz
            body[..., 2] += dz[:, None]
            target[:, n, :, 2] += dz[:, None]
            offsets[n] = dz.mean()
            out["root_pos"][:, n], out["root_quat"][:, n], out["dof"][:, n], out["body"][:, n] = root, quat, dof, body
        err = 1000.0 * np.linalg.norm(out["body"] - target, axis=-1)  # (T, N, 15)
        return RetargetResult(
            root_pos=out["root_pos"], root_quat=out["root_quat"], dof=out["dof"], scale=s, height_offset=offsets,
            body_pos=out["body"], target_pos=target, mpjpe_mm=float(err.mean()),
            per_body_mm={name: float(e) for name, e in zip(C.BODY_NAMES, err.mean(axis=(0, 1)))},
        )  # fmt: skip

    def forward(self, root_pos: np.ndarray, root_quat: np.ndarray, dof: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo kinematics per frame: body origins (T, 15, 3) and the lowest foot-sole height (T,)."""
        m, d = self.model, self.data
        T = len(root_pos)
        body, sole = np.empty((T, C.N_BODIES, 3)), np.empty(T)
        size = m.geom_size[self.foot_geoms]
        for t in range(T):
            d.qpos[:3], d.qpos[3:7], d.qpos[self.qadr] = root_pos[t], root_quat[t], dof[t]
            mujoco.mj_kinematics(m, d)
            body[t] = d.xpos[self.body_ids]
            zrow = d.geom_xmat[self.foot_geoms, 6:9]  # third row of each foot box's rotation
            sole[t] = np.min(d.geom_xpos[self.foot_geoms, 2] - np.sum(np.abs(zrow) * size, axis=1))
        return body, sole

    # -- fitting -------------------------------------------------------------------------------
    def _range(self, first: str, n: int = 3) -> tuple[slice, np.ndarray]:
        i = C.DOF_INDEX[first]
        return slice(i, i + n), np.stack([self.lo[i : i + n], self.hi[i : i + n]], -1)

    @staticmethod
    def _within(cands: np.ndarray, limits: np.ndarray) -> np.ndarray:
        """Candidate triples (K, T, 3) -> (T, 3): rig's time-continuous branch choice, clipped."""
        return np.clip(rig.pick_within(cands, limits, VIOLATION_COST), *limits.T)

    def _fit(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One person, P (T, 22, 3) already scaled: root rotation (T, 3, 3) and hinge angles (T, 28)."""
        T = len(P)
        dof = np.zeros((T, C.N_DOF))
        zero = np.zeros(T)
        R0 = frame_zy(P[:, J["spine1"]] - P[:, J["pelvis"]], P[:, J["left_hip"]] - P[:, J["right_hip"]])
        R0 = R0 @ rig.rot_y(-SPINE1_PITCH)
        # abdomen: aim our neck pivot at the SMPL neck, shoulder line as lateral axis
        pivot = P[:, J["pelvis"]] + R0 @ self.torso_offset
        Rt_goal = frame_zy(P[:, J["neck"]] - pivot, P[:, J["left_shoulder"]] - P[:, J["right_shoulder"]])
        sl, lim = self._range("abdomen_y")
        dof[:, sl] = np.clip(rig.decompose_yxz_within(_local(R0, Rt_goal), lim, VIOLATION_COST), *lim.T)
        Rt = R0 @ rig.euler_yxz(*dof[:, sl].T)
        # neck: R_y(a) R_x(b) (sin p, 0, cos p) = head direction, no twist
        d = rig._unit(_to_local(Rt, P[:, J["head"]] - P[:, J["neck"]]))
        b = np.arcsin(np.clip(-d[:, 1] / np.cos(HEAD_PITCH), -1, 1))
        a = np.arctan2(d[:, 0], d[:, 2]) - np.arctan2(np.sin(HEAD_PITCH), np.cos(b) * np.cos(HEAD_PITCH))
        sl, lim = self._range("neck_y")
        dof[:, sl] = self._within(rig.yxz_branches(np.stack([a, b, zero], -1)), lim)
        for side in ("right", "left"):
            # shoulder + elbow; the elbow bends the forearm towards +x of the upper arm
            sh, el, wr = (P[:, J[f"{side}_{k}"]] for k in ("shoulder", "elbow", "wrist"))
            u, f = _to_local(Rt, el - sh), _to_local(Rt, wr - el)
            sl, lim = self._range(f"{side}_shoulder_y")
            cands, bend = _swing_twist(u, f, +1.0, ARM_BEND)
            dof[:, sl] = self._within(cands, lim)
            i = C.DOF_INDEX[f"{side}_elbow"]
            dof[:, i] = np.clip(bend, self.lo[i], self.hi[i])
            # hip + knee (bends the shin towards -x); straight-leg twist from the toe direction
            hip, kn, an, toe = (P[:, J[f"{side}_{k}"]] for k in ("hip", "knee", "ankle", "foot"))
            u, f, d = (_to_local(R0, v) for v in (kn - hip, an - kn, toe - an))
            sl, lim = self._range(f"{side}_hip_y")
            toe_out = TOE_OUT if side == "left" else -TOE_OUT
            cands, bend = _swing_twist(u, f, -1.0, LEG_BEND, toe=d, toe_out=toe_out)
            dof[:, sl] = self._within(cands, lim)
            i = C.DOF_INDEX[f"{side}_knee"]
            dof[:, i] = np.clip(bend, self.lo[i], self.hi[i])
            Rs = R0 @ rig.euler_yxz(*dof[:, sl].T) @ rig.rot_y(dof[:, i])
            # ankle: R_y(a) R_z(c) (cos p, 0, -sin p) = toe direction, no roll
            d = rig._unit(_to_local(Rs, toe - an))
            c = np.arcsin(np.clip(d[:, 1] / np.cos(TOE_PITCH), -1, 1))
            a = np.arctan2(d[:, 0], d[:, 2]) - np.arctan2(np.cos(TOE_PITCH) * np.cos(c), -np.sin(TOE_PITCH))
            sl, lim = self._range(f"{side}_ankle_y")
            dof[:, sl] = self._within(rig.yxz_branches(np.stack([a, zero, c], -1)), lim)
        return R0, dof


def _to_local(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...ji,...j->...i", R, v)


def _local(R_parent: np.ndarray, R: np.ndarray) -> np.ndarray:
    return np.swapaxes(R_parent, -1, -2) @ R


GIMBAL = 1e-6  # below this horizontal extent of a unit bone direction, the swing's y angle is undefined


def _swing(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) with R_y(a) R_x(b) (0, 0, -1) along u (T, 3) (parent frame): the zero-twist Euler swing,
    b in [-pi/2, pi/2]. With u (nearly) along +-y (b = +-pi/2) a is undefined; it is kept from the
    last frame where it was defined (leading frames: the first such frame; none: 0), so that the
    branch choice and the twist stay continuous through the singular pose."""
    u = rig._unit(u)
    a = np.arctan2(-u[..., 0], -u[..., 2])
    defined = np.hypot(u[..., 0], u[..., 2]) >= GIMBAL
    if not defined.all():
        if defined.any():
            last = np.maximum.accumulate(np.where(defined, np.arange(len(a)), -1))
            a = a[np.where(last < 0, np.argmax(defined), last)]
        else:
            a = np.zeros_like(a)
    return a, np.arcsin(np.clip(u[..., 1], -1.0, 1.0))


def _swing_twist(u, f, sign, bend_window, toe=None, toe_out=0.0):
    """3-DoF limb joint from the bone direction u (T, 3) and the child bone f (parent frame).

    The swing has two Euler branches, (a, b) and (a + pi, pi - b), whose zero-twist frames differ by a
    half turn about the bone. In each, the twist c puts sign * f in the body's +x half of the x-z
    plane; for bends below bend_window (lo, hi) it blends to a reference: zero twist on that branch, or
    with `toe` (T, 3) given, the toe direction less `toe_out` (fading to zero when the toe runs along
    the bone). So a straight limb keeps its twist when its branch is kept across the singular pose
    (bone along +-y). Returns the candidate triples (2, T, 3), one per branch (unclipped, for
    `rig.pick_within`), and the bend angle between u and f (T,)."""
    a, b = _swing(u)
    zero = np.zeros_like(a)
    s_lo, s_hi = np.sin(bend_window)
    f_len = np.maximum(np.linalg.norm(f, axis=-1), 1e-12)
    cands = []
    for a_, b_ in ((a, b), (a + np.pi, np.pi - b)):
        frame = rig.euler_yxz(a_, b_, zero)
        ref = zero
        if toe is not None:
            dx, dy = _dot(toe, frame[..., 0]), _dot(toe, frame[..., 1])
            toe_perp = np.hypot(dx, dy) / np.maximum(np.linalg.norm(toe, axis=-1), 1e-12)
            w_toe = rig.smoothstep(toe_perp / 0.2 - 1.0)  # 0 if the toe runs along the bone (no twist information)
            ref = w_toe * (np.arctan2(dy, dx) - toe_out)
        fx, fy = sign * _dot(f, frame[..., 0]), sign * _dot(f, frame[..., 1])
        w = rig.smoothstep((np.hypot(fx, fy) / f_len - s_lo) / (s_hi - s_lo))
        cands.append(np.stack([a_, b_, ref + w * rig.wrap_angle(np.arctan2(fy, fx) - ref)], -1))
    bend = np.arccos(np.clip(_dot(rig._unit(u), rig._unit(f)), -1.0, 1.0))
    return np.stack(cands), bend
