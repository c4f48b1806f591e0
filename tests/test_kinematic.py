"""InterGen++ (baselines.kinematic): the motion codec, the two weight-sharing denoisers, training
that overfits a tiny set and resumes, and the generated clip followed by the tracker."""

import numpy as np
import pytest
import torch
from test_baselines import TinyLibrary

from interagent.baselines import INTERGEN
from interagent.baselines.kinematic import (
    FEATURES,
    ClipGenerator,
    InterGenDenoiser,
    KinematicConfig,
    KinematicTrainConfig,
    MotionCodec,
    canonical,
    train,
)
from interagent.baselines.retrieval import TrackedClipController
from interagent.tracking.env import EnvConfig
from interagent.tracking.policy import ActorCritic

torch.set_num_threads(1)
TINY = KinematicConfig(frames=24, stride=3, depth=1, width=32, heads=2, text_dim=384)


class _Text:
    """Unit-norm rows, one per text, as the real encoders give."""

    name, dim = "fake", 384

    def encode(self, texts):
        rows = [torch.randn(384, generator=torch.Generator().manual_seed(sum(map(ord, t)))) for t in texts]
        return torch.nn.functional.normalize(torch.stack(rows), dim=-1)


@pytest.fixture(scope="module")
def lib():
    return TinyLibrary()


def test_the_codec_round_trips_a_clip_in_its_canonical_frame(lib):
    clip = lib.get("handshake_0")
    codec = MotionCodec(80, 2)  # 160 frames at 30 Hz, more than the clip's 148
    raw = codec.fit([clip])
    assert raw.shape == (1, 2, 80, FEATURES)
    back = codec.decode(codec.encode(raw[0]))
    c = canonical(clip)
    n = min(back.num_frames, c.num_frames)
    np.testing.assert_allclose(back.root_pos[:n:2], c.root_pos[:n:2], atol=1e-5)  # the model's frames exactly
    np.testing.assert_allclose(back.dof[:n:2], c.dof[:n:2], atol=1e-5)
    np.testing.assert_allclose(back.dof[:n], c.dof[:n], atol=0.1)  # between them, linear in time (15 Hz)
    first = back.root_pos[0, :, :2]
    np.testing.assert_allclose(first.mean(0), 0.0, atol=1e-5)
    assert abs(first[1, 1] - first[0, 1]) < 1e-5 and first[1, 0] > first[0, 0]  # agent 0 -> agent 1 along +x
    q = back.root_quat
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)
    assert back.num_frames == 159 and np.allclose(back.dof[-1], c.dof[-1], atol=1e-5)  # past the clip's end its last frame holds


def test_the_agents_share_the_denoiser_and_swapping_them_swaps_the_outputs():
    torch.manual_seed(0)
    model = InterGenDenoiser(TINY).eval()
    for p in model.parameters():  # give the zero-initialised layers weights
        if p.abs().sum() == 0 and p.dim() > 1:
            torch.nn.init.normal_(p, std=0.05)
    x = {"m": torch.randn(2, 2, TINY.frames, FEATURES)}
    t, text = torch.tensor([5, 700]), torch.randn(2, 384)
    out = model(x, t, text)["m"]
    swapped = model({"m": x["m"].flip(1)}, t, text)["m"]
    torch.testing.assert_close(swapped, out.flip(1), rtol=1e-5, atol=1e-5)
    x2 = x["m"].clone()
    x2[:, 1] += 1.0
    assert (model({"m": x2}, t, text)["m"][:, 0] - out[:, 0]).abs().max() > 1e-4  # agent 0 reads agent 1


def test_training_overfits_a_tiny_set_resumes_and_the_generator_drives_the_pair(lib, tmp_path):
    run = tmp_path / "run"
    cfg = KinematicTrainConfig(iterations=300, batch=8, lr=2e-3, warmup=10, save_every=150)
    losses = []
    train(lib, _Text(), run, TINY, cfg, log=losses.append)
    from interagent import checkpoint

    tensors, meta = checkpoint.load(run / "last.safetensors", INTERGEN)
    assert meta["step"] == 300 and meta["data"]["clips"] == 3
    gen = ClipGenerator.from_checkpoint(run / "last.safetensors", encoder=_Text(), guidance=1.0, steps=10)
    # Overfitted: a training text's motion is near its clip (normalised units, either agent order:
    # the agents are swapped in training), far nearer than another clip's.
    x = gen.sample(["two people hug."], seed=0)[0]
    codec = MotionCodec(TINY.frames, TINY.stride, gen.codec.norm)

    def dist(clip_id):
        m = codec.encode(codec.raw(lib.get(clip_id)))
        return min((x - m).pow(2).mean().item(), (x - m.flip(0)).pow(2).mean().item())

    assert dist("hug_0") < 0.5 * dist("wave_0")
    clip, record = gen.clip_for("two people hug.", seed=3)
    again, _ = gen.clip_for("two people hug.", seed=3)
    np.testing.assert_array_equal(clip.dof, again.dof)
    assert record == {"generated": INTERGEN, "seed": 3, "guidance": 1.0} and clip.num_frames == TINY.stride * (TINY.frames - 1) + 1
    train(lib, _Text(), run, TINY, KinematicTrainConfig(iterations=310, batch=8, lr=2e-3, warmup=10, save_every=60), log=losses.append)
    assert checkpoint.load(run / "last.safetensors", INTERGEN)[1]["step"] == 310  # resumed, not restarted
    train(lib, _Text(), run, TINY, KinematicTrainConfig(iterations=310, batch=8, lr=2e-3, warmup=10, save_every=60), log=losses.append)
    assert checkpoint.load(run / "last.safetensors", INTERGEN)[1]["step"] == 310 and losses[-1].startswith("intergen: step 310")  # a finished run: nothing to do
    c = TrackedClipController(ActorCritic().eval(), EnvConfig(), gen, seed=3)
    c.set_prompt("two people hug.")
    np.testing.assert_allclose(c.world.get_qpos(), clip.qpos()[0], atol=1e-6)  # the pair starts where the generated motion starts
    for _ in range(4):
        info = c.step()
    assert not info.unstable and c.followed[0]["generated"] == INTERGEN and c.episode.meta["variant"] == INTERGEN


@pytest.mark.slow
def test_the_shipped_tracker_follows_a_motion_through_the_codec(lib):
    """What the tracker gets from InterGen++ (a decoded 10-Hz motion) it follows as it follows a clip."""
    from interagent import paths
    from interagent.evaluation.interaction import acted_out
    from interagent.sim.kinematics import forward
    from interagent.tracking.policy import load_tracker

    clip = lib.get("handshake_0")
    codec = MotionCodec(88, 3)
    decoded = codec.decode(codec.encode(codec.fit([clip])[0]), texts=clip.texts)

    class Source:
        name = INTERGEN

        def clip_for(self, prompt, seed=0):
            return decoded, {"generated": INTERGEN}

    tracker, env_cfg, _ = load_tracker(paths.checkpoint_dir() / "tracker.safetensors")
    c = TrackedClipController(tracker, env_cfg, Source())
    c.set_prompt("two people shake hands.")
    for _ in range(clip.num_frames + 30):
        info = c.step()
        assert not (info.fell[0] or info.fell[1] or info.unstable)
    sim = forward(np.asarray(c.episode.qpos), np.asarray(c.episode.qvel)).pos.numpy()
    assert acted_out("handshake", sim)


def _untrained_generator(lib) -> ClipGenerator:
    torch.manual_seed(0)
    codec = MotionCodec(TINY.frames, TINY.stride)
    codec.fit([lib.get(c) for c in lib.clip_ids()])
    return ClipGenerator(InterGenDenoiser(TINY), codec.norm, _Text(), guidance=1.0, steps=3)


def test_a_closd_plan_starts_with_the_simulated_past_in_the_world_frame(lib):
    from interagent.motion.rest_pose import rest_pair_qpos

    gen = _untrained_generator(lib)
    past = np.repeat(rest_pair_qpos(1.3)[None], 13, 0).astype(np.float64)
    past[:, :, 0] += np.linspace(0, 0.3, 13)[:, None] + 2.0  # the pair walks along +x, away from the origin
    past[:, :, 1] -= 1.5
    past[:, 0, 7:] += np.linspace(0, 0.2, 13)[:, None]  # agent 0 bends every joint a little
    plan = gen.plan("two people hug.", 0, past)
    q = plan.qpos()
    known = [3 * k for k in range(5)]  # the model frames the 13 past frames cover: 0, 3, 6, 9, 12
    np.testing.assert_allclose(q[known][..., :3], past[known][..., :3], atol=1e-4)  # inpainted, and back in the world frame
    np.testing.assert_allclose(q[known][..., 7:], past[known][..., 7:], atol=1e-4)
    dots = np.abs((q[known][..., 3:7] * past[known][..., 3:7]).sum(-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-4)  # the same rotations, up to the quaternion's sign
    assert plan.num_frames == TINY.stride * (TINY.frames - 1) + 1 and np.isfinite(q).all()


def test_the_closd_controller_replans_from_the_simulation_as_it_goes(lib):
    from interagent.baselines import CLOSD, tracked_controller
    from interagent.baselines.closd import CLoSDController

    gen = _untrained_generator(lib)
    c = CLoSDController(ActorCritic().eval(), EnvConfig(), gen, replan_s=4 / 30, seed=2)
    c.set_prompt("two people hug.")
    plans = []
    for _ in range(9):
        info = c.step()
        plans.append("plan_s" in info.timings)
    assert plans == [False, False, False, False, True, False, False, False, True]  # at frames 4 and 8 of the prompt
    assert c.replans == 2 and c.followed[-1]["replans"] == 2 and c.episode.meta["variant"] == CLOSD and not info.unstable
    assert len(c.past()) == 10  # the prompt's first state and the 9 steps since
    with pytest.raises(ValueError, match="pinned"):
        c.pin(0)
    with pytest.raises(ValueError, match="replan_s"):
        CLoSDController(ActorCritic().eval(), EnvConfig(), gen, replan_s=0)
    parts = (ActorCritic().eval(), EnvConfig(), gen, {})
    assert type(tracked_controller(CLOSD, ".", parts=parts)) is CLoSDController
    assert type(tracked_controller(INTERGEN, ".", parts=parts)) is TrackedClipController


def test_smoothing_in_time_keeps_a_held_pose_and_takes_out_jitter():
    from interagent.baselines.kinematic import smoothed_in_time

    rng = np.random.default_rng(0)
    held = np.ones((40, 2, 5))
    np.testing.assert_allclose(smoothed_in_time(held, 3.0), held)  # the ends repeated: a held pose stays
    jitter = np.cumsum(np.full((90, 1), 0.01), 0) + rng.normal(0, 0.05, (90, 1))
    smooth = smoothed_in_time(jitter, 3.0)
    assert np.abs(np.diff(smooth, axis=0)).max() < 0.3 * np.abs(np.diff(jitter, axis=0)).max()
    assert np.abs(smooth[10:-10] - jitter[10:-10]).mean() < 0.05  # it follows the motion
    assert smoothed_in_time(jitter, 0.0) is jitter


def test_export_stores_the_smoothing_and_a_run_file_drives_the_baseline(lib, tmp_path):
    from interagent import checkpoint
    from interagent.baselines import CLOSD, load_baseline_parts
    from interagent.baselines.kinematic import _save, export

    gen = _untrained_generator(lib)
    _save(tmp_path / "last.safetensors", gen.model, gen.codec.norm, TINY, 5, KinematicTrainConfig(), {"clips": 3})
    export(tmp_path / "last.safetensors", tmp_path / "g.safetensors", smooth_s=0.2)
    meta = checkpoint.load(tmp_path / "g.safetensors", INTERGEN)[1]
    assert meta["model_config"]["smooth_s"] == 0.2 and meta["model_config"]["guidance"] == TINY.guidance
    assert ClipGenerator.from_checkpoint(tmp_path / "g.safetensors", encoder=_Text()).codec.smooth_s == 0.2
    with pytest.raises(FileNotFoundError, match="tracker.safetensors"):  # the tracker still comes from the folder
        load_baseline_parts(CLOSD, tmp_path / "nowhere", encoder=_Text(), generator=tmp_path / "g.safetensors")
    with pytest.raises(ValueError, match="no generator"):
        load_baseline_parts("retrieval", tmp_path, generator=tmp_path / "g.safetensors")
