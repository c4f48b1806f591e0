"""Features against brute-force loops over MuJoCo's own body frames, and their invariances."""

import mujoco
import numpy as np
import torch
from conftest import random_pair_state

from interagent import features as F
from interagent import rotations as R
from interagent.sim import constants as C
from interagent.sim import kinematics as K


def _mj_bodies(world, k):
    """Positions, rotations and body-origin velocities straight from MuJoCo, one body at a time."""
    m, d = world.model, world.data
    out = []
    for b in world.agents[k].body_ids:
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, int(b), vel, 0)
        out.append((d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy(), vel[3:], vel[:3]))
    return out


def _heading_inv(rot_root):
    yaw = np.arctan2(rot_root[1, 0], rot_root[0, 0])
    c, s = np.cos(-yaw), np.sin(-yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _brute_proprio(bodies):
    h = _heading_inv(bodies[0][1])
    root = bodies[0][0]
    x = [root[2]]
    for pos, _, _, _ in bodies[1:]:
        x += list(h @ (pos - root))
    for _, rot, _, _ in bodies:
        local = h @ rot
        x += list(local[:, 0]) + list(local[:, 1])
    for _, _, lin, _ in bodies:
        x += list(h @ lin)
    for _, _, _, ang in bodies:
        x += list(h @ ang)
    return np.array(x)


def _brute_fig(me, other):
    h = _heading_inv(me[0][1])
    e = np.zeros((C.N_BODIES, C.N_BODIES, 3))
    ev = np.zeros_like(e)
    for j in range(C.N_BODIES):
        for i in range(C.N_BODIES):
            e[j, i] = h @ (other[i][0] - me[j][0])
            ev[j, i] = h @ (other[i][2] - me[j][2])
    return e, ev


def _features(world):
    qpos = np.stack([world.data.qpos[a.qpos] for a in world.agents])
    qvel = np.stack([world.data.qvel[a.qvel] for a in world.agents])
    return F.pair_features_from_qpos(qpos, qvel)


def test_sizes_match_the_paper():
    assert C.PROPRIO_DIM == 223
    assert F.RS_DIM == 226
    assert C.FIG_EDGES == 225 and C.ACTION_DIM == 28


def test_features_match_brute_force(world, rng):
    for _ in range(3):
        random_pair_state(world, rng)
        f = _features(world)
        assert isinstance(f.proprio, np.ndarray)
        assert f.proprio.shape == (2, 223) and f.rs.shape == (2, 226)
        assert f.fig.shape == (2, 15, 15, 3) and f.fig_vel.shape == (2, 15, 15, 3)
        bodies = [_mj_bodies(world, 0), _mj_bodies(world, 1)]
        for k in range(2):
            np.testing.assert_allclose(f.proprio[k], _brute_proprio(bodies[k]), atol=1e-9)
            e, ev = _brute_fig(bodies[k], bodies[1 - k])
            np.testing.assert_allclose(f.fig[k], e, atol=1e-9)
            np.testing.assert_allclose(f.fig_vel[k], ev, atol=1e-9)


def test_rs_and_fig_agree_on_the_other_root(world, rng):
    random_pair_state(world, rng)
    f = _features(world)
    for k in range(2):
        other_root_in_me = f.rs[k, 1:4]
        np.testing.assert_allclose(other_root_in_me, f.fig[k, 0, 0], atol=1e-12)
        assert np.isclose(f.rs[k, 0], f.proprio[1 - k, 0])  # the other's height


def _move_both(qpos, qvel, yaw, shift):
    """Yaw both agents about the world z axis through the origin, then translate."""
    rz = R.yaw_matrix(torch.tensor(yaw, dtype=torch.float64)).numpy()
    qz = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    q, v = qpos.copy(), qvel.copy()
    for k in range(2):
        q[k, :3] = rz @ qpos[k, :3] + shift
        q[k, 3:7] = R.quat_mul(torch.from_numpy(qz), torch.from_numpy(qpos[k, 3:7])).numpy()
        v[k, :3] = rz @ qvel[k, :3]  # world linear velocity turns; local angular velocity does not
    return q, v


def test_rs_and_fig_are_invariant_to_moving_both_agents(world, rng):
    random_pair_state(world, rng)
    qpos = np.stack([world.data.qpos[a.qpos] for a in world.agents])
    qvel = np.stack([world.data.qvel[a.qvel] for a in world.agents])
    ref = F.pair_features_from_qpos(qpos, qvel)
    for yaw, shift in [(0.0, [3.0, -2.0, 0.0]), (1.3, [0.0, 0.0, 0.0]), (-2.4, [-5.0, 1.5, 0.0])]:
        q, v = _move_both(qpos, qvel, yaw, np.array(shift))
        f = F.pair_features_from_qpos(q, v)
        for name in ("proprio", "rs", "fig", "fig_vel"):
            np.testing.assert_allclose(getattr(f, name), getattr(ref, name), atol=1e-9, err_msg=name)


def test_numpy_and_torch_agree_and_batch(world, rng):
    frames = []
    for _ in range(4):
        random_pair_state(world, rng)
        frames.append((world.get_qpos(), np.stack([world.data.qvel[a.qvel] for a in world.agents])))
    qpos = np.stack([f[0] for f in frames]).reshape(2, 2, 2, 35)  # (time, env, agent, 35)
    qvel = np.stack([f[1] for f in frames]).reshape(2, 2, 2, 34)
    f_np = F.pair_features_from_qpos(qpos, qvel)
    f_t = F.pair_features_from_qpos(torch.from_numpy(qpos), torch.from_numpy(qvel))
    assert isinstance(f_t.fig, torch.Tensor) and f_np.fig.shape == (2, 2, 2, 15, 15, 3)
    np.testing.assert_allclose(f_t.proprio.numpy(), f_np.proprio)
    single = F.pair_features_from_qpos(qpos[1, 0], qvel[1, 0])
    np.testing.assert_allclose(single.rs, f_np.rs[1, 0], atol=1e-12)


def test_forward_kinematics_matches_mujoco(world, rng):
    random_pair_state(world, rng)
    for a in world.agents:
        ours = K.forward(world.data.qpos[a.qpos].copy(), world.data.qvel[a.qvel].copy())
        ref = K.body_state_from_mujoco(world.model, world.data, a.body_ids)
        for name in ("pos", "rot", "linvel", "angvel"):
            np.testing.assert_allclose(getattr(ours, name), getattr(ref, name), atol=1e-10, err_msg=name)


def test_batched_forward_kinematics_matches_mujoco_state_by_state_and_keeps_the_float_type(world, rng):
    states = []
    for _ in range(6):
        random_pair_state(world, rng)
        a = world.agents[1]
        states.append((world.data.qpos[a.qpos].copy(), world.data.qvel[a.qvel].copy(), K.body_state_from_mujoco(world.model, world.data, a.body_ids)))
    qpos = np.stack([s[0] for s in states]).reshape(2, 3, -1)
    qvel = np.stack([s[1] for s in states]).reshape(2, 3, -1)
    ours = K.forward(qpos, qvel)
    for name in ("pos", "rot", "linvel", "angvel"):
        want = np.stack([getattr(s[2], name).numpy() for s in states]).reshape(getattr(ours, name).shape)
        np.testing.assert_allclose(getattr(ours, name), want, atol=1e-10, err_msg=name)
    assert ours.pos.dtype == torch.float64 and K.forward(torch.from_numpy(qpos).float()).pos.dtype == torch.float32
    np.testing.assert_array_equal(K.forward(qpos).linvel, 0.0)  # no qvel: at rest


def test_state_features_are_the_pair_features_proprioception_and_exteroception(world, rng):
    qpos, qvel = [], []
    for _ in range(4):
        random_pair_state(world, rng)
        qpos.append(np.stack([world.data.qpos[a.qpos] for a in world.agents]))
        qvel.append(np.stack([world.data.qvel[a.qvel] for a in world.agents]))
    qpos, qvel = np.stack(qpos), np.stack(qvel)
    full = F.pair_features_from_qpos(qpos, qvel)
    for kind in ("rs", "sig"):
        got = F.state_features(qpos, qvel, kind)
        np.testing.assert_allclose(got["p"].numpy(), full.proprio.astype(np.float32), atol=1e-6)
        np.testing.assert_allclose(got["e"].numpy(), np.asarray(F.extero_of(full, kind), np.float32), atol=1e-6)


def test_6d_round_trip_and_unpack(world, rng):
    random_pair_state(world, rng)
    f = _features(world)
    parts = F.unpack_proprioception(f.proprio)
    assert parts["pos"].shape == (2, 14, 3) and parts["rot"].shape == (2, 15, 3, 3)
    rot = parts["rot"]
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-9)
    m = R.sixd_to_matrix(R.matrix_to_6d(torch.from_numpy(rot)))
    np.testing.assert_allclose(m.numpy(), rot, atol=1e-12)
    # Quaternion round trip through matrices.
    q = torch.nn.functional.normalize(torch.from_numpy(rng.normal(size=(64, 4))), dim=-1)
    q2 = R.matrix_to_quat(R.quat_to_matrix(q))
    np.testing.assert_allclose(torch.abs((q * q2).sum(-1)).numpy(), 1.0, atol=1e-9)


def test_matrix_builders_take_numpy_arrays_natively_and_agree_with_torch(rng):
    q = rng.normal(size=(5, 3, 4))  # not unit: both kinds normalise
    m = R.quat_to_matrix(q)
    assert isinstance(m, np.ndarray) and m.shape == (5, 3, 3, 3)
    np.testing.assert_allclose(m, R.quat_to_matrix(torch.from_numpy(q)).numpy(), atol=1e-12)
    axes = rng.normal(size=(7, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = rng.normal(size=(4, 7))  # K axes shared by every leading index
    m = R.axis_angle_to_matrix(axes, angles)
    assert isinstance(m, np.ndarray) and m.shape == (4, 7, 3, 3)
    np.testing.assert_allclose(m, R.axis_angle_to_matrix(torch.from_numpy(axes), torch.from_numpy(angles)).numpy(), atol=1e-12)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)


def test_normalizer_round_trip():
    x = np.random.default_rng(0).normal(3.0, 2.0, size=(100, 5, 7)).astype(np.float32)
    n = F.Normalizer.fit(x)
    assert n.mean.shape == (7,)
    z = n.normalize(x)
    np.testing.assert_allclose(z.reshape(-1, 7).mean(0), 0, atol=1e-5)
    np.testing.assert_allclose(n.denormalize(z), x, atol=1e-5)
    zt = n.normalize(torch.from_numpy(x))
    np.testing.assert_allclose(zt.numpy(), z, atol=1e-6)
    n2 = F.Normalizer.from_state_dict(n.state_dict())
    np.testing.assert_array_equal(n2.std, n.std)
