"""InterHuman loader + SMPL-22 retargeter, on fixtures written in the InterHuman layout to tmp_path.

Main fixture: our own humanoid in random known poses (MuJoCo FK), turned into SMPL-like joints (our
body origins at the matching SMPL joints, spine1 / head / toe joints at SMPL's rest-pose offsets),
written Y-up in the 492-column layout, loaded and retargeted: the fit must give the poses back.
Second fixture: the SMPL neutral rest skeleton (other proportions) standing and walking.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from interagent.motion.clip import MotionClip, MotionFormatError
from interagent.motion.interhuman import InterHumanDataset, yup_to_zup, zup_to_yup
from interagent.motion.retarget import Retargeter
from interagent.motion.rig import decompose_yxz, euler_yxz, matrix_to_quat, quat_to_matrix, rot_x, rot_y, rot_z
from interagent.sim import constants as C

# SMPL neutral rest joints (Y up, +x left, +z forward), metres.
SMPL_REST_YUP = np.array([
    [-0.0018, -0.2233, 0.0282], [0.0677, -0.3147, 0.0214], [-0.0695, -0.3139, 0.0239], [-0.0043, -0.1144, 0.0015],
    [0.1020, -0.6899, 0.0169], [-0.1078, -0.6964, 0.0150], [0.0012, 0.0208, 0.0026], [0.0884, -1.0879, -0.0268],
    [-0.0920, -1.0948, -0.0273], [0.0026, 0.0737, 0.0280], [0.1148, -1.1437, 0.0925], [-0.1174, -1.1430, 0.0961],
    [-0.0002, 0.2876, -0.0148], [0.0815, 0.1955, -0.0060], [-0.0791, 0.1926, -0.0106], [0.0050, 0.3526, 0.0365],
    [0.1724, 0.2260, -0.0149], [-0.1752, 0.2251, -0.0197], [0.4321, 0.2132, -0.0424], [-0.4289, 0.2118, -0.0411],
    [0.6813, 0.2222, -0.0435], [-0.6842, 0.2196, -0.0467],
])  # fmt: skip
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
REST = yup_to_zup(SMPL_REST_YUP)
# SMPL rest offsets in our body frames (x forward, y left, z up), taken from the table above.
SPINE1_OFS = (REST[3] - REST[0]) * [1, 0, 1] * (0.12 / (REST[3, 2] - REST[0, 2]))  # at our torso height
HEAD_OFS = (REST[15] - REST[12]) * [1, 0, 1]
TOE_OFS = (REST[10] - REST[7] + REST[11] - REST[8]) / 2 * [1, 0, 1]  # ankle -> toe, mean foot, no toe-out

MODEL = mujoco.MjModel.from_xml_path(str(C.HUMANOID_XML))
LO, HI = MODEL.jnt_range[1:, 0].copy(), MODEL.jnt_range[1:, 1].copy()
BID = {name: MODEL.body(name).id for name in C.BODY_NAMES}


# ---------------------------------------------------------------------------------------- fixtures
def write_clip(root, clip_id, joints_zup, texts=("a", "b", "c"), n1=None, width=492, seed=0):
    """Write one clip in the InterHuman layout; joints_zup (T, 2, 22, 3). Other columns get noise."""
    rng = np.random.default_rng(seed)
    (root / "annots").mkdir(parents=True, exist_ok=True)
    (root / "annots" / f"{clip_id}.txt").write_text("\n".join(texts) + "\n")
    for p, person in enumerate(("person1", "person2")):
        T = len(joints_zup) if (p == 1 or n1 is None) else n1
        arr = rng.normal(size=(T, 492)).astype(np.float32)
        arr[:, :66] = zup_to_yup(joints_zup[:T, p]).reshape(T, 66)
        (root / "motions_processed" / person).mkdir(parents=True, exist_ok=True)
        np.save(root / "motions_processed" / person / f"{clip_id}.npy", arr[:, :width])


def humanoid_poses(rng, T):
    """Random poses of our humanoid: qpos (T, 35); clearly bent elbows/knees, no ankle roll, tilted root."""
    dof = rng.uniform(LO + 0.1 * (HI - LO), HI - 0.1 * (HI - LO), size=(T, C.N_DOF))
    for side in ("left", "right"):
        dof[:, C.DOF_INDEX[f"{side}_elbow"]] = rng.uniform(np.deg2rad(40), np.deg2rad(140), T)
        dof[:, C.DOF_INDEX[f"{side}_knee"]] = rng.uniform(np.deg2rad(40), np.deg2rad(140), T)
        dof[:, C.DOF_INDEX[f"{side}_ankle_x"]] = 0.0  # foot roll is not observable from ankle + toe
    yaw = rng.uniform(-np.pi, np.pi, T)
    R = rot_z(yaw) @ rot_y(rng.uniform(-0.2, 0.2, T)) @ rot_x(rng.uniform(-0.2, 0.2, T))
    return np.concatenate([np.c_[rng.uniform(-2, 2, (T, 2)), np.full(T, 0.9)], matrix_to_quat(R), dof], 1)


def fk(qpos):
    """MuJoCo FK per frame: body origins (T, 15, 3), rotations (T, 15, 3, 3), lowest sole height (T,)."""
    d = mujoco.MjData(MODEL)
    ids, feet = list(BID.values()), [MODEL.geom(n).id for n in ("left_foot", "right_foot")]
    pos, mat, sole = [], [], []
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(MODEL, d)
        pos.append(d.xpos[ids].copy())
        mat.append(d.xmat[ids].reshape(-1, 3, 3).copy())
        sole.append(min(d.geom_xpos[g, 2] - np.abs(d.geom_xmat[g, 6:9]) @ MODEL.geom_size[g] for g in feet))
    return np.array(pos), np.array(mat), np.array(sole)


def smpl_like(qpos):
    """SMPL-22 joints (T, 22, 3) Z up for our humanoid in the poses qpos."""
    X, R, _ = fk(qpos)
    x = lambda n: X[:, C.BODY_INDEX[n]]  # noqa: E731
    r = lambda n: R[:, C.BODY_INDEX[n]]  # noqa: E731
    J = np.zeros((len(qpos), 22, 3))
    J[:, 0], J[:, 12] = x("pelvis"), x("head")
    J[:, 3] = x("pelvis") + r("pelvis") @ SPINE1_OFS
    J[:, 6], J[:, 9] = x("torso") + 0.35 * (J[:, 12] - x("torso")), x("torso") + 0.65 * (J[:, 12] - x("torso"))
    J[:, 15] = J[:, 12] + r("head") @ HEAD_OFS
    for side, (sh, el, wr, co, hp, kn, an, toe) in (("left", (16, 18, 20, 13, 1, 4, 7, 10)),
                                                    ("right", (17, 19, 21, 14, 2, 5, 8, 11))):  # fmt: skip
        J[:, sh], J[:, el], J[:, wr] = x(f"{side}_upper_arm"), x(f"{side}_lower_arm"), x(f"{side}_hand")
        J[:, co] = 0.5 * (J[:, 9] + J[:, sh])
        J[:, hp], J[:, kn], J[:, an] = x(f"{side}_thigh"), x(f"{side}_shin"), x(f"{side}_foot")
        J[:, toe] = J[:, an] + r(f"{side}_foot") @ TOE_OFS
    return J


def smpl_fk(local, root_R, root_p):
    """Pose the SMPL rest skeleton: local rotations (T, 22, 3, 3) in the Z-up rest frame -> (T, 22, 3)."""
    T = len(local)
    Rw, X = np.zeros((T, 22, 3, 3)), np.zeros((T, 22, 3))
    Rw[:, 0], X[:, 0] = root_R @ local[:, 0], root_p
    for j in range(1, 22):
        p = SMPL_PARENTS[j]
        X[:, j] = X[:, p] + Rw[:, p] @ (REST[j] - REST[p])
        Rw[:, j] = Rw[:, p] @ local[:, j]
    return X


def smpl_walk(T=60, arms_down=80.0):
    t = np.arange(T) / 30.0
    ph = 2 * np.pi * t
    L = np.tile(np.eye(3), (T, 22, 1, 1))
    deg = np.deg2rad
    L[:, 16], L[:, 17] = rot_x(np.full(T, -deg(arms_down))), rot_x(np.full(T, deg(arms_down)))
    L[:, 18], L[:, 19] = rot_z(-deg(20 + 20 * np.sin(ph))), rot_z(deg(20 - 20 * np.sin(ph)))
    L[:, 1], L[:, 2] = rot_y(-deg(25 * np.sin(ph))), rot_y(deg(25 * np.sin(ph)))
    L[:, 4], L[:, 5] = rot_y(deg(30 + 30 * np.cos(ph))), rot_y(deg(30 - 30 * np.cos(ph)))
    yaw = 0.6 + 0.3 * t
    return smpl_fk(L, rot_z(yaw), np.c_[np.cos(yaw) * t, np.sin(yaw) * t, np.full(T, 0.95)]), yaw


def angle_between(Ra, Rb):
    return np.arccos(np.clip((np.einsum("...ij,...ij->...", Ra, Rb) - 1) / 2, -1, 1))


@pytest.fixture(scope="module")
def retargeter():
    return Retargeter()


@pytest.fixture()
def round_trip(tmp_path):
    rng = np.random.default_rng(7)
    T = 50
    qpos = np.stack([humanoid_poses(rng, T), humanoid_poses(rng, T)], axis=1)  # (T, 2, 35)
    for p in range(2):  # stand every frame on the floor: lowest sole at z = 0
        qpos[:, p, 2] -= fk(qpos[:, p])[2]
    joints = np.stack([smpl_like(qpos[:, p]) for p in range(2)], axis=1)
    lifted = joints + [0.0, 0.0, 0.25]  # the data's floor sits 25 cm higher: must be undone
    write_clip(tmp_path, "1001", lifted, texts=("two people shake hands.", "", "  they greet  "))
    (tmp_path / "split").mkdir()
    (tmp_path / "split" / "train.txt").write_text("1001\n")
    return tmp_path, qpos, joints


# ------------------------------------------------------------------------------------------- tests
def test_round_trip_recovers_known_poses(round_trip, retargeter):
    root, qpos, joints = round_trip
    ds = InterHumanDataset(root)
    np.testing.assert_allclose(ds.joints("1001"), joints + [0, 0, 0.25], atol=1e-5)  # float32 storage
    res = ds.retarget("1001", retargeter)
    assert res.scale == pytest.approx(1.0, abs=1e-4)
    assert res.mpjpe_mm < 30.0
    for name, err in res.per_body_mm.items():  # torso <-> spine1 is 29 mm apart by construction
        assert err < (35.0 if name == "torso" else 2.0), name
    np.testing.assert_allclose(res.height_offset, -0.25, atol=2e-3)
    np.testing.assert_allclose(res.root_pos, qpos[..., :3], atol=2e-3)
    root_err = angle_between(quat_to_matrix(res.root_quat), quat_to_matrix(qpos[..., 3:7]))
    assert np.rad2deg(root_err).max() < 0.1
    for name in ("right_elbow", "left_elbow", "right_knee", "left_knee"):
        np.testing.assert_allclose(res.dof[..., C.DOF_INDEX[name]], qpos[..., 7 + C.DOF_INDEX[name]], atol=1e-3)
    assert np.all(res.dof >= LO - 1e-9) and np.all(res.dof <= HI + 1e-9)
    for p in range(2):  # limb orientations match (Euler triples may differ, the rotations may not)
        _, R_true, _ = fk(qpos[:, p])
        _, R_fit, sole = fk(np.concatenate([res.root_pos[:, p], res.root_quat[:, p], res.dof[:, p]], 1))
        for name in ("torso", "right_upper_arm", "left_lower_arm", "right_thigh", "left_shin", "left_foot"):
            i = C.BODY_INDEX[name]
            assert np.rad2deg(angle_between(R_true[:, i], R_fit[:, i])).max() < 0.5, name
        assert np.abs(sole).max() < 2e-3  # back on the floor


def test_load_clip(round_trip, retargeter):
    ds = InterHumanDataset(round_trip[0])
    clip = ds.load_clip("1001", retargeter)
    assert isinstance(clip, MotionClip) and clip.kind == "interhuman" and clip.clip_id == "1001"
    assert clip.texts == ["two people shake hands.", "they greet"]
    assert clip.dof.shape == (50, 2, C.N_DOF) and clip.fps == 30.0
    assert clip.params["mpjpe_mm"] < 30.0 and clip.params["scale"] == pytest.approx(1.0, abs=1e-4)
    assert ds.ids("train") == ["1001"]


def test_smpl_rest_pose_maps_to_standing(retargeter):
    T = 4
    local = np.tile(np.eye(3), (T, 22, 1, 1))
    local[:, 16], local[:, 17] = rot_x(np.full(T, -1.4)), rot_x(np.full(T, 1.4))  # arms down
    res = retargeter.retarget(smpl_fk(local, np.tile(np.eye(3), (T, 1, 1)), np.zeros((T, 3))))
    assert np.rad2deg(np.abs(res.dof)).max() < 15.0  # SMPL's rest offsets (spine, head, toes) are undone
    assert 0.88 < res.root_pos[0, 0, 2] < 0.95  # standing, feet on the floor
    assert np.rad2deg(angle_between(quat_to_matrix(res.root_quat[0, 0]), np.eye(3))) < 3.0
    assert 1.0 < res.scale < 1.1  # SMPL neutral limbs are ~5 % shorter than ours


def test_smpl_walk_proportions(retargeter):
    joints, yaw = smpl_walk()
    res = retargeter.retarget(joints)
    R = quat_to_matrix(res.root_quat[:, 0])
    assert np.rad2deg(np.abs(np.arctan2(R[:, 1, 0], R[:, 0, 0]) - yaw)).max() < 3.0
    assert res.mpjpe_mm < 100.0  # other proportions: shoulders ~10 cm higher, hips ~6 cm lower than ours
    knee = res.dof[:, 0, C.DOF_INDEX["left_knee"]]
    assert np.rad2deg(knee).max() > 50 and np.rad2deg(knee).min() < 15


def test_floor_rule_keeps_jumps(retargeter):
    qpos = np.zeros((40, 35))
    qpos[:, 2], qpos[:, 3] = 0.93, 1.0  # standing, soles on z = 0
    qpos[10:16, 2] += 0.3  # a jump
    joints = smpl_like(qpos) + [0.0, 0.0, -0.1]
    per_clip = retargeter.retarget(joints)  # one shift for the clip: the jump stays
    np.testing.assert_allclose(per_clip.root_pos[:, 0, 2], qpos[:, 2], atol=2e-3)
    per_frame = retargeter.retarget(joints, floor="frame")  # lowest sole on the floor in every frame
    np.testing.assert_allclose(per_frame.root_pos[:, 0, 2], 0.93, atol=2e-3)


def arm_through_singular(side, twist, elbow, T=90, k=27):
    """One arm raised sideways from down (shoulder_x 0) over the horizontal (+-90 deg, the Euler
    singularity: frames k and T - k hit it exactly) to 156 deg and back down, T / 30 s; the rest
    stands still (root turned by 0.7 rad). Returns qpos (T + 1, 35)."""
    t = np.arange(T + 1)
    phi = 0.5 * np.pi * (1 - np.cos(2 * np.pi * t / T)) / (1 - np.cos(2 * np.pi * k / T))  # pi/2 at frame k
    qpos = np.zeros((T + 1, 35))
    qpos[:, 2], qpos[:, 3], qpos[:, 6] = 0.93, np.cos(0.35), np.sin(0.35)
    s = 1.0 if side == "left" else -1.0
    qpos[:, 7 + C.DOF_INDEX[f"{side}_shoulder_x"]] = s * 0.5 * np.pi * (1 - np.cos(phi))
    qpos[:, 7 + C.DOF_INDEX[f"{side}_shoulder_z"]] = s * np.deg2rad(twist)
    qpos[:, 7 + C.DOF_INDEX[f"{side}_elbow"]] = np.deg2rad(elbow)
    qpos[:, 2] -= fk(qpos)[2]
    return qpos


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("twist, elbow", [(60.0, 60.0), (0.0, 60.0), (60.0, 0.0)])
def test_arm_raised_through_singular_pose_stays_continuous(retargeter, side, twist, elbow):
    qpos = arm_through_singular(side, twist, elbow)
    res = retargeter.retarget(smpl_like(qpos))
    assert np.abs(np.diff(res.dof[:, 0], axis=0)).max() < 0.5  # rad per frame at 30 fps, every hinge
    for name in ("upper_arm", "lower_arm", "hand"):
        assert res.per_body_mm[f"{side}_{name}"] < 2.0, name
    assert np.linalg.norm(res.body_pos - res.target_pos, axis=-1)[:, 0, C.BODY_INDEX[f"{side}_hand"]].max() < 2e-3
    i = C.DOF_INDEX[f"{side}_shoulder_y"]
    fitted, true = res.dof[:, 0, i : i + 3], qpos[:, 7 + i : 7 + i + 3]
    if elbow > 0:  # the bend plane gives the twist: the known (continuous) angles come back
        np.testing.assert_allclose(fitted, true, atol=1e-3)
    else:  # straight arm: twist unobservable, zero on the branch kept
        np.testing.assert_allclose(fitted, true * [1, 1, 0], atol=1e-3)


def test_rotation_helpers():
    rng = np.random.default_rng(3)
    ang = rng.uniform(-np.pi, np.pi, (200, 3)) * [1, 0.49, 1]
    R = euler_yxz(*ang.T)
    np.testing.assert_allclose(decompose_yxz(R), ang, atol=1e-9)
    R = np.concatenate([R, rot_x(np.full(3, np.pi)), euler_yxz([0.3], [np.pi / 2], [0.1])])
    np.testing.assert_allclose(euler_yxz(*decompose_yxz(R).T), R, atol=1e-9)
    q = matrix_to_quat(R)
    np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-9)
    ref = np.zeros(4)
    for Ri, qi in zip(R[:20], q[:20]):
        mujoco.mju_mat2Quat(ref, Ri.ravel())
        np.testing.assert_allclose(qi, ref * np.sign(ref[0]), atol=1e-9)
    M = np.stack([yup_to_zup(e) for e in np.eye(3)], 1)  # columns: images of the basis vectors
    assert np.linalg.det(M) == pytest.approx(1.0)
    assert np.allclose(yup_to_zup([0.0, 0.0, 1.0]), [1, 0, 0]) and np.allclose(yup_to_zup([1.0, 0, 0]), [0, 1, 0])


# ---------------------------------------------------------------------------------- layout / errors
@pytest.fixture()
def small(tmp_path):
    joints = np.tile(yup_to_zup(SMPL_REST_YUP), (5, 2, 1, 1))
    for cid in ("1", "2", "3"):
        write_clip(tmp_path, cid, joints)
    (tmp_path / "train.txt").write_text("1\n2\n\n3\n")  # at the root, as in some releases
    (tmp_path / "val.txt").write_text("2\n")
    (tmp_path / "ignore_list.txt").write_text("2\n")
    return tmp_path, joints


def test_ids_and_texts(small):
    root, _ = small
    ds = InterHumanDataset(root)
    assert ds.ids("train") == ["1", "3"] and ds.ids("val") == []
    with pytest.raises(FileNotFoundError, match="test"):
        ds.ids("test")
    with pytest.raises(KeyError, match="bogus"):
        ds.ids("bogus")
    assert ds.texts("1") == ["a", "b", "c"]
    (root / "annots" / "3.txt").write_text("first line\n\n  second line \n\nthird\n")
    assert ds.texts("3") == ["first line", "second line", "third"]


def test_missing_root(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        InterHumanDataset(tmp_path / "nowhere")
    (tmp_path / "annots").mkdir()
    with pytest.raises(FileNotFoundError, match="person1"):
        InterHumanDataset(tmp_path)


def test_bad_files(small):
    root, joints = small
    ds = InterHumanDataset(root)
    (root / "annots" / "1.txt").unlink()
    with pytest.raises(FileNotFoundError, match=r"annots.1\.txt"):
        ds.texts("1")
    with pytest.raises(FileNotFoundError, match="annots"):
        ds.load_clip("1")
    with pytest.raises(KeyError, match="9999"):
        ds.joints("9999")
    with pytest.raises(KeyError, match="9999"):
        ds.texts("9999")
    with pytest.raises(KeyError):
        ds.texts("../1")
    write_clip(root, "4", joints, width=300)
    with pytest.raises(MotionFormatError, match=r"person1.4\.npy.*300"):
        ds.joints("4")
    write_clip(root, "5", joints, n1=3)
    with pytest.raises(MotionFormatError, match=r"person1.5\.npy has 3 frames.*person2.5\.npy has 5"):
        ds.joints("5")
    bad = joints.copy()
    bad[2, 1, 4, 0] = np.nan
    write_clip(root, "6", bad)
    with pytest.raises(MotionFormatError, match=r"person2.6\.npy.*NaN"):
        ds.joints("6")
    (root / "motions_processed" / "person2" / "3.npy").unlink()
    with pytest.raises(FileNotFoundError, match=r"person2.3\.npy"):
        ds.joints("3")
    with pytest.raises(MotionFormatError, match="shape"):
        Retargeter().retarget(np.zeros((5, 2, 21, 3)))
