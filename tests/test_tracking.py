"""Tracking: reward terms, GAE, the batched env, PPO learning, checkpoints and resuming."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from interagent import checkpoint
from interagent.motion import generator as G
from interagent.motion.clip import MotionClip
from interagent.sim.kinematics import BodyState
from interagent.tracking.env import OBS_DIM, EnvConfig, TrackingEnv
from interagent.tracking.ppo import PPOConfig, Trainer, gae
from interagent.tracking.reference import ReferenceBank
from interagent.tracking.rewards import RewardConfig, edge_weights, pairwise_distances, tracking_reward


def _clips(kinds=("handshake", "wave", "bow"), seed=0) -> list[MotionClip]:
    rng = np.random.default_rng(seed)
    out = []
    for k in kinds:
        p = G.sample_params(k, rng)
        out.append(G.generate(k, p, f"{k}_0", ["t"])[0])
    return out


@pytest.fixture(scope="module")
def bank():
    return ReferenceBank.from_clips(_clips())


def _state(bank, frames) -> BodyState:
    return BodyState(*(torch.from_numpy(x[frames]) for x in (bank.body_pos, bank.body_rot, bank.body_linvel, bank.body_angvel)))


def test_reward_is_one_when_simulation_equals_reference(bank):
    ref = _state(bank, np.arange(0, 40, 7))
    out = tracking_reward(ref, ref, RewardConfig())
    torch.testing.assert_close(out["reward"], torch.ones_like(out["reward"]), rtol=0, atol=1e-6)
    assert out["reward"].shape == (6, 2)


def test_reward_falls_off_as_the_simulation_diverges(bank):
    ref = _state(bank, np.arange(0, 40, 7))
    rewards = []
    for shift in (0.0, 0.02, 0.05, 0.1, 0.3):
        sim = BodyState(ref.pos.clone(), ref.rot, ref.linvel, ref.angvel)
        sim.pos[:, 0, 5] += shift  # move agent 0's right hand
        rewards.append(tracking_reward(sim, ref, RewardConfig())["reward"][:, 0].mean().item())
    assert rewards[0] == pytest.approx(1.0, abs=1e-6)
    assert all(a > b for a, b in zip(rewards, rewards[1:]))
    # Moving the whole of agent 0 costs its root reward, and both agents' graph reward (the
    # cross edges change), but not agent 1's root reward.
    pos = ref.pos.clone()
    pos[:, 0] += torch.tensor([0.2, 0.0, 0.0], dtype=torch.float64)
    out = tracking_reward(BodyState(pos, ref.rot, ref.linvel, ref.angvel), ref, RewardConfig())
    assert (out["r_root"][:, 0] < 0.7).all() and (out["r_root"][:, 1] > 0.999).all()
    assert (out["r_ig"] < 0.999).all()


def test_edge_weights_favour_close_pairs_and_sum_to_one(bank):
    ref = _state(bank, np.array([0]))
    w_self, w_cross = edge_weights(ref.pos, 0.5)
    torch.testing.assert_close(w_cross.sum(dim=(-1, -2)), torch.ones(1, 2))
    d = (ref.pos.flip(-3)[..., None, :, :] - ref.pos[..., :, None, :]).norm(dim=-1)
    flat_w, flat_d = w_cross.flatten(), d.flatten()
    assert flat_w[flat_d.argmin()] > flat_w[flat_d.argmax()]


def test_graph_reward_matches_the_equations_edge_by_edge(bank):
    """d_pos, d_vel of the supplement written out per edge: agent k's edges run from each of its
    bodies j to every body i of itself (self) and of the partner (cross); weights exp(-|p^ref|/sigma)
    normalised per group, the two groups averaged."""
    from interagent.tracking.rewards import interaction_graph_reward

    ref = _state(bank, np.array([5, 30]))
    g = torch.Generator().manual_seed(0)
    sim_pos = ref.pos + 0.05 * torch.randn(ref.pos.shape, generator=g, dtype=ref.pos.dtype)
    sim_vel = ref.linvel + 0.3 * torch.randn(ref.linvel.shape, generator=g, dtype=ref.pos.dtype)
    cfg = RewardConfig()
    got = interaction_graph_reward(sim_pos, sim_vel, ref.pos, ref.linvel, cfg)
    for n in range(2):
        for k in range(2):
            d = {}
            for name, sim, rf in (("pos", sim_pos, ref.pos), ("vel", sim_vel, ref.linvel)):
                total = 0.0
                for other in (k, 1 - k):  # self group, then cross group
                    w = np.array([[np.exp(-float((ref.pos[n, other, i] - ref.pos[n, k, j]).norm()) / cfg.sigma) for i in range(15)] for j in range(15)])
                    e = np.array([[float(((rf[n, other, i] - rf[n, k, j]) - (sim[n, other, i] - sim[n, k, j])).norm()) for i in range(15)] for j in range(15)])
                    total += 0.5 * float((w / w.sum() * e).sum())
                d[name] = total
            assert float(got["d_pos"][n, k]) == pytest.approx(d["pos"], rel=1e-5)
            assert float(got["d_vel"][n, k]) == pytest.approx(d["vel"], rel=1e-5)
            assert float(got["r_ig"][n, k]) == pytest.approx(np.exp(-cfg.lambda_pos * d["pos"] - cfg.lambda_vel * d["vel"]), rel=1e-5)


def test_gae_matches_a_hand_computation():
    r = torch.tensor([[1.0], [1.0], [1.0]])
    v = torch.tensor([[0.5], [0.5], [0.5]])
    nv = torch.tensor([[0.5], [0.5], [2.0]])
    term = torch.tensor([[0.0], [1.0], [0.0]])  # the second step ends in a fall
    done = term.clone()
    adv = gae(r, v, nv, term, done, gamma=0.9, lam=0.8)
    a2 = 1 + 0.9 * 2.0 - 0.5
    a1 = 1 - 0.5
    a0 = (1 + 0.9 * 0.5 - 0.5) + 0.9 * 0.8 * a1
    torch.testing.assert_close(adv[:, 0], torch.tensor([a0, a1, a2]))
    # A truncation (done, not terminated) bootstraps but does not carry the advantage back.
    adv = gae(r, v, nv, torch.zeros_like(term), done, gamma=0.9, lam=0.8)
    assert adv[1, 0] == pytest.approx(1 + 0.9 * 0.5 - 0.5)


def test_env_resets_to_the_reference_and_reports_episodes(bank):
    env = TrackingEnv(bank, EnvConfig(num_envs=4, random_start=False), seed=0)
    obs = env.observe()
    assert obs.shape == (4, 2, OBS_DIM) and torch.isfinite(obs).all()
    sim, ref = env.sim_state(), env.ref_state(0)
    torch.testing.assert_close(sim.pos, ref.pos, rtol=0, atol=1e-6)  # float32
    for _ in range(15):
        obs, reward, term, trunc, info = env.step(np.zeros((4, 2, 28)))
    assert reward.shape == (4, 2) and (reward > 0.3).all()  # PD on the reference stays close at first
    env.step(np.full((4, 2, 28), 30.0))  # absurd targets (clipped to the ranges) soon end episodes
    for _ in range(60):
        env.step(np.full((4, 2, 28), 30.0))
    eps = env.pop_finished()
    assert eps and any(e["failed"] for e in eps)


def test_env_is_deterministic(bank):
    outs = []
    for _ in range(2):
        env = TrackingEnv(bank, EnvConfig(num_envs=3), seed=5)
        rng = np.random.default_rng(0)
        for _ in range(10):
            obs, *_ = env.step(rng.normal(size=(3, 2, 28)))
        outs.append(obs)
    torch.testing.assert_close(outs[0], outs[1], rtol=0, atol=0)


def test_a_shove_moves_one_agents_pelvis_sideways_at_the_asked_speed(bank):
    env = TrackingEnv(bank, EnvConfig(num_envs=3, random_start=False, push_mps=(0.5, 0.5)), seed=0)
    before = env.qvel.copy()
    dv = env.shove(np.array([True, False, True]))
    after = env.qvel.copy()
    assert dv.shape == (2, 2, 3) and np.allclose(np.linalg.norm(dv, axis=-1).sum(1), 0.5) and (dv[..., 2] == 0).all()
    np.testing.assert_array_equal(after[1], before[1])  # the env not asked is untouched
    for k, e in enumerate((0, 2)):
        for a in range(2):
            np.testing.assert_allclose(after[e, env.qvel_idx[a][:3]] - before[e, env.qvel_idx[a][:3]], dv[k, a])
        np.testing.assert_array_equal(np.delete(after[e], env.qvel_idx[:, :3].ravel()), np.delete(before[e], env.qvel_idx[:, :3].ravel()))


def test_after_a_shove_the_drift_limit_is_the_shoves_for_its_grace_then_the_usual_one(bank):
    env = TrackingEnv(bank, EnvConfig(num_envs=2, threads=1, random_start=False, push_mps=(0.3, 0.3), push_drift=1.2, push_grace_s=0.2), seed=0)
    np.testing.assert_array_equal(env.drift_limit(), [0.5, 0.5])
    env.shove(np.array([True, False]))
    np.testing.assert_array_equal(env.drift_limit(), [1.2, 0.5])
    grace = round(0.2 / env._control_dt)
    for _ in range(grace):
        env.step(np.zeros((2, 2, 28)))
    np.testing.assert_array_equal(env.drift_limit(), [1.2, 0.5])  # still within its grace
    env.step(np.zeros((2, 2, 28)))
    np.testing.assert_array_equal(env.drift_limit(), [0.5, 0.5])
    env.shove(np.array([True, True]))
    env.reset_envs(np.array([0]))  # a new episode starts unshoved
    np.testing.assert_array_equal(env.drift_limit(), [0.5, 1.2])
    assert (TrackingEnv(bank, EnvConfig(num_envs=1, threads=1, max_drift=0.7), seed=0).drift_limit() == 0.7).all()  # default: max_drift
    with pytest.raises(ValueError, match="drift limit must be > 0"):
        EnvConfig(push_drift=0.0)


def test_the_recovery_reward_pays_upright_tall_and_still_and_replaces_tracking_within_a_shoves_grace(bank):
    from interagent.tracking.env import recovery_reward

    env = TrackingEnv(bank, EnvConfig(num_envs=2, threads=1, random_start=False), seed=0)
    ref = env.ref_state(0)
    np.testing.assert_allclose(recovery_reward(ref, ref).numpy(), 1.0, atol=1e-5)  # a still, upright pose
    lean = ref.pos.clone()
    lean[:, :, 1:, 0] += 0.3 * (lean[:, :, 1:, 2] - lean[:, :, :1, 2])  # every body above the pelvis leans forward
    moving = BodyState(lean, ref.rot, ref.linvel + torch.tensor([0.8, 0.0, 0.0]), ref.angvel)
    worse = recovery_reward(moving, ref).numpy()
    assert (worse < 0.7).all() and (worse > 0.1).all()
    shoved = TrackingEnv(bank, EnvConfig(num_envs=2, threads=1, random_start=False, push_rate=1e-9, recovery_reward=True), seed=0)
    plain = TrackingEnv(bank, EnvConfig(num_envs=2, threads=1, random_start=False), seed=0)
    shoved.shove(np.array([True, False]))
    plain.qvel[:] = shoved.qvel  # the same shove, the tracking reward
    plain.batch.forward()
    _, r, _, _, _ = shoved.step(np.zeros((2, 2, 28)))
    _, r0, _, _, _ = plain.step(np.zeros((2, 2, 28)))
    np.testing.assert_allclose(r[1].numpy(), r0[1].numpy(), atol=1e-6)  # not shoved: tracking as ever
    np.testing.assert_allclose(r[0].numpy(), recovery_reward(shoved.sim_state(), shoved.ref_state(0))[0].numpy(), atol=1e-5)


def test_a_standing_bank_holds_the_rest_pose_at_the_kinds_start_gaps():
    from interagent.metrics import pelvis_gap
    from interagent.motion.rest_pose import rest_qpos
    from interagent.tracking.reference import STANDING_VERSION, standing_bank

    bank, version = standing_bank(clips=4, seconds=1.0)
    assert version == STANDING_VERSION and bank.kinds == ["standing"] * 4 and (bank.length == 30).all()
    gaps = [pelvis_gap(bank.qpos[s]) for s in bank.start]
    np.testing.assert_allclose(gaps, np.linspace(0.6, 2.8, 4), atol=1e-3)  # pelvis_gap rounds to the millimetre
    np.testing.assert_allclose(bank.qpos[bank.start[1] : bank.start[1] + 30], np.repeat(rest_qpos(gaps[1])[None], 30, 0), atol=1e-9)
    np.testing.assert_allclose(bank.qvel, 0.0, atol=1e-9)


def test_a_settle_clip_leaves_a_pose_of_the_data_for_the_rest_pose_where_the_agents_stand(tiny_lib):
    from interagent.metrics import pelvis_gap
    from interagent.motion.library import MotionLibrary
    from interagent.plan_tracking import standing_reference
    from interagent.tracking.reference import SETTLE_VERSION, settle_bank, settle_clip

    clip = _clips(("wave",))[0]
    q = clip.qpos()
    frame = clip.num_frames // 2
    out = settle_clip(clip, frame, lead_s=0.5, blend_s=0.5, hold_s=1.0).qpos()
    assert len(out) == 16 + 15 + 30 and clip.kind == "wave"
    np.testing.assert_allclose(out[:16], q[frame - 15 : frame + 1], atol=1e-6)  # the clip's own motion up to the cut
    rest = standing_reference(q[frame][None].astype(np.float64))[0, 0]
    np.testing.assert_allclose(out[-30:], np.repeat(rest[None], 30, 0), atol=1e-5)  # then the rest pose, where each stood
    np.testing.assert_allclose(out[16:31, :, :2], np.repeat(q[frame][None, :, :2], 15, 0), atol=1e-6)  # the feet need not walk
    np.testing.assert_allclose(np.linalg.norm(out[..., 3:7], axis=-1), 1.0, atol=1e-5)
    steps = np.abs(np.diff(out[15:32, :, 7:], axis=0)).max(axis=0)  # the blend moves each hinge by even steps
    np.testing.assert_allclose(steps, np.abs(rest[:, 7:] - q[frame][:, 7:]) / 15, atol=1e-5)
    bank, version = settle_bank(clips=6, path=tiny_lib)
    lib = MotionLibrary.open(tiny_lib)
    n = bank.n_clips - 12  # a clip whose pair never stands 0.55 m apart (a hug) gives none
    assert version == SETTLE_VERSION and 4 <= n <= 6 and set(bank.kinds) == {"standing"}
    for c, f in (c.rsplit("_settle", 1) for c in bank.clip_ids[:n]):  # train clips only, cut where the pair has room
        assert c in lib.clip_ids("train") and pelvis_gap(lib.get(c).qpos()[int(f)]) >= 0.55
    assert bank.clip_ids[n:] == [f"standing_{i:02d}" for i in range(12)]


def test_shoves_come_at_their_rate_in_training_and_never_in_evaluation(bank, monkeypatch):
    shoved = []
    orig = TrackingEnv.shove
    monkeypatch.setattr(TrackingEnv, "shove", lambda self, which: shoved.append(int(which.sum())) or orig(self, which))
    env = TrackingEnv(bank, EnvConfig(num_envs=8, threads=1, push_rate=3.0, max_drift=10.0), seed=0)
    for _ in range(30):  # one simulated second of 8 pairs: about 3 x 8 shoves
        env.step(np.zeros((8, 2, 28)))
    assert len(shoved) == 30 and 12 <= sum(shoved) <= 40
    shoved.clear()
    TrackingEnv(bank, EnvConfig(num_envs=2, threads=1), seed=0).step(np.zeros((2, 2, 28)))
    assert not shoved  # off by default
    from interagent.tracking.evaluate import evaluate
    from interagent.tracking.policy import ActorCritic

    evaluate(ActorCritic(OBS_DIM, 28, hidden=(16,)), bank, EnvConfig(num_envs=2, threads=1, push_rate=3.0), clips=[0])
    assert not shoved
    with pytest.raises(ValueError, match="shoves need a rate >= 0"):
        EnvConfig(push_mps=(0.9, 0.3))


def _tiny_cfg(**kw) -> PPOConfig:
    return PPOConfig(env=EnvConfig(num_envs=8, threads=1), horizon=16, hidden=(64, 64), save_every=5, seed=1, **kw)


def test_short_ppo_run_improves_the_return(tmp_path):
    """Start from a policy that offsets every PD target by 0.125 rad: PPO must learn to track."""
    torch.manual_seed(0)
    bank = ReferenceBank.from_clips(_clips(("wave",)))
    cfg = PPOConfig(env=EnvConfig(num_envs=16, threads=1), horizon=32, hidden=(64, 64), epochs=4, minibatches=4,
                    lr=1e-3, init_log_std=-1.5, total_env_steps=16 * 32 * 40, save_every=1000, seed=1)  # fmt: skip
    trainer = Trainer(bank, cfg, tmp_path / "run")
    trainer.model.actor[-1].bias.data.fill_(0.5)
    trainer.run(log=lambda *_: None)
    rewards = [h["charts/reward"] for h in trainer.history]
    assert np.mean(rewards[-8:]) > np.mean(rewards[:8]) + 0.05, np.round(rewards, 3)


def test_critic_warmup_updates_the_value_function_only_then_both(tmp_path):
    bank = ReferenceBank.from_clips(_clips(("bow",)))
    trainer = Trainer(bank, _tiny_cfg(total_env_steps=8 * 16 * 2), tmp_path / "run")
    trainer.run(log=lambda *_: None)  # two ordinary iterations: Adam holds moments of the policy too
    policy = lambda: [p.detach().clone() for p in (*trainer.model.actor.parameters(), trainer.model.log_std)]  # noqa: E731
    critic = lambda: [p.detach().clone() for p in trainer.model.critic.parameters()]  # noqa: E731
    before_p, before_c = policy(), critic()
    trainer.critic_warmup(2)
    trainer.cfg = replace(trainer.cfg, total_env_steps=8 * 16 * 4, target_kl=0.01)
    lr = trainer.lr
    trainer.run(log=lambda *_: None)
    assert trainer.lr == lr  # the adaptive rate ignores the policy's zero KL while it is held
    assert [h["critic_only"] for h in trainer.history] == [False, False, True, True]
    for a, b in zip(before_p, policy()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert any(not torch.equal(a, b) for a, b in zip(before_c, critic()))
    trainer.cfg = replace(trainer.cfg, total_env_steps=8 * 16 * 5)
    trainer.run(log=lambda *_: None)  # the warm-up is over: the policy moves again
    assert trainer.history[-1]["critic_only"] is False
    assert any(not torch.equal(a, b) for a, b in zip(before_p, policy()))


def test_resume_continues_the_step_count_and_refuses_other_data(tmp_path):
    bank = ReferenceBank.from_clips(_clips(("bow",)))
    cfg = _tiny_cfg(total_env_steps=8 * 16 * 3)
    first = Trainer(bank, cfg, tmp_path / "run")
    first.run(log=lambda *_: None)
    assert first.env_steps == 8 * 16 * 3
    again = Trainer(bank, replace(cfg, total_env_steps=8 * 16 * 5), tmp_path / "run")
    assert again.iteration == 3 and again.env_steps == first.env_steps
    for a, b in zip(first.model.parameters(), again.model.parameters()):
        torch.testing.assert_close(a, b)
    again.set_lr(3e-5)  # a resumed run can take a new learning rate (track train --lr)
    again.run(log=lambda *_: None)
    assert again.iteration == 5 and again.env_steps == 8 * 16 * 5
    assert Trainer(bank, cfg, tmp_path / "run").lr == 3e-5
    with pytest.raises(checkpoint.CheckpointError, match="other clips"):
        Trainer(ReferenceBank.from_clips(_clips(("wave",))), cfg, tmp_path / "run")


def test_missing_and_wrong_checkpoints_are_refused(tmp_path):
    from interagent.tracking.policy import load_tracker

    with pytest.raises(FileNotFoundError, match="interagent track train"):
        load_tracker(str(tmp_path / "absent.safetensors"))
    checkpoint.save(tmp_path / "other.safetensors", {"x": torch.zeros(1)}, {"kind": "inter_dit"})
    with pytest.raises(checkpoint.CheckpointError, match="not a 'tracker'"):
        load_tracker(str(tmp_path / "other.safetensors"))
    (tmp_path / "junk.safetensors").write_bytes(b"not a checkpoint")
    (tmp_path / "junk.json").write_text('{"kind": "tracker"}')
    with pytest.raises(checkpoint.CheckpointError, match="corrupt"):
        load_tracker(str(tmp_path / "junk.safetensors"))


class _ZeroPolicy:
    """Asks for exactly the reference pose: the clean PD target is the next reference frame."""

    def act(self, obs, deterministic=True):
        return torch.zeros(obs.shape[:-1] + (28,))


def test_collection_records_noisy_states_with_clean_actions(bank):
    from interagent.sim.kinematics import skeleton
    from interagent.tracking.collect import CollectConfig, rollout_clips

    # The first 0.6 s of two clips: short enough for PD on the reference alone to stay up.
    clips = [MotionClip(c.clip_id, c.kind, c.texts, c.root_pos[:18], c.root_quat[:18], c.dof[:18]) for c in _clips(("wave", "bow"))]
    cfg = CollectConfig(rollouts=2, max_tries=4, noise=(0.5,), noise_rho=0.0, hold_until_s=0.0, envs=4)
    env_cfg = EnvConfig(num_envs=4, threads=1)
    noisy, tries = rollout_clips(_ZeroPolicy(), env_cfg, clips, cfg, seed=0)
    assert noisy, "no successful rollout"
    assert all(1 <= n <= 4 for n in tries.values())
    lo, hi = skeleton().dof_range.T
    ref = {c.clip_id: c for c in clips}
    for r in noisy:
        clip = ref[r["clip_id"]]
        t = len(r["qpos"])
        expected = np.clip(clip.dof[1 : t + 1].astype(np.float64), lo, hi)  # next reference frames
        expected = np.concatenate([expected, np.repeat(expected[-1:], t - len(expected), 0)])
        np.testing.assert_allclose(r["target"], expected, atol=1e-5)  # the clean action, not the noisy one
    clean, _ = rollout_clips(_ZeroPolicy(), env_cfg, clips, CollectConfig(rollouts=2, max_tries=4, noise=(0.0,), noise_rho=0.0, hold_until_s=0.0, envs=4), seed=0)
    a = next(r for r in noisy if r["rollout"] == 0)
    b = next(r for r in clean if r["clip_id"] == a["clip_id"] and r["rollout"] == 0)
    n = min(len(a["qpos"]), len(b["qpos"]))
    assert np.abs(a["qpos"][:n] - b["qpos"][:n]).max() > 1e-3  # the noise moved the recorded states
    np.testing.assert_array_equal(a["target"][:n], b["target"][:n])  # ... but not the actions


def test_noise_levels_are_used_in_turn_and_recorded(bank):
    from interagent.tracking.collect import CollectConfig, rollout_clips

    clips = [MotionClip(c.clip_id, c.kind, c.texts, c.root_pos[:18], c.root_quat[:18], c.dof[:18]) for c in _clips(("wave", "bow"))]
    cfg = CollectConfig(rollouts=2, max_tries=4, noise=(0.0, 0.3), noise_rho=0.9, hold_until_s=0.0, envs=4)
    out, _ = rollout_clips(_ZeroPolicy(), EnvConfig(num_envs=4, threads=1), clips, cfg, seed=0)
    for clip in clips:  # a clip's first two attempts: level 0, then level 1 (both succeed on these clips)
        assert sorted(r["noise"] for r in out if r["clip_id"] == clip.clip_id) == [0.0, 0.3]


def test_a_hold_extends_the_rollout_past_the_clip(bank):
    from interagent.tracking.collect import CollectConfig, rollout_clips, with_hold

    clip = MotionClip(*(lambda c: (c.clip_id, c.kind, c.texts, c.root_pos[:18], c.root_quat[:18], c.dof[:18]))(_clips(("wave",))[0]))
    held = with_hold(clip, 1.0)
    assert held.num_frames == 30 and held.params["hold_from_frame"] == 18
    np.testing.assert_array_equal(held.dof[18:], np.repeat(clip.dof[-1:], 12, 0))
    assert with_hold(clip, 0.5) is clip  # already that long
    cfg = CollectConfig(rollouts=1, max_tries=2, noise=(0.0,), hold_until_s=1.0, envs=2)
    out, _ = rollout_clips(_ZeroPolicy(), EnvConfig(num_envs=2, threads=1), [clip], cfg, seed=0)
    assert len(out[0]["qpos"]) == 29 and out[0]["hold_from_frame"] == 18  # 30 reference frames, 29 steps
    np.testing.assert_allclose(out[0]["target"][18:], np.repeat(clip.dof[-1:], 11, 0), atol=1e-5)  # it holds the last pose


def test_ar1_noise_keeps_unit_variance_with_the_asked_correlation():
    from interagent.tracking.collect import ar1_step

    rng = np.random.default_rng(0)
    x = rng.standard_normal(20000)
    xs = []
    for _ in range(40):
        x = ar1_step(x, 0.9, rng)
        xs.append(x)
    xs = np.stack(xs)
    assert abs(xs.std() - 1.0) < 0.02
    assert abs(np.mean(xs[1:] * xs[:-1]) - 0.9) < 0.02


def test_export_ships_the_policy_without_critic_or_optimiser(tmp_path, capsys):
    from interagent.cli import main
    from interagent.tracking.policy import load_tracker

    bank = ReferenceBank.from_clips(_clips(("bow",)))
    trainer = Trainer(bank, _tiny_cfg(total_env_steps=8 * 16), tmp_path / "run")
    trainer.run(log=lambda *_: None)
    (tmp_path / "q.json").write_text(json.dumps({"success_rate_test": 0.5}))
    out = tmp_path / "tracker.safetensors"
    assert main(["track", "export", "--run", str(tmp_path / "run"), "--out", str(out), "--quality", str(tmp_path / "q.json"), "--json"]) == 0
    capsys.readouterr()
    model, env_cfg, meta = load_tracker(str(out))
    assert meta["quality"]["success_rate_test"] == 0.5 and meta["env_steps"] == 8 * 16
    obs = torch.randn(3, 2, OBS_DIM)
    torch.testing.assert_close(model.act(obs, deterministic=True), trainer.model.act(obs, deterministic=True))
    assert out.stat().st_size < (tmp_path / "run" / "last.safetensors").stat().st_size / 2


def test_snapshots_of_a_run_export_as_one_averaged_policy(tmp_path, capsys):
    from interagent.cli import main
    from interagent.tracking.policy import KIND, load_tracker

    bank = ReferenceBank.from_clips(_clips(("bow",)))
    trainer = Trainer(bank, _tiny_cfg(total_env_steps=8 * 16 * 4, snapshot_every=2), tmp_path / "run")
    trainer.run(log=lambda *_: None)
    snaps = sorted((tmp_path / "run" / "snapshots").glob("*.safetensors"), key=lambda p: int(p.stem))
    assert [int(p.stem) for p in snaps] == [8 * 16 * 2, 8 * 16 * 4]  # named by env steps
    states = [checkpoint.load(p, KIND)[0] for p in snaps]
    assert not torch.equal(states[0]["model.actor.0.weight"], states[1]["model.actor.0.weight"])
    out = tmp_path / "avg.safetensors"
    assert main(["track", "export", "--run", str(snaps[1]), "--average", str(snaps[0]), "--out", str(out), "--json"]) == 0
    capsys.readouterr()
    model, _, meta = load_tracker(str(out))
    mean = (states[0]["model.actor.0.weight"] + states[1]["model.actor.0.weight"]) / 2
    torch.testing.assert_close(model.actor[0].weight.detach(), mean)
    assert meta["env_steps"] == 8 * 16 * 4 and meta["averaged_with"] == [str(snaps[0])]
    other = Trainer(bank, replace(_tiny_cfg(total_env_steps=8 * 16), hidden=(16,)), tmp_path / "other")
    other.run(log=lambda *_: None)
    assert main(["track", "export", "--run", str(snaps[1]), "--average", str(tmp_path / "other" / "last.safetensors"), "--out", str(out)]) == 2
    assert "snapshot 1 of the average holds a policy of another shape" in capsys.readouterr().err


def test_a_stored_config_rebuilds_exactly():
    from dataclasses import asdict

    from interagent.tracking.ppo import config_from_dict, jsonable

    cfg = PPOConfig(env=EnvConfig(num_envs=7, action_scale=0.3, curriculum_floor=0.05, push_rate=0.2, push_mps=(0.2, 0.7)), lr=1e-4, hidden=(32, 16))
    stored = json.loads(json.dumps(jsonable(asdict(cfg))))
    assert config_from_dict(stored) == cfg
    stored["env"]["velocity_lead"] = 0.0  # a setting of an older or newer version
    with pytest.raises(checkpoint.CheckpointError, match="env settings velocity_lead=0.0 are unknown"):
        config_from_dict(stored)


def test_every_shipped_tracker_config_rebuilds():
    """`track train --run` on a copy of a shipped run state (or `--init` of a shipped policy)
    reads these configs: a stale setting in them would stop the documented resume."""
    from pathlib import Path

    from interagent.tracking.ppo import config_from_dict

    metas = [json.loads(p.read_text()) for p in Path(__file__).parents[1].glob("checkpoints/**/*.json")]
    trackers = [m for m in metas if m.get("kind") == "tracker"]
    assert len(trackers) >= 4
    for meta in trackers:
        config_from_dict(meta["config"])


def test_warm_start_from_a_run_state_keeps_its_critic_and_curriculum(tmp_path):
    """`--init runs/x/last.safetensors`: the critic and, for the clips both banks hold by id,
    the failure rates carry over (a new clip starts at the prior rate), so the curriculum does
    not spend its first episodes relearning which clips fail."""
    clips = _clips(("bow", "wave"))
    first = Trainer(ReferenceBank.from_clips(clips), _tiny_cfg(total_env_steps=8 * 16), tmp_path / "run")
    first.run(log=lambda *_: None)
    first.env.fail_rate[:] = [0.9, 0.2]
    first.save()
    bank = ReferenceBank.from_clips([clips[1], *_clips(("hug",))])  # wave, and a clip it never saw
    fresh = Trainer(bank, _tiny_cfg(), tmp_path / "run2")
    prior = fresh.env.fail_rate[1]
    fresh.warm_start(tmp_path / "run" / "last.safetensors")
    np.testing.assert_array_equal(fresh.env.fail_rate, [0.2, prior])
    obs = torch.randn(2, 2, OBS_DIM)
    torch.testing.assert_close(fresh.model.value(obs), first.model.value(obs))


def test_warm_start_from_a_shipped_policy(tmp_path, capsys):
    from interagent.cli import main

    bank = ReferenceBank.from_clips(_clips(("bow",)))
    first = Trainer(bank, _tiny_cfg(total_env_steps=8 * 16), tmp_path / "run")
    first.run(log=lambda *_: None)
    assert main(["track", "export", "--run", str(tmp_path / "run"), "--out", str(tmp_path / "p.safetensors"), "--json"]) == 0
    capsys.readouterr()
    fresh = Trainer(bank, _tiny_cfg(total_env_steps=8 * 16), tmp_path / "run2")
    fresh.warm_start(tmp_path / "p.safetensors")
    obs = torch.randn(2, 2, OBS_DIM)
    torch.testing.assert_close(fresh.model.act(obs, deterministic=True), first.model.act(obs, deterministic=True))
    assert fresh.env_steps == first.env_steps and fresh.iteration == 0
    assert fresh.warm_start_from == {"path": str(tmp_path / "p.safetensors"), "env_steps": first.env_steps, "clips": 1, "before": None}
    fresh.save()  # the lineage stays with the run, for its export
    assert Trainer(bank, _tiny_cfg(), tmp_path / "run2").warm_start_from["env_steps"] == first.env_steps
    # a run on other clips of the same library (track train --kinds) starts from it too ...
    other = Trainer(ReferenceBank.from_clips(_clips(("wave",))), _tiny_cfg(), tmp_path / "run3")
    other.warm_start(tmp_path / "p.safetensors")
    torch.testing.assert_close(other.model.act(obs, deterministic=True), first.model.act(obs, deterministic=True))
    # ... but not a run on another version of the library
    checkpoint.save(tmp_path / "v0.safetensors", *_with_meta(tmp_path / "p.safetensors", data_version="v0"))
    with pytest.raises(checkpoint.CheckpointError, match="motion library 'v0'.*--init-other-library"):
        Trainer(bank, _tiny_cfg(), tmp_path / "run4", data_version="v1").warm_start(tmp_path / "v0.safetensors")
    # unless asked to fine-tune it onto the new library, which the lineage then records
    moved = Trainer(bank, _tiny_cfg(), tmp_path / "run5", data_version="v1")
    moved.warm_start(tmp_path / "v0.safetensors", other_library=True)
    torch.testing.assert_close(moved.model.act(obs, deterministic=True), first.model.act(obs, deterministic=True))
    assert moved.warm_start_from["data_version"] == "v0"


def _with_meta(path, **changes):
    from interagent.tracking.policy import KIND

    tensors, meta = checkpoint.load(path, KIND)
    return tensors, {**meta, **changes}


@pytest.fixture(scope="module")
def tiny_lib(tmp_path_factory):
    from interagent.motion.library import build_dataset

    return build_dataset(tmp_path_factory.mktemp("motions") / "v1", n_clips=3 * len(G.KINDS), seed=0, workers=1, progress=False)["path"]


def test_track_train_takes_some_kinds_only(tiny_lib):
    from interagent.tracking.reference import library_bank

    bank, version = library_bank("train", path=tiny_lib, kinds=["hug", "kick"])
    assert set(bank.kinds) == {"hug", "kick"} and version == f"v{G.GENERATOR_VERSION}"
    with pytest.raises(ValueError, match="no train clips of kind.*moonwalk"):
        library_bank("train", path=tiny_lib, kinds=["hug", "moonwalk"])


def test_a_resumed_run_takes_a_new_curriculum_floor_and_evaluates_on_the_asked_splits(tiny_lib, tmp_path, capsys):
    from interagent.cli import main
    from interagent.tracking.policy import KIND

    run = str(tmp_path / "run")
    args = ["track", "train", "--run", run, "--motions", tiny_lib, "--clips", "3", "--envs", "4", "--threads", "1", "--json"]
    assert main([*args, "--steps", "128"]) == 0
    assert checkpoint.load(tmp_path / "run" / "last.safetensors", KIND)[1]["config"]["env"]["curriculum_floor"] == 0.1
    assert main([*args, "--steps", "256", "--curriculum-floor", "0.05"]) == 0
    _, meta = checkpoint.load(tmp_path / "run" / "last.safetensors", KIND)
    assert meta["config"]["env"]["curriculum_floor"] == 0.05 and meta["env_steps"] == 256
    assert main([*args, "--steps", "384", "--push-rate", "0.5", "--push-mps", "0.2", "0.6", "--push-drift", "1.0"]) == 0  # shoves from here on
    env = checkpoint.load(tmp_path / "run" / "last.safetensors", KIND)[1]["config"]["env"]
    assert env["push_rate"] == 0.5 and env["push_mps"] == [0.2, 0.6] and env["push_drift"] == 1.0 and env["curriculum_floor"] == 0.05
    from interagent.tracking.ppo import tracker_trainer

    wider = tracker_trainer(run, 384, motions=tiny_lib, clips=3, envs=4, threads=1, action_std=0.3, say=lambda *_: None)
    assert wider.iteration > 0  # the resumed run, its action spread set from here on
    torch.testing.assert_close(wider.model.log_std.detach().exp(), torch.full_like(wider.model.log_std, 0.3))
    capsys.readouterr()
    with pytest.raises(ValueError, match="curriculum floor must be > 0"):
        EnvConfig(curriculum_floor=0.0)
    ev = ["track", "eval", "--checkpoint", f"{run}/last.safetensors", "--motions", tiny_lib, "--clips", "2", "--threads", "1", "--json"]
    assert main([*ev, "--splits", "val"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["clips_val"] == 2 and 0 <= out["success_rate_val"] <= 1 and "success_rate_train" not in out and out["env_steps"] == 384
    assert main(ev) == 0  # train and test by default, with the test MPJPE as the headline
    out = json.loads(capsys.readouterr().out)
    assert {"success_rate_train", "success_rate_test", "mpjpe_mm"} <= out.keys() and "clips_val" not in out
    assert main([*ev, "--splits", "train", "--kinds", "hug"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["success_by_kind_train"]) == set(out["tracked_by_kind_train"]) == {"hug"}
    assert 0 < out["tracked_by_kind_train"]["hug"] <= 1


def test_a_collection_of_some_kinds_rolls_out_their_clips_only(tiny_lib, tmp_path):
    from interagent import paths
    from interagent.tracking.collect import CollectConfig, collect

    cfg = CollectConfig(rollouts=1, max_tries=1, noise=(0.0,), hold_until_s=0.0, envs=2, clips_per_shard=8)
    tracker = paths.checkpoint_dir() / "tracker.safetensors"
    with pytest.raises(ValueError, match="no clips of kind moonwalk"):
        collect(tracker, tmp_path / "none", cfg, splits=("train",), motions=tiny_lib, kinds=["bow", "moonwalk"], progress=False)
    manifest = collect(tracker, tmp_path / "bows", cfg, splits=("train",), motions=tiny_lib, workers=1, kinds=["bow"], progress=False)
    assert set(manifest["kinds"]) == {"bow"} and manifest["only_kinds"] == ["bow"] and manifest["clips"] >= 1


def test_the_tracked_share_of_a_kind_is_how_far_its_episodes_got(bank):
    from interagent.tracking.evaluate import by_kind

    n = [int(bank.length[c]) - 1 for c in range(2)]  # the steps of a clip tracked to its end
    result = {"per_clip": {bank.clip_ids[0]: {"success": True, "length": n[0], "start": 0},
                           bank.clip_ids[1]: {"success": False, "length": n[1] // 4, "start": 0}}}  # fmt: skip
    kinds = by_kind(bank, result)  # the bank's first two clips: a handshake and a wave
    assert kinds["success"] == {"handshake": 1.0, "wave": 0.0} and kinds["tracked"]["handshake"] == 1.0
    assert kinds["tracked"]["wave"] == pytest.approx((n[1] // 4) / n[1], abs=1e-3)


def test_pairwise_distances_match_the_broadcast_norm():
    g = torch.Generator().manual_seed(0)
    x, y = torch.randn(4, 2, 15, 3, generator=g), torch.randn(4, 2, 15, 3, generator=g)
    want = (y[..., None, :, :] - x[..., :, None, :]).norm(dim=-1)
    torch.testing.assert_close(pairwise_distances(x, y), want)
    assert (pairwise_distances(x, x).diagonal(dim1=-2, dim2=-1) == 0).all()  # exact, no cancellation


def test_observing_some_envs_matches_observing_all(bank):
    env = TrackingEnv(bank, EnvConfig(num_envs=4), seed=1)
    for _ in range(3):
        env.step(np.zeros((4, 2, 28)))
    ids = np.array([3, 1])
    torch.testing.assert_close(env.observe(ids=ids), env.observe()[ids])


def test_observation_after_resets_is_a_fresh_one(bank):
    """A step that ends episodes returns the reset envs' first observations, from their new
    states, next to the others' (the step re-reads only the reset envs)."""
    env = TrackingEnv(bank, EnvConfig(num_envs=4, max_drift=0.0), seed=2)  # every step ends every episode
    rng = np.random.default_rng(0)
    obs, _, terminated, truncated, info = env.step(rng.standard_normal((4, 2, 28)))
    assert (terminated | truncated).all() and len(info["done_ids"]) == 4
    torch.testing.assert_close(obs, env.observe())
    env2 = TrackingEnv(bank, EnvConfig(num_envs=4), seed=2)
    obs, _, terminated, truncated, info = env2.step(np.zeros((4, 2, 28)))
    torch.testing.assert_close(obs, env2.observe())


def test_a_truncated_episode_reports_its_last_observation(bank):
    """The observation a truncated episode bootstraps from is its state at the end of its own
    clip, against that clip's reference: what observing it just before its reset gives."""
    env = TrackingEnv(bank, EnvConfig(num_envs=3, random_start=False, max_drift=10.0), seed=3)
    before_reset = {}
    reset = env.reset_envs

    def observe_then_reset(ids, clips=None):
        before_reset["ids"], before_reset["obs"] = ids.copy(), env.observe(ids=ids)
        reset(ids, clips)

    env.reset_envs = observe_then_reset
    for _ in range(400):
        obs, _, terminated, truncated, info = env.step(np.zeros((3, 2, 28)))
        if truncated.any():
            break
    assert truncated.any(), "no clip reached its end"
    trunc = info["trunc_ids"]
    assert (trunc == np.flatnonzero(truncated)).all()
    rows = np.searchsorted(before_reset["ids"], trunc)
    torch.testing.assert_close(info["final_obs"], before_reset["obs"][rows])
    torch.testing.assert_close(obs, env.observe())


def test_the_compiled_env_steps_like_the_eager_one(bank):
    """torch.compile fuses the state reading, observation and reward; episodes, observations
    (also the truncated ones' last ones) and rewards stay those of the op-by-op env."""
    import shutil

    if not (shutil.which("g++") or shutil.which("c++")):
        pytest.skip("no C++ compiler for torch.compile")
    cfg = EnvConfig(num_envs=3, max_drift=0.15, threads=1)
    eager, fused = TrackingEnv(bank, replace(cfg, compile=False), seed=4), TrackingEnv(bank, cfg, seed=4)
    rng = np.random.default_rng(1)
    ended = truncated_seen = 0
    for _ in range(60):
        action = 0.5 * rng.standard_normal((3, 2, 28))
        (o0, r0, te0, tr0, i0), (o1, r1, te1, tr1, i1) = eager.step(action), fused.step(action)
        assert (te0 == te1).all() and (tr0 == tr1).all()
        torch.testing.assert_close(o1, o0, rtol=0, atol=1e-5)
        torch.testing.assert_close(r1, r0, rtol=0, atol=1e-6)
        if "final_obs" in i0:
            torch.testing.assert_close(i1["final_obs"], i0["final_obs"], rtol=0, atol=1e-5)
            truncated_seen += 1
        ended += int((te0 | tr0).sum())
    assert ended > 3 and truncated_seen > 0  # resets and bootstrap rows were compared too
    assert not any(k.failed for k in fused._kernels), "torch.compile fell back to eager"


def test_without_a_compiler_the_env_warns_and_runs_eagerly(bank, monkeypatch):
    def no_compiler(fn, **kw):
        def broken(*args):
            raise RuntimeError("no C++ compiler")

        return broken

    monkeypatch.setattr(torch, "compile", no_compiler)
    env = TrackingEnv(bank, EnvConfig(num_envs=2, threads=1), seed=0)
    with pytest.warns(RuntimeWarning, match="torch.compile failed"):
        obs, *_ = env.step(np.zeros((2, 2, 28)))
    assert obs.shape == (2, 2, OBS_DIM) and torch.isfinite(obs).all()
    assert all(k.failed for k in env._kernels)


def test_a_blown_up_simulation_ends_its_episode_with_finite_numbers(bank):
    """A blow-up (here non-finite velocities, which MuJoCo answers by resetting that simulation
    to the model's default pose) ends its episode, flagged unstable, with reward 0; the
    observation returned (after its reset) is finite, and the other envs go on."""
    env = TrackingEnv(bank, EnvConfig(num_envs=3, threads=1, max_drift=10.0), seed=6)
    env.step(np.zeros((3, 2, 28)))
    env.pop_finished()
    qvel = env.qvel.copy()
    qvel[1, :] = np.nan
    env.qvel[:] = qvel
    obs, reward, terminated, truncated, info = env.step(np.zeros((3, 2, 28)))
    assert list(info["unstable_ids"]) == [1] and terminated[1] and not terminated[[0, 2]].any()
    assert (reward[1] == 0).all() and (reward[[0, 2]] > 0).all()
    assert torch.isfinite(obs).all()
    assert [e["unstable"] for e in env.pop_finished()] == [True]


def test_collection_defaults_to_the_library_its_tracker_learnt(tmp_path, monkeypatch):
    from interagent.motion.library import build_dataset
    from interagent.tracking.collect import tracker_library
    from interagent.tracking.policy import KIND

    monkeypatch.setenv("INTERAGENT_DATA", str(tmp_path))
    newest = f"v{G.GENERATOR_VERSION}"
    for v in (1, G.GENERATOR_VERSION):
        build_dataset(tmp_path / "motions" / f"v{v}", n_clips=len(G.KINDS), seed=0, workers=1, progress=False, version=v)
    ckpt = tmp_path / "t.safetensors"
    for version, expected in (("v1", "v1"), ("", newest)):  # no version recorded: the newest library
        checkpoint.save(ckpt, {"x": torch.zeros(1)}, {"kind": KIND, "data_version": version})
        assert tracker_library(ckpt).path == tmp_path / "motions" / expected
    checkpoint.save(ckpt, {"x": torch.zeros(1)}, {"kind": KIND, "data_version": "v9"})
    with pytest.raises(FileNotFoundError, match="no motion library v9.*motions build --version 9"):
        tracker_library(ckpt)


def test_closed_loop_data_labels_every_state_with_the_trackers_action(bank, tmp_path):
    """DAgger: Inter-DiT drives in turns with the tracker; every recorded frame still holds
    the tracker's clean target in the state the pair is in, and `driver` says who acted."""
    from test_control import save_tiny_checkpoint

    from interagent.sim.kinematics import skeleton
    from interagent.tracking.collect import CollectConfig, rollout_clips

    save_tiny_checkpoint(tmp_path / "driver.safetensors")
    clips = [MotionClip(c.clip_id, c.kind, c.texts, c.root_pos[:18], c.root_quat[:18], c.dof[:18]) for c in _clips(("wave", "bow"))]
    cfg = CollectConfig(rollouts=2, max_tries=6, noise=(0.0,), noise_rho=0.0, hold_until_s=0.0, envs=4, driver=str(tmp_path / "driver.safetensors"),
                        drive_s=(0.1, 0.2))  # fmt: skip
    out, _ = rollout_clips(_ZeroPolicy(), EnvConfig(num_envs=4, threads=1), clips, cfg, seed=0)
    assert out, "no kept rollout"
    lo, hi = skeleton().dof_range.T
    ref = {c.clip_id: c for c in clips}
    driven = np.concatenate([r["driver"] for r in out])
    assert 0 < driven.mean() < 1  # both drove
    for r in out:
        t = len(r["qpos"])
        expected = np.clip(ref[r["clip_id"]].dof[1 : t + 1].astype(np.float64), lo, hi)
        expected = np.concatenate([expected, np.repeat(expected[-1:], t - len(expected), 0)])
        np.testing.assert_allclose(r["target"], expected, atol=1e-5)  # the tracker's label, whoever drove
    plain, _ = rollout_clips(_ZeroPolicy(), EnvConfig(num_envs=4, threads=1), clips, replace(cfg, driver=""), seed=0)
    a = next(r for r in out if r["driver"][:6].any())
    b = next(r for r in plain if r["clip_id"] == a["clip_id"])
    first = int(np.flatnonzero(a["driver"])[0])
    assert np.abs(a["qpos"][first + 1 : first + 4] - b["qpos"][first + 1 : first + 4]).max() > 1e-4  # Inter-DiT's actions moved the pair
    assert not any(r["driver"].any() for r in plain)


def test_a_driver_first_collection_opens_every_rollout_with_the_drivers_turn(bank, tmp_path):
    """`driver_first`: every attempt starts with Inter-DiT's turn (where the closed loop's onset
    is); without it some start with the tracker's."""
    from test_control import save_tiny_checkpoint

    from interagent.tracking.collect import CollectConfig, rollout_clips

    save_tiny_checkpoint(tmp_path / "driver.safetensors")
    clips = [MotionClip(c.clip_id, c.kind, c.texts, c.root_pos[:12], c.root_quat[:12], c.dof[:12]) for c in _clips(("wave", "bow"))]
    cfg = CollectConfig(rollouts=3, max_tries=6, noise=(0.0,), noise_rho=0.0, hold_until_s=0.0, envs=6, driver=str(tmp_path / "driver.safetensors"),
                        drive_s=(0.1, 0.1))  # fmt: skip
    mixed, _ = rollout_clips(_ZeroPolicy(), EnvConfig(num_envs=6, threads=1), clips, cfg, seed=0)
    first, _ = rollout_clips(_ZeroPolicy(), EnvConfig(num_envs=6, threads=1), clips, replace(cfg, driver_first=True), seed=0)
    assert first and all(r["driver"][0] for r in first)
    assert mixed and not all(r["driver"][0] for r in mixed)


def test_a_driven_attempt_that_fails_keeps_its_prefix(bank, tmp_path):
    """With failed_prefix_s, a failed driven attempt is kept up to that long before it failed,
    marked failed, labelled like any other; without a driver nothing of a failure is kept."""
    from test_control import save_tiny_checkpoint

    from interagent.tracking.collect import MIN_PREFIX_S, CollectConfig, rollout_clips

    save_tiny_checkpoint(tmp_path / "driver.safetensors")
    clips = _clips(("wave", "bow"))
    cfg = CollectConfig(rollouts=1, max_tries=2, noise=(0.0,), noise_rho=0.0, hold_until_s=0.0, envs=2, driver=str(tmp_path / "driver.safetensors"),
                        drive_s=(2.0, 2.0))  # fmt: skip
    env_cfg = EnvConfig(num_envs=2, threads=1, max_drift=0.2)  # a strict limit: the tiny driver soon takes the pair off the reference
    none, _ = rollout_clips(_ZeroPolicy(), env_cfg, clips, cfg, seed=0)
    out, _ = rollout_clips(_ZeroPolicy(), env_cfg, clips, replace(cfg, failed_prefix_s=0.5), seed=0)
    failed = [r for r in out if r["failed"]]
    assert failed and len(out) - len(failed) == len(none) and not any(r["failed"] for r in none)
    for r in failed:
        assert len(r["qpos"]) >= MIN_PREFIX_S * 30 and len(r["driver"]) == len(r["qpos"]) == len(r["target"])
    plain, _ = rollout_clips(_ZeroPolicy(), env_cfg, clips, replace(cfg, driver="", failed_prefix_s=0.5), seed=0)
    assert not any(r["failed"] for r in plain)


def test_a_pushed_rollout_records_the_shove_and_the_recovery(bank):
    from interagent.tracking.collect import CollectConfig, rollout_clips

    clips = [MotionClip(c.clip_id, c.kind, c.texts, c.root_pos[:18], c.root_quat[:18], c.dof[:18]) for c in _clips(("wave", "bow"))]
    cfg = CollectConfig(rollouts=1, max_tries=4, noise=(0.0,), noise_rho=0.0, hold_until_s=6.5, envs=2, push_share=1.0, push_mps=(0.3, 0.3))
    out, _ = rollout_clips(_ZeroPolicy(), EnvConfig(num_envs=2, threads=1), clips, cfg, seed=0)
    assert out, "no kept rollout"
    for r in out:
        frame, agent, *v = r["push"]
        assert 30 <= frame <= 180 and np.linalg.norm(v) == pytest.approx(0.3, abs=1e-3)
        jump = r["qvel"][frame + 1, agent, :2] - r["qvel"][frame, agent, :2]
        assert np.dot(jump, v[:2]) / 0.3 > 0.2  # the pelvis took the shove


def test_the_balance_probe_shoves_both_agents_along_their_heading_and_reports_the_fastest_survived():
    from interagent import paths
    from interagent.tracking.balance import balance_probe, shove_velocities

    back = shove_velocities("backward", 0.5)  # agent 0 faces +x, agent 1 -x: away from each other
    np.testing.assert_allclose(back[0], [-0.5, 0, 0])
    np.testing.assert_allclose(back[1], [0.5, 0, 0])
    np.testing.assert_allclose(shove_velocities("sideways", 1.0)[1], [0, -1.0, 0])
    with pytest.raises(ValueError, match="upward"):
        shove_velocities("upward", 1.0)
    res = balance_probe(paths.checkpoint_dir() / "tracker.safetensors", speeds=(0.1, 2.5), directions=("sideways",), after_s=2.0)
    rows = res["directions"]["sideways"]["shoves"]
    assert [r["fell"] for r in rows] == [False, True] and rows[1]["fell_at_s"] > 1.0  # the shove comes at 1 s
    assert res["directions"]["sideways"]["survived_mps"] == 0.1
    again = balance_probe(paths.checkpoint_dir() / "tracker.safetensors", speeds=(0.1, 2.5), directions=("sideways",), after_s=2.0)
    assert again == res


def test_a_blended_driver_drives_its_turns_with_the_legs_pulled_towards_the_trackers(bank, tmp_path):
    """The closed-loop data of the blended execution: the same labels (the tracker's clean
    targets), other states than the actions driver's."""
    from test_control import save_tiny_checkpoint

    from interagent.tracking.collect import CollectConfig, rollout_clips

    save_tiny_checkpoint(tmp_path / "driver.safetensors")  # no tracker beside it: the shipped one follows
    clips = [MotionClip(c.clip_id, c.kind, c.texts, c.root_pos[:18], c.root_quat[:18], c.dof[:18]) for c in _clips(("wave",))]
    cfg = CollectConfig(rollouts=1, max_tries=2, noise=(0.0,), noise_rho=0.0, hold_until_s=0.0, envs=2, driver=str(tmp_path / "driver.safetensors"),
                        drive_s=(0.3, 0.3))  # fmt: skip
    plain, _ = rollout_clips(_ZeroPolicy(), EnvConfig(num_envs=2, threads=1), clips, cfg, seed=0)
    blended, _ = rollout_clips(_ZeroPolicy(), EnvConfig(num_envs=2, threads=1), clips, replace(cfg, driver_execution="blended", driver_follow_share=0.5), seed=0)
    a, b = plain[0], blended[0]
    np.testing.assert_array_equal(a["driver"], b["driver"])  # the same turns
    first = int(np.flatnonzero(a["driver"])[0])
    np.testing.assert_allclose(a["target"][: first + 3], b["target"][: first + 3], atol=1e-5)  # the tracker's labels, as the clip asks
    assert np.abs(a["qpos"][first + 2 : first + 6] - b["qpos"][first + 2 : first + 6]).max() > 1e-5  # the legs' blend moved the pair otherwise
    with pytest.raises(ValueError, match="unknown execution"):
        rollout_clips(_ZeroPolicy(), EnvConfig(num_envs=2, threads=1), clips, replace(cfg, driver_execution="both"), seed=0)


def test_a_warped_reference_waits_for_a_pair_that_lags_behind_its_clip():
    """`TrackingEnv.warp`: the reference of a pair held where it starts advances 0 frames while
    its clip walks away, a pair on its clip's path advances one frame a step as without the
    warp, and an episode lasts no longer than its clip's frames either way."""
    from interagent.tracking.env import TrackingEnv

    clips = _clips(("approach", "bow"))
    env = TrackingEnv(ReferenceBank.from_clips(clips), EnvConfig(num_envs=3, threads=1, random_start=False, max_drift=10.0), seed=0)
    env.reset_envs(np.arange(3), clips=np.array([0, 0, 1]))  # an approach, held still and not; a bow, warped
    env.warp[:] = [True, False, True]
    start = env.qpos[0][env.qpos_idx[:, :2]].copy()
    zero = np.zeros((3, 2, 28))
    for _ in range(20):
        env.step(zero)
        q = env.qpos[0]
        q[env.qpos_idx[:, :2]] = start  # agent roots pinned where they started: the clip walks on without them
        env.qpos[0] = q
        env.qvel[0] = 0.0
    assert env.t[0] <= 8 and env.t[1] == 20  # the held pair's clip waited, the unwarped one did not
    assert env.t[2] == 20  # the bow's pelvises stay where its clip has them: one frame a step
    length = int(env.bank.length[0])
    ended = False
    for _ in range(length):
        _, _, term, trunc, info = env.step(zero)
        q = env.qpos[0]
        q[env.qpos_idx[:, :2]] = start
        env.qpos[0] = q
        if 0 in info.get("done_ids", []):
            ended = True
            break
    assert ended  # within its clip's own number of frames


def test_a_warped_collection_warps_the_driven_attempts_only(bank, tmp_path):
    from test_control import save_tiny_checkpoint

    from interagent.tracking.collect import CollectConfig, _Collection

    save_tiny_checkpoint(tmp_path / "driver.safetensors")
    clips = [MotionClip(c.clip_id, c.kind, c.texts, c.root_pos[:18], c.root_quat[:18], c.dof[:18]) for c in _clips(("approach",))]
    cfg = CollectConfig(rollouts=1, max_tries=2, noise=(0.0,), noise_rho=0.0, hold_until_s=0.0, envs=2, drive_s=(0.3, 0.3), warp=True)
    plain = _Collection(_ZeroPolicy(), EnvConfig(num_envs=2, threads=1), clips, cfg, seed=0)
    plain.run()
    assert not plain.env.warp.any()  # the tracker alone: its clips keep their clock
    driven = _Collection(_ZeroPolicy(), EnvConfig(num_envs=2, threads=1), clips, replace(cfg, driver=str(tmp_path / "driver.safetensors")), seed=0)
    seen = []
    step = driven.env.step

    def watched(action):
        seen.append((driven.env.warp.copy(), driven.driving & (driven.slot >= 0)))
        return step(action)

    driven.env.step = watched
    out, _ = driven.run()
    assert all(np.array_equal(w, d) for w, d in seen) and any(w.any() for w, _ in seen)  # warped while, and only while, driven
    assert out and all(len(r["qpos"]) <= 18 for r in out)  # no longer than the clip
