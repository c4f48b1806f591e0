"""The two-humanoid world: sizes, collisions, determinism, the `world` command."""

import json

import mujoco
import numpy as np

from interagent.cli import main
from interagent.sim import constants as C
from interagent.sim.scene import WorldConfig, build_world


def test_sizes_and_rates(world):
    m = world.model
    assert len(world.agents) == 2
    for a in world.agents:
        assert len(a.body_ids) == 15
        assert a.ctrl.stop - a.ctrl.start == 28
        assert a.qpos.stop - a.qpos.start == 35
    assert [m.body(b).name for b in world.agents[1].body_ids] == ["a1_" + n for n in C.BODY_NAMES]
    assert round(1 / m.opt.timestep) == 120 and C.CONTROL_HZ == 30
    assert 45 < world.mass_per_agent < 55
    # PD position servos with per-joint gains: kp differs between spine, neck and elbows.
    kp = m.actuator_gainprm[world.agents[0].ctrl, 0]
    assert kp[C.DOF_INDEX["abdomen_y"]] > kp[C.DOF_INDEX["right_elbow"]] > kp[C.DOF_INDEX["neck_y"]] > 0
    np.testing.assert_allclose(m.actuator_biasprm[world.agents[0].ctrl, 1], -kp)  # position servo


def test_agents_face_each_other_at_the_chosen_distance():
    w = build_world(WorldConfig(distance=1.7))
    p0, p1 = (w.data.xpos[a.body_ids[0]] for a in w.agents)
    assert np.isclose(p1[0] - p0[0], 1.7) and np.isclose(p0[2], 0.93)
    fwd0 = w.data.xmat[w.agents[0].body_ids[0]].reshape(3, 3)[:, 0]
    fwd1 = w.data.xmat[w.agents[1].body_ids[0]].reshape(3, 3)[:, 0]
    np.testing.assert_allclose(fwd0, [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(fwd1, [-1, 0, 0], atol=1e-9)


def _contacts(world):
    m, d = world.model, world.data
    agent_of = np.full(m.ngeom, -1)
    for k, a in enumerate(world.agents):
        agent_of[a.geom_ids] = k
    pairs = set()
    for c in d.contact[: d.ncon]:
        pairs.add(tuple(sorted((int(agent_of[c.geom[0]]), int(agent_of[c.geom[1]])))))
    return pairs


def test_agents_collide_with_each_other_and_the_floor_but_not_themselves():
    w = build_world(WorldConfig(distance=0.15))  # overlapping on purpose
    q = w.get_qpos()
    q[:, 2] -= 0.02  # feet slightly into the floor
    q[0, 7 + C.DOF_INDEX["right_knee"]] = 2.0  # fold a leg onto its own thigh
    w.set_qpos(q)
    mujoco.mj_forward(w.model, w.data)
    pairs = _contacts(w)
    assert (0, 1) in pairs  # between the agents
    assert (-1, 0) in pairs and (-1, 1) in pairs  # with the floor
    assert (0, 0) not in pairs and (1, 1) not in pairs


def test_simulation_is_deterministic():
    rng = np.random.default_rng(0)
    targets = rng.uniform(-0.3, 0.3, size=(40, 2, 28))
    finals = []
    for _ in range(2):
        w = build_world()
        for a in targets:
            w.step_control(a)
        finals.append(w.data.qpos.copy())
    np.testing.assert_array_equal(finals[0], finals[1])
    w = build_world()
    t0 = w.data.time
    w.step_control(np.zeros((2, 28)))
    assert np.isclose(w.data.time - t0, 1 / 30)


def test_world_command_json(capsys):
    assert main(["world", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["bodies_per_agent"] == 15 and out["actuators_per_agent"] == 28 and out["agents"] == 2
    assert out["physics_hz"] == 120 and out["control_hz"] == 30
    assert 45 < out["mass_kg"] < 55
