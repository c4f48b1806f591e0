"""The tracked execution: Inter-DiT's predicted states become the reference the tracker follows.
A window of true states gives back the clip's own poses; the shipped tracker follows such
windows, re-anchored every two steps, as it follows the clip; the single and batched closed
loops agree; a missing tracker is named."""

import numpy as np
import pytest
import torch
from test_control import tiny_controller

from interagent import paths
from interagent.batched_control import BatchedController, Job
from interagent.control import Controller, _limits, run_episode
from interagent.features import state_features
from interagent.motion import generator as G
from interagent.motion.clip import clip_qvel
from interagent.plan_tracking import StateFollower, plan_qpos, reference_states, world_body_states
from interagent.rules import fell_from_heights
from interagent.sim import constants as C
from interagent.sim.scene import build_world
from interagent.tracking.env import EnvConfig
from interagent.tracking.policy import ActorCritic, load_tracker

torch.set_num_threads(1)


def _clip(kind="handshake", seed=0):
    clip, _ = G.generate(kind, G.sample_params(kind, np.random.default_rng(seed)), "c", ["two people shake hands."])
    return clip, clip.qpos(), clip_qvel(clip)


def _window(q, v, t, m=4):
    """The true proprioception of frames t+1..t+m as a predicted window (1, 2, m, 223)."""
    return state_features(q[t + 1 : t + 1 + m][None], v[t + 1 : t + 1 + m][None], "fig")["p"].numpy().transpose(0, 2, 1, 3)


@pytest.mark.parametrize("kind", ["handshake", "hug", "kick", "approach"])
def test_a_window_of_true_states_gives_back_the_clips_poses(kind):
    _, q, v = _clip(kind)
    for t in range(0, len(q) - 5, 9):
        out = plan_qpos(_window(q, v, t), q[t][None], v[t][None])[0]  # (m, 2, 35)
        np.testing.assert_allclose(out[..., 7:], q[t + 1 : t + 5, :, 7:], atol=1e-5)  # joint angles exactly
        np.testing.assert_allclose(out[..., 2], q[t + 1 : t + 5, :, 2], atol=1e-5)  # pelvis height
        assert np.abs(out[..., :2] - q[t + 1 : t + 5, :, :2]).max() < 0.01  # the floor position integrated: mm off
        dot = np.abs((out[..., 3:7] * q[t + 1 : t + 5, :, 3:7]).sum(-1))
        assert (dot > 1 - 1e-6).all()


def test_reference_velocities_are_forward_differences_as_the_banks():
    _, q, v = _clip("wave")
    body, qvel = reference_states(q[None, 10:14])
    np.testing.assert_allclose(qvel[0, :3], v[10:13], atol=1e-6)
    assert body.pos.shape == (1, 4, 2, 15, 3) and body.pos.dtype == torch.float32


def test_the_shipped_tracker_follows_windows_of_true_states_re_anchored_every_two_steps():
    tracker, env_cfg, _ = load_tracker(paths.checkpoint_dir() / "tracker.safetensors")
    follower = StateFollower(tracker, env_cfg)
    _, q, v = _clip("handshake", 1)
    world = build_world()
    world.reset(q[0])
    d = world.data
    steps = min(len(q) - 6, 90)
    for t in range(steps):
        if t % 2 == 0:
            qn = np.stack([d.qpos[a.qpos] for a in world.agents])
            vn = np.stack([d.qvel[a.qvel] for a in world.agents])
            follower.plan(np.array([0]), _window(q, v, t), qn[None], vn[None], 1)
        world.step_control(follower.targets(world_body_states(world), np.array([0]), np.array([t % 2]))[0])
        for a in world.agents:
            assert not fell_from_heights(d.xpos[a.body_ids[0], 2], d.xpos[a.body_ids[C.BODY_INDEX["head"]], 2])
    reached = np.stack([d.qpos[a.qpos] for a in world.agents])
    assert np.linalg.norm(reached[:, :2] - q[steps, :, :2], axis=-1).max() < 0.1
    assert np.abs(reached[:, 7:] - q[steps, :, 7:]).mean() < 0.1


def _tracked(seed=0, name="sig3"):
    c = tiny_controller(seed=seed, name=name)
    return Controller(c.model, c.norms, c.text_encoder, execute=2, seed=seed, execution="tracked",
                      follower=StateFollower(ActorCritic().eval(), EnvConfig()))  # fmt: skip


@pytest.mark.parametrize("name", ["sig3", "sig3_residual_state"])
def test_the_tracked_closed_loop_is_deterministic_and_the_batch_lives_the_same_episodes(name):
    jobs = [Job("two people shake hands.", 1.0, 3), Job("one person kicks the other.", 1.4, 5)]
    singles = []
    for job in jobs:
        c = _tracked(job.seed, name)
        c.reset(start_gap=job.start_gap)
        res = run_episode(c, job.text, 0.5)
        assert res["steps"] == 15 and not res["unstable"]
        singles.append(np.asarray(c.episode.qpos))
    again = _tracked(3, name)
    again.reset(start_gap=1.0)
    run_episode(again, jobs[0].text, 0.5)
    np.testing.assert_array_equal(np.asarray(again.episode.qpos), singles[0])
    t = _tracked(0, name)
    b = BatchedController(t.model, t.norms, t.text_encoder, pairs=2, execute=2, threads=1, execution="tracked", follower=t.follower)
    for res, single in zip(b.run(jobs, 0.5), singles):
        # to float tolerance, grown by an untrained tracker's closed loop: a batch of 2 rounds
        # otherwise than a batch of 1, and where two of SIG's weights tie the kept edge can differ
        np.testing.assert_allclose(res["qpos"], single, atol=2e-3)
    # the tracked execution differs from executing the actions
    plain = tiny_controller(seed=3)
    plain.reset(start_gap=1.0)
    run_episode(plain, jobs[0].text, 0.5)
    assert np.abs(np.asarray(plain.episode.qpos) - singles[0]).max() > 0.1


def test_the_tracked_execution_names_what_it_lacks(tmp_path, monkeypatch):
    c = tiny_controller()
    with pytest.raises(ValueError, match="needs the tracker"):
        Controller(c.model, c.norms, c.text_encoder, execution="tracked")
    with pytest.raises(ValueError, match="unknown execution 'plan'"):
        Controller(c.model, c.norms, c.text_encoder, execution="plan")
    with pytest.raises(ValueError, match="needs the tracker"):
        BatchedController(c.model, c.norms, c.text_encoder, pairs=1, execution="tracked")
    with pytest.raises(ValueError, match="the blended execution needs the tracker"):
        Controller(c.model, c.norms, c.text_encoder, execution="blended")
    from interagent.control import follower_beside

    assert follower_beside(tmp_path / "inter_dit_sig3.safetensors").tracker is not None  # none beside it: the shipped one
    monkeypatch.setenv("INTERAGENT_CHECKPOINTS", str(tmp_path / "none"))
    with pytest.raises(FileNotFoundError, match="need the tracker: neither"):
        follower_beside(tmp_path / "inter_dit_sig3.safetensors")


def test_the_studio_offers_the_tracked_execution_where_the_tracker_is_shipped(tmp_path):
    import shutil

    from test_control import save_tiny_checkpoint

    from ui.variants import OPENING, VariantStore, checkpoint_variant

    save_tiny_checkpoint(tmp_path / "inter_dit_sig3.safetensors", "sig3")
    store = VariantStore(tmp_path)
    assert "sig3+tracked" not in store.names()  # no tracker beside the models
    for f in ("tracker.safetensors", "tracker.json"):
        shutil.copy(paths.checkpoint_dir() / f, tmp_path / f)
    names = store.names()
    assert "sig3+tracked" in names and names.index("sig3+tracked") > names.index("sig3") and "sig3+blended" in names
    tracked, plain, blended = store.controller("sig3+tracked"), store.controller("sig3"), store.controller("sig3+blended")
    assert tracked.execution == "tracked" and plain.execution == "actions" and tracked.model is plain.model  # one set of weights
    assert blended.execution == "blended" and blended.model is plain.model
    assert store.guidance("sig3+tracked") == store.guidance("sig3")
    assert store.temperature("sig3+tracked") == 0.0 and store.temperature("sig3") == 1.0  # the tracked windows' steady setting
    assert store.temperature("sig3+blended") == 1.0
    opening = checkpoint_variant(OPENING)
    save_tiny_checkpoint(tmp_path / f"inter_dit_{opening}.safetensors", "sig3")
    names = store.names()
    assert names[0] == OPENING and names[1] == "sig3" and f"{opening}+tracked" in names  # the studio opens on it
    res = run_episode(tracked, "two people wave.", 0.2)
    assert res["steps"] == 6 and not res["unstable"]


def test_the_samplers_temperature_scales_the_starting_noise():
    c = tiny_controller(seed=1)
    base = tiny_controller(seed=1)
    assert c.temperature == 1.0
    for ctrl in (c, base):
        ctrl.set_prompt("two people wave.")
    c.plan_actions()
    base.plan_actions()
    np.testing.assert_array_equal(np.stack(c.plan), np.stack(base.plan))
    cold = [Controller(c.model, c.norms, c.text_encoder, seed=s, temperature=0.0) for s in (1, 2)]
    warm = [Controller(c.model, c.norms, c.text_encoder, seed=s, temperature=1.0) for s in (1, 2)]
    for group in (cold, warm):
        for ctrl in group:
            ctrl.set_prompt("two people wave.")
            ctrl.plan_actions()
    np.testing.assert_array_equal(np.stack(cold[0].plan), np.stack(cold[1].plan))  # no noise: the seed does not matter
    assert np.abs(np.stack(warm[0].plan) - np.stack(warm[1].plan)).max() > 0
    b = BatchedController(c.model, c.norms, c.text_encoder, pairs=2, threads=1, temperature=0.0)
    one, two = b.run([Job("two people wave.", 1.0, 1), Job("two people wave.", 1.0, 2)], 0.2)
    np.testing.assert_allclose(one["actions"], two["actions"], atol=1e-6)
    with pytest.raises(ValueError, match="temperature must be a number in"):
        Controller(c.model, c.norms, c.text_encoder, temperature=-1.0)


def test_the_blended_execution_pulls_only_the_legs_targets_towards_the_trackers_by_the_share():
    from interagent.plan_tracking import LEGS, blend_targets, execution_weights

    assert LEGS.sum() == 14 and not LEGS[:14].any()  # hips, knees and ankles come last in the hinge order
    np.testing.assert_array_equal(execution_weights("blended", 0.4), np.where(LEGS, 0.4, 0.0))
    assert not execution_weights("actions").any() and execution_weights("tracked").all()
    with pytest.raises(ValueError, match="follow share"):
        execution_weights("blended", 1.5)
    a, t = np.full(28, np.nan), np.ones(28)
    np.testing.assert_array_equal(blend_targets(a, t, np.ones(28)), t)  # a bad window's actions never reach a tracked pair
    first = {}
    for execution in ("actions", "tracked", "blended"):
        c = tiny_controller(seed=2)
        c = Controller(c.model, c.norms, c.text_encoder, execute=2, seed=2, execution=execution, follow_share=0.4,
                       follower=StateFollower(ActorCritic().eval(), EnvConfig()) if execution != "actions" else None)  # fmt: skip
        run_episode(c, "two people shake hands.", 1 / C.CONTROL_HZ)
        first[execution] = np.asarray(c.episode.actions[0])  # the same window: the same seed and state
    want = np.where(LEGS, 0.6 * first["actions"] + 0.4 * first["tracked"], first["actions"])
    np.testing.assert_allclose(first["blended"], np.clip(want, *_limits()), atol=1e-9)
    assert np.abs(first["blended"] - first["actions"])[:, LEGS].max() > 1e-4


def test_the_blended_batch_lives_the_single_controllers_episodes():
    jobs = [Job("two people shake hands.", 1.0, 3), Job("one person kicks the other.", 1.4, 5)]
    t = _tracked(0)
    single = []
    for job in jobs:
        c = Controller(t.model, t.norms, t.text_encoder, execute=2, seed=job.seed, execution="blended", follow_share=0.3, follower=t.follower)
        c.reset(start_gap=job.start_gap)
        run_episode(c, job.text, 0.5)
        single.append(np.asarray(c.episode.qpos))
    b = BatchedController(t.model, t.norms, t.text_encoder, pairs=2, execute=2, threads=1, execution="blended", follow_share=0.3, follower=t.follower)
    for res, want in zip(b.run(jobs, 0.5), single):
        np.testing.assert_allclose(res["qpos"], want, atol=1e-4)


def test_the_standing_reference_is_the_rest_pose_where_each_agent_stands_facing_where_it_faces():
    from interagent import rotations as R
    from interagent.motion.rest_pose import rest_qpos
    from interagent.plan_tracking import standing_reference

    rest = rest_qpos()
    q = rest.copy()
    q[:, :3] += [[0.3, -0.2, -0.1], [-0.4, 0.5, 0.05]]
    q[:, 7:] += 0.2 * np.random.default_rng(0).standard_normal((2, C.N_DOF))
    turn = R.yaw_matrix(torch.tensor([0.5, -1.1], dtype=torch.float64))
    lean = R.axis_angle_to_matrix(torch.tensor([[1.0, 0.0, 0.0]] * 2, dtype=torch.float64), torch.tensor([0.2, -0.3], dtype=torch.float64))
    q[:, 3:7] = R.matrix_to_quat(turn @ lean @ R.quat_to_matrix(torch.from_numpy(rest[:, 3:7]))).numpy()
    ref = standing_reference(q[None])
    assert ref.shape == (1, 1, 2, C.QPOS_PER_AGENT)
    ref = ref[0, 0]
    np.testing.assert_allclose(ref[:, 7:], rest[:, 7:])  # the rest pose's joint angles
    np.testing.assert_allclose(ref[:, :2], q[:, :2])  # where each agent stands
    np.testing.assert_allclose(ref[:, 2], rest[:, 2])  # the rest pose's pelvis height
    heading = lambda x: R.heading(R.quat_to_matrix(torch.from_numpy(x[:, 3:7]))).numpy()  # noqa: E731
    np.testing.assert_allclose(heading(ref), heading(q), atol=1e-9)  # facing where it faces, upright again
    tilt = lambda x: R.quat_to_matrix(torch.from_numpy(x[:, 3:7])).numpy()[:, 2, 2]  # noqa: E731
    np.testing.assert_allclose(tilt(ref), tilt(rest), atol=1e-9)


def test_once_the_prompts_clock_runs_out_the_tracker_holds_the_pair_until_the_next_prompt():
    """Past `clock_s` (the data's horizon) the blended loop samples no more: the tracker follows
    the standing reference taken where the pair stood; a new prompt hands it back to the model;
    the batch does the same; the actions execution (no tracker) never holds."""
    import copy
    from dataclasses import replace

    from interagent.plan_tracking import standing_reference

    t = _tracked(0)
    model = copy.deepcopy(t.model)
    model.cfg = replace(model.cfg, clock_s=0.2)  # six control steps
    c = Controller(model, t.norms, t.text_encoder, execute=2, seed=0, execution="blended", follower=t.follower)
    c.reset(start_gap=1.0)
    c.set_prompt("two people shake hands.")
    infos = [c.step() for _ in range(6)]
    assert [i.sampled for i in infos] == [True, False] * 3 and not c.holding
    at_hold = c.history[-1][0].copy()
    infos = [c.step() for _ in range(6)]
    assert c.holding and not any(i.sampled for i in infos)
    assert not np.any(c.episode.attention[-1]) and np.any(c.episode.attention[5])  # no edges drawn while held
    np.testing.assert_allclose(t.follower.qpos[0, 0], standing_reference(at_hold[None])[0, 0])
    single = np.asarray(c.episode.qpos)
    c.set_prompt("one person waves.")
    assert c.step().sampled and not c.holding
    b = BatchedController(model, t.norms, t.text_encoder, pairs=1, execute=2, threads=1, execution="blended", follower=t.follower)
    res = b.run([Job("two people shake hands.", 1.0, 0)], 0.4)[0]
    np.testing.assert_allclose(res["qpos"], single, atol=1e-4)
    assert b.planner.holding[0]
    plain = Controller(model, t.norms, t.text_encoder, execute=2, seed=0)
    assert plain.hold_from is None
