"""Retrieval + tracker: the nearest text's clip, re-anchored where the pair stands, followed
by the shipped tracker in simulation; run as a controller by `generate`, `dit eval` and the
studio, and refusing reactive mode by name."""

import numpy as np
import pytest
import torch
from test_control import _Text

from interagent.baselines import RETRIEVAL
from interagent.baselines.retrieval import ClipRetriever, TrackedClipController, anchored
from interagent.batched_control import Job
from interagent.motion import generator as G
from interagent.sim.kinematics import forward
from interagent.tracking.env import EnvConfig
from interagent.tracking.policy import ActorCritic, load_tracker

torch.set_num_threads(1)


class TinyLibrary:
    """Three generated clips with their texts, split 'train'."""

    def __init__(self):
        rng = np.random.default_rng(0)
        spec = {"handshake_0": ("handshake", ["two people shake hands.", "they greet with a handshake."]),
                "hug_0": ("hug", ["two people hug.", "they embrace."]), "wave_0": ("wave", ["one person waves at the other."])}  # fmt: skip
        self.clips = {cid: G.generate(kind, G.sample_params(kind, rng), cid, texts)[0] for cid, (kind, texts) in spec.items()}

    def clip_ids(self, split=None, kind=None):
        return list(self.clips)

    def get(self, clip_id):
        return self.clips[clip_id]


@pytest.fixture(scope="module")
def lib():
    return TinyLibrary()


def test_retrieval_returns_the_clip_of_the_nearest_text(lib):
    r = ClipRetriever(lib, _Text())
    clip, text, score = r.nearest("they embrace.")
    assert clip.clip_id == "hug_0" and text == "they embrace." and score == pytest.approx(1.0, abs=1e-5)
    assert r.nearest("  two people shake hands. ")[0].clip_id == "handshake_0"
    with pytest.raises(ValueError, match="empty"):
        r.nearest(" ")


def test_a_clip_is_re_anchored_on_the_pair_where_it_stands(lib):
    clip = lib.get("handshake_0")
    now = np.array([[2.0, 1.0], [2.0, 2.2]])  # the pair stands along +y, 1.2 m apart, elsewhere
    moved = anchored(clip, now)
    first = moved.root_pos[0, :, :2]
    np.testing.assert_allclose(first.mean(0), now.mean(0), atol=1e-6)
    d = first[1] - first[0]
    assert np.arctan2(d[1], d[0]) == pytest.approx(np.pi / 2, abs=1e-6)
    # a rigid motion: the bodies' shapes and the pair's distances over the clip are kept
    gap = lambda c: np.linalg.norm(c.root_pos[:, 0] - c.root_pos[:, 1], axis=-1)  # noqa: E731
    np.testing.assert_allclose(gap(moved), gap(clip), atol=1e-5)
    pos = lambda c: forward(c.qpos(), np.zeros(c.qpos().shape[:2] + (34,))).pos.numpy()  # noqa: E731
    a, b = pos(clip), pos(moved)
    np.testing.assert_allclose(np.linalg.norm(a[:, 0, 0] - a[:, 0, 14], axis=-1), np.linalg.norm(b[:, 0, 0] - b[:, 0, 14], axis=-1), atol=1e-5)
    np.testing.assert_allclose(moved.dof, clip.dof)


def _untrained(lib):
    torch.manual_seed(0)
    return TrackedClipController(ActorCritic().eval(), EnvConfig(), ClipRetriever(lib, _Text()), seed=0)


def test_the_controller_starts_on_its_clip_switches_prompts_and_refuses_a_pin(lib):
    c = _untrained(lib)
    with pytest.raises(RuntimeError, match="prompt"):
        c.step()
    c.set_prompt("two people hug.")
    np.testing.assert_allclose(c.world.get_qpos(), lib.get("hug_0").qpos()[0], atol=1e-6)  # where the clip starts
    for _ in range(5):
        info = c.step()
    assert not info.unstable and len(c.episode.qpos) == 5 and c.episode.attention[0].shape == (2, 2, 1, 15, 15)
    c.set_prompt("one person waves at the other.")  # mid-episode: re-anchored, the episode goes on
    c.step()
    assert [r["clip"] for r in c.followed] == ["hug_0", "wave_0"] and len(c.episode.qpos) == 6 and c.episode.prompts[-1] == (5, "one person waves at the other.")
    with pytest.raises(ValueError, match="cannot react"):
        c.pin(0, lib.get("wave_0"))
    c.push(1)
    assert c.episode.events[-1][1].startswith("push agent 1")


def test_jobs_run_one_at_a_time_as_the_batched_loop_reports_them(lib):
    c = _untrained(lib)
    res = c.run([Job("two people hug.", 1.0, 0), Job("two people shake hands.", 2.0, 0, pushes=[(3, 0, (0.0, 0.5, 0.0))])], 0.5)
    assert [r["steps"] for r in res] == [15, 15] and res[0]["qpos"].shape == (15, 2, 35)
    assert res[1]["followed"][0]["clip"] == "handshake_0" and {"fell", "fell_at_step", "unstable", "rtf"} <= res[1].keys()
    with pytest.raises(ValueError, match="cannot react"):
        c.run([Job("two people hug.", 1.0, 0, pin=(0, lib.get("wave_0")))], 0.2)


@pytest.mark.slow
def test_the_shipped_tracker_follows_the_retrieved_clip(lib):
    from interagent import paths
    from interagent.evaluation.interaction import acted_out

    tracker, env_cfg, _ = load_tracker(paths.checkpoint_dir() / "tracker.safetensors")
    c = TrackedClipController(tracker, env_cfg, ClipRetriever(lib, _Text()))
    c.set_prompt("two people shake hands.")
    clip = lib.get("handshake_0")
    for _ in range(clip.num_frames + 30):
        info = c.step()
        assert not (info.fell[0] or info.fell[1] or info.unstable)
    q = np.asarray(c.episode.qpos)
    sim = forward(q, np.asarray(c.episode.qvel)).pos.numpy()
    ref = forward(clip.qpos()[1:], np.zeros((clip.num_frames - 1, 2, 34))).pos.numpy()
    err = np.linalg.norm(sim[: clip.num_frames - 1] - ref, axis=-1).mean()
    assert err < 0.1 and acted_out("handshake", sim)  # within 10 cm on average, and the hands meet


def test_the_studio_lists_the_baseline_where_the_tracker_is_shipped(tmp_path):
    from ui.variants import VariantStore

    assert RETRIEVAL not in VariantStore(tmp_path).names()
    (tmp_path / "tracker.safetensors").write_bytes(b"")
    assert VariantStore(tmp_path).names()[-1] == RETRIEVAL


def test_a_session_with_the_baseline_refuses_a_pin_and_pins_nothing(lib):
    from test_control import tiny_controller

    from interagent.session import LiveRun, LiveSession

    dit, base = tiny_controller(), _untrained(lib)
    session = LiveSession([LiveRun("sig3", dit), LiveRun(RETRIEVAL, base)])
    try:
        session.set_prompt("two people hug.")
        with pytest.raises(ValueError, match="retrieval cannot react"):
            session.pin(1, lib.get("wave_0"))
        assert dit.pinned is None
    finally:
        session.close()


def test_built_from_the_shipped_tracker_it_keeps_its_settings_and_the_trackers_metadata(lib):
    from interagent import paths
    from interagent.baselines import tracked_controller

    c = tracked_controller(RETRIEVAL, paths.checkpoint_dir(), lib=lib, encoder=_Text(), seed=5, start_gap=2.0)
    assert c.seed == 5 and c.start_gap == 2.0 and c.checkpoint_meta["step"] > 0 and c.checkpoint_meta["tracker"].endswith("tracker.safetensors")
