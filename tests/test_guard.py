"""The balance guard: the capture point, when an agent is taken and given back, what it holds,
and the guarded closed loops (single and batched agree; a pinned agent is never taken)."""

import numpy as np
import pytest
import torch
from test_control import tiny_controller

from interagent import paths
from interagent.batched_control import BatchedController, Job
from interagent.control import Controller
from interagent.guard import BalanceGuard, at_risk, capture_offset, caught_segments
from interagent.motion.rest_pose import rest_qpos
from interagent.plan_tracking import reference_states
from interagent.rules import GUARD_CAPTURE_M, GUARD_JOLT_MPS, GUARD_RELEASE_S
from interagent.sim import constants as C
from interagent.sim.kinematics import BodyState
from interagent.tracking.env import EnvConfig
from interagent.tracking.policy import ActorCritic

torch.set_num_threads(1)


def _rest_states(velocity=(0.0, 0.0, 0.0)) -> tuple[BodyState, np.ndarray]:
    """The rest pair's body states (1, 2, 15, ·) with every body moving at `velocity`, and its qpos (1, 2, 35)."""
    q = rest_qpos(1.0)[None]
    body, _ = reference_states(q[:, None])
    body = BodyState(*(x[:, 0] for x in (body.pos, body.rot, body.linvel, body.angvel)))
    lin = torch.zeros_like(body.linvel) + torch.tensor(velocity, dtype=body.linvel.dtype)
    return BodyState(body.pos, body.rot, lin, body.angvel), q


def test_the_capture_point_of_a_still_pair_is_under_its_feet_and_moves_with_its_velocity():
    still, _ = _rest_states()
    off = capture_offset(still.pos.numpy(), still.linvel.numpy())
    assert off.shape == (1, 2) and (off < 0.1).all() and not at_risk(off).any()
    moving, _ = _rest_states((0.0, 1.0, 0.0))
    z = still.pos.numpy().mean(-2)[..., 2]
    moved = capture_offset(moving.pos.numpy(), moving.linvel.numpy())
    # the linear inverted pendulum's capture point: v sqrt(z / g) further along the velocity
    assert np.abs(moved - np.hypot(off, 1.0 * np.sqrt(z / 9.81))).max() < 0.1
    assert at_risk(moved).all() and (1.0 * np.sqrt(z / 9.81) > GUARD_CAPTURE_M).all()


def _guard(rows=1) -> BalanceGuard:
    torch.manual_seed(0)
    return BalanceGuard(ActorCritic().eval(), EnvConfig(), rows)


def test_an_agent_is_taken_when_at_risk_held_where_it_stood_and_given_back_once_calm():
    guard = _guard()
    still, q = _rest_states()
    moving, _ = _rest_states((0.0, 1.0, 0.0))
    assert not guard.update([0], still, q).any()
    free = np.array([[True, False]])  # agent 1 is replayed: never taken
    np.testing.assert_array_equal(guard.update([0], moving, q, free), [[True, False]])
    np.testing.assert_array_equal(guard.taken, [[1, 0]])
    np.testing.assert_allclose(guard.ref_q[0, 0], q[0, 0], atol=1e-9)  # the rest pose where it stood
    np.testing.assert_allclose(guard.ref.pos[0, 0].numpy(), still.pos[0, 0].numpy(), atol=1e-5)
    targets = guard.targets(still, [0], np.array([[True, False]]))
    assert targets.shape == (1, 2, C.N_DOF) and np.isfinite(targets).all()
    release = int(round(GUARD_RELEASE_S * C.CONTROL_HZ))
    held = [guard.update([0], still, q)[0, 0] for _ in range(release)]
    assert all(held[:-1]) and not held[-1]  # calm for GUARD_RELEASE_S: given back
    assert guard.update([0], moving, q).all() and (guard.taken == [[2, 1]]).all()  # taken again, both free now
    guard.reset([0])
    assert not guard.on.any() and not guard.taken.any()


def test_a_shove_under_the_capture_limit_is_taken_at_once_and_a_steady_walk_is_not():
    gentle = 0.5  # m/s: its capture point stays under GUARD_CAPTURE_M...
    still, q = _rest_states()
    shoved, _ = _rest_states((0.0, gentle, 0.0))
    assert not at_risk(capture_offset(shoved.pos.numpy(), shoved.linvel.numpy())).any() and gentle > GUARD_JOLT_MPS
    guard = _guard()
    assert not guard.update([0], shoved, q).any()  # ...so a first reading moving so is not taken: nothing to compare with
    assert not guard.update([0], shoved, q).any()  # nor moving on at the same speed (a walk)
    assert guard.update([0], still, q).all()  # stopped within one control step: a jolt
    np.testing.assert_allclose(guard.jolt_max[0], [gentle, gentle], atol=1e-9)
    guard = _guard()
    guard.update([0], still, q)
    assert guard.update([0], shoved, q).all() and (guard.taken == 1).all()  # shoved within one step: taken at once
    guard.reset([0])
    assert not guard.jolt_max.any() and not guard.update([0], shoved, q).any()  # reset forgets the last velocity
    lax = BalanceGuard(ActorCritic().eval(), EnvConfig(), 1, jolt_limit=np.inf)  # the capture point alone
    lax.update([0], still, q)
    assert not lax.update([0], shoved, q).any()


def _guarded_single(seed: int) -> Controller:
    c = tiny_controller(seed=seed)
    return Controller(c.model, c.norms, c.text_encoder, execute=2, seed=seed, guard=_guard())


def test_the_guarded_loops_agree_and_a_shoved_agent_is_caught():
    shove = (10, 0, (0.0, 1.5, 0.0))
    jobs = [Job("two people shake hands.", 1.0, 3, pushes=[shove]), Job("two people hug.", 0.8, 5)]
    singles = []
    for job in jobs:
        c = _guarded_single(job.seed)
        c.reset(start_gap=job.start_gap)
        c.set_prompt(job.text)
        caught = []
        for k in range(20):
            if k == 10 and job.pushes:
                c.push(0, shove[2])
            caught.append(c.step().guarded)
        singles.append((np.asarray(c.episode.qpos), caught, list(c.episode.events)))
    qpos, caught, events = singles[0]
    assert any(g[0] for g in caught[10:]) and not any(g[0] for g in caught[:10])
    assert any("agent 0 caught by the balance guard" in e for _, e in events)
    t = tiny_controller()
    b = BatchedController(t.model, t.norms, t.text_encoder, pairs=2, execute=2, threads=1, guard=_guard(2))
    for res, (single, _, _) in zip(b.run(jobs, 20 / 30), singles):
        np.testing.assert_allclose(res["qpos"], single, atol=1e-3)  # a batch of 2 rounds otherwise than one
    res = b.run(jobs, 20 / 30)[0]
    assert res["guard_taken"][0] >= 1
    first = next(k for k, g in enumerate(caught) if g[0])
    assert res["guard_caught"][0] == (0, first)  # each take with the control step the single loop took it at
    assert len(res["guard_caught"]) == sum(res["guard_taken"])
    plain = BatchedController(t.model, t.norms, t.text_encoder, pairs=2, execute=2, threads=1).run(jobs, 20 / 30)
    assert np.abs(plain[0]["qpos"][12:] - singles[0][0][12:]).max() > 1e-3  # the guard changed the shoved episode


def test_a_guard_must_be_built_beside_a_checkpoint_and_fit_the_batch(tmp_path, monkeypatch):
    c = tiny_controller()
    with pytest.raises(ValueError, match="guard=True needs the checkpoint"):
        Controller(c.model, c.norms, c.text_encoder, guard=True)
    with pytest.raises(ValueError, match="has 1 rows, the controller drives 2"):
        BatchedController(c.model, c.norms, c.text_encoder, pairs=2, threads=1, guard=_guard(1))
    guard = BalanceGuard.beside(tmp_path / "inter_dit_sig3.safetensors", 3)  # none beside it: the shipped balance policy or tracker
    assert guard.on.shape == (3, 2) and guard.policy_file.startswith(str(paths.checkpoint_dir()))
    monkeypatch.setenv("INTERAGENT_CHECKPOINTS", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="needs a balance policy or the tracker"):
        BalanceGuard.beside(tmp_path / "inter_dit_sig3.safetensors", 1)


def test_a_pair_the_tracker_holds_is_guarded_too_and_held_again_where_it_stands_once_handed_back():
    """Past the prompt's clock the tracker holds the pair standing; a shove there is the
    guard's to catch (the single loop and the batch alike), and the agent it hands back is held
    by the tracker where the pair stands then, not pulled back to where it stood."""
    import copy
    from dataclasses import replace

    from test_plan_tracking import _tracked

    from interagent.plan_tracking import standing_reference

    t = _tracked(0)
    model = copy.deepcopy(t.model)
    model.cfg = replace(model.cfg, clock_s=0.2)  # six control steps, then the hold
    shove = (8, 0, (0.0, 1.5, 0.0))

    def single(guard):
        c = Controller(model, t.norms, t.text_encoder, execute=2, seed=0, execution="blended", follower=t.follower, guard=guard)
        c.reset(start_gap=1.0)
        c.set_prompt("two people shake hands.")
        infos = []
        for k in range(12):
            if k == shove[0]:
                assert c.holding and not any(infos[-1].guarded)
                c.push(0, shove[2])
            infos.append(c.step())
        return c, infos

    c, infos = single(_guard())
    assert infos[shove[0]].guarded[0] and any("agent 0 caught by the balance guard" in e for _, e in c.episode.events)
    b = BatchedController(model, t.norms, t.text_encoder, pairs=1, execute=2, threads=1, execution="blended", follower=t.follower, guard=_guard())
    res = b.run([Job("two people shake hands.", 1.0, 0, pushes=[shove])], 12 / 30)[0]
    assert b.planner.holding[0] and res["guard_taken"][0] >= 1
    np.testing.assert_allclose(res["qpos"], np.asarray(c.episode.qpos), atol=1e-3)
    # handed back: a guard that lets an agent go after one calm step, the agent marked taken by hand
    quick = BalanceGuard(ActorCritic().eval(), EnvConfig(), 1, release_s=1 / C.CONTROL_HZ)
    c, _ = single(quick)
    quick.on[:] = False
    c.step()  # the shove's agent is free again
    c.guard.on[0, 1] = True  # agent 1 taken, and calm: handed back on the next step
    now = c.history[-1][0].copy()
    assert not c.step().guarded[1]
    np.testing.assert_allclose(t.follower.qpos[0, 0], standing_reference(now[None])[0, 0], atol=1e-9)


def test_a_takes_segment_is_the_half_second_the_guard_read_before_it():
    qpos = np.arange(30 * 2 * C.QPOS_PER_AGENT, dtype=np.float64).reshape(30, 2, C.QPOS_PER_AGENT)
    takes = caught_segments(qpos, [(0, 20), (1, 5), (1, 30)])  # a take 5 steps in has no half second before it
    assert [(a, s) for a, s, _ in takes] == [(0, 20), (1, 30)] and takes[0][2].dtype == np.float32
    np.testing.assert_array_equal(takes[0][2], qpos[4:20])  # step 20 was decided on qpos[19]
    np.testing.assert_array_equal(takes[1][2], qpos[14:30])


def test_the_balance_policy_settles_from_the_guards_takes(tmp_path):
    from interagent.metrics import pelvis_gap
    from interagent.plan_tracking import standing_reference
    from interagent.tracking.reference import caught_settle_clips

    far, near = rest_qpos(1.0), rest_qpos(0.45)
    lean = np.repeat(far[None], 16, 0).astype(np.float32)
    lean[:, 0, 0] += np.linspace(0.0, 0.1, 16, dtype=np.float32)  # agent 0 drifting towards its partner
    segments = np.stack([lean, np.repeat(near[None], 16, 0).astype(np.float32)])
    np.savez(tmp_path / "takes.npz", segments=segments)
    clips = caught_settle_clips([str(tmp_path / "takes.npz")] * 2)
    assert len(clips) == 2 and len({c.clip_id for c in clips}) == 2  # the pair 0.45 m apart has no room to settle; a file twice counts twice
    out = clips[0].qpos()
    np.testing.assert_allclose(out[:16], lean, atol=1e-6)  # the states up to the take, then the rest pose where each stands
    rest = standing_reference(lean[-1][None].astype(np.float64))[0, 0]
    np.testing.assert_allclose(out[-1], rest, atol=1e-5)
    assert pelvis_gap(out[-1]) == pytest.approx(pelvis_gap(lean[-1]), abs=1e-4)
    (tmp_path / "bad.npz").write_bytes(b"not a file of takes")
    with pytest.raises(ValueError, match="bad.npz is not a file of the guard's takes"):
        caught_settle_clips([str(tmp_path / "bad.npz")])
    from interagent.tracking.ppo import tracker_trainer

    with pytest.raises(ValueError, match="they need --settle"):
        tracker_trainer(tmp_path / "run", 1000, settle_caught=[str(tmp_path / "takes.npz")])
