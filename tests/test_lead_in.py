"""The lead-in: a prompt's clip chosen by kind, then nearest text, the seed picking among ties;
the tracker following it for the lead-in's seconds (nothing sampled, the guard not watching),
then the model driving; the single and batched loops agree; a later prompt re-anchors its clip
where the pair stands; a pinned agent has none; bad settings and a missing library are refused
by name."""

import numpy as np
import pytest
import torch
from test_baselines import TinyLibrary
from test_control import _Text, tiny_controller

from interagent.baselines.retrieval import ClipRetriever, TrackedClipController
from interagent.batched_control import BatchedController, Job
from interagent.control import Controller
from interagent.lead_in import LeadIn, checked_lead_in_s
from interagent.motion import generator as G
from interagent.plan_tracking import StateFollower
from interagent.sim import constants as C
from interagent.tracking.env import EnvConfig
from interagent.tracking.policy import ActorCritic

torch.set_num_threads(1)
LEAD_S = 0.2  # six control steps


class TwoHugs(TinyLibrary):
    """TinyLibrary with a second hug clip that carries the first one's text too."""

    def __init__(self):
        super().__init__()
        rng = np.random.default_rng(1)
        self.clips["hug_1"] = G.generate("hug", G.sample_params("hug", rng), "hug_1", ["two people hug.", "a warm hug."])[0]


@pytest.fixture(scope="module")
def lib():
    return TwoHugs()


def _tracker():
    torch.manual_seed(0)
    return ActorCritic().eval()


def _lead(lib, rows=1, seconds=LEAD_S, tracker=None) -> LeadIn:
    return LeadIn(seconds, StateFollower(tracker or _tracker(), EnvConfig()), ClipRetriever(lib, _Text()), rows)


def _led(lib, seed=0, **kw) -> Controller:
    t = tiny_controller(seed=seed)
    return Controller(t.model, t.norms, t.text_encoder, execute=2, seed=seed, lead_in=_lead(lib), **kw)


def test_a_prompt_reads_as_its_kind_and_the_seed_picks_among_the_clips_with_its_nearest_text(lib):
    lead = _lead(lib)
    clip, record = lead.choose("they embrace.")
    assert clip.clip_id == "hug_0" and record == {"clip": "hug_0", "kind": "hug", "text": "they embrace.", "similarity": 1.0, "seconds": LEAD_S}
    picked = {lead.choose("two people hug.", seed)[0].clip_id for seed in range(4)}
    assert picked == {"hug_0", "hug_1"}  # both carry the nearest text: the seed picks
    assert lead.choose("two people hug.", 5)[0].clip_id == lead.choose("two people hug.", 5)[0].clip_id
    assert lead.choose("a warm hug.", 3)[0].clip_id == "hug_1" and lead.steps == 6
    with pytest.raises(ValueError, match="empty"):
        lead.choose("  ")


def test_the_tracker_follows_the_clip_through_the_lead_in_then_the_model_drives(lib):
    c = _led(lib)
    c.reset(start_gap=1.7)
    c.set_prompt("two people shake hands.")
    clip = lib.get("handshake_0")
    np.testing.assert_allclose(c.world.get_qpos(), clip.qpos()[0], atol=1e-6)  # the episode starts where its clip starts
    assert c.lead["clip"] == "handshake_0" and c.episode.meta["lead_in"][0]["step"] == 0
    assert any("lead-in: the tracker follows handshake clip handshake_0" in e for _, e in c.episode.events)
    infos = [c.step() for _ in range(8)]
    assert [i.sampled for i in infos] == [False] * 6 + [True, False]  # the model samples from the hand-over on
    att = np.asarray(c.episode.attention, np.float32)
    assert not att[:6].any() and att[6].any()  # nothing attended in the lead-in
    # the lead-in's frames are retrieval + tracker's on the same clip, with the same tracker
    tracked = TrackedClipController(c.lead_in.follower.tracker, EnvConfig(), ClipRetriever(lib, _Text()))
    tracked.set_prompt("two people shake hands.")
    for _ in range(6):
        tracked.step()
    np.testing.assert_allclose(np.asarray(c.episode.qpos)[:6], np.asarray(tracked.episode.qpos), atol=1e-4)


def test_a_later_prompt_leads_in_again_from_where_the_pair_stands(lib):
    c = _led(lib)
    c.set_prompt("two people shake hands.")
    for _ in range(8):
        c.step()
    now = c.world.get_qpos()
    c.set_prompt("they embrace.")
    assert len(c.episode.qpos) == 8 and c.lead["clip"] == "hug_0" and c.lead["step"] == 8
    ref = c.lead_in.follower.qpos[0, 0]  # the re-anchored clip's first frame: the pair's midpoint
    np.testing.assert_allclose(ref[:, :2].mean(0), now[:, :2].mean(0), atol=1e-6)
    assert [c.step().sampled for _ in range(7)] == [False] * 6 + [True]


def test_a_pinned_agent_has_no_lead_in(lib):
    c = _led(lib)
    c.pin(1, lib.get("wave_0"))
    c.reset()
    c.set_prompt("two people shake hands.")
    assert c.lead is None and c.step().sampled


def test_the_batched_loop_lives_the_single_loops_lead_in_episodes(lib):
    jobs = [Job("two people shake hands.", 1.0, 0), Job("two people hug.", 1.0, 1)]
    singles = []
    for job in jobs:
        c = _led(lib, seed=job.seed)
        c.set_prompt(job.text)
        for _ in range(10):
            c.step()
        singles.append((np.asarray(c.episode.qpos), c.lead["clip"]))
    t = tiny_controller()
    tracker = _lead(lib).follower.tracker
    b = BatchedController(t.model, t.norms, t.text_encoder, pairs=2, execute=2, threads=1, lead_in=_lead(lib, rows=2, tracker=tracker))
    for res, (qpos, clip) in zip(b.run(jobs, 10 / 30), singles):
        assert res["lead_in"]["clip"] == clip
        np.testing.assert_allclose(res["qpos"], qpos, atol=1e-3)
    assert singles[1][1] == "hug_1"  # seed 1 picks the second clip with the text


def test_bad_lead_ins_are_refused_by_name(lib, tmp_path, monkeypatch):
    t = tiny_controller()
    with pytest.raises(ValueError, match="lead_in=S needs the checkpoint"):
        Controller(t.model, t.norms, t.text_encoder, lead_in=1.0)
    with pytest.raises(ValueError, match="has 1 rows, the controller drives 2"):
        BatchedController(t.model, t.norms, t.text_encoder, pairs=2, threads=1, lead_in=_lead(lib))
    for bad in (-0.1, 2.5, float("nan")):
        with pytest.raises(ValueError, match="lead-in must last between 0 and 2"):
            checked_lead_in_s(bad)
    monkeypatch.setenv("INTERAGENT_DATA", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="lead-in follows training clips.*interagent motions build.*--lead-in 0"):
        LeadIn.beside(tmp_path / "inter_dit_sig3.safetensors", 1.0, _Text())
    assert C.CONTROL_HZ * LEAD_S == pytest.approx(6)



def test_the_onset_sampler_keeps_the_prompts_clock_so_a_lead_in_may_cover_it(lib):
    """The onset (here 0.3 s of three-step samplings) is the prompt's first seconds, not the
    model's first samplings: a lead-in of 0.2 s leaves its last 0.1 s to the model (opening the
    model's own samplings with it fell more often, lab notes "The lead-in")."""
    t = tiny_controller(onset_s=0.3, onset_steps=3, onset_guidance=2.0)
    c = Controller(t.model, t.norms, t.text_encoder, execute=2, seed=0, lead_in=_lead(lib))
    c.set_prompt("two people shake hands.")
    steps = []
    for _ in range(12):
        before = c.denoised
        if c.step().sampled:
            steps.append(c.denoised - before)
    assert c.steps != 3 and steps == [3, 3, c.steps]  # samplings at control steps 6 and 8 (0.2 and 0.27 s), then 10 (0.33 s)
    b = BatchedController(t.model, t.norms, t.text_encoder, pairs=1, execute=2, threads=1, lead_in=_lead(lib, tracker=c.lead_in.follower.tracker))
    res = b.run([Job("two people shake hands.", 1.0, 0)], 12 / 30)[0]
    np.testing.assert_allclose(res["qpos"], np.asarray(c.episode.qpos), atol=1e-3)


def test_an_episode_says_whether_its_lead_in_alone_acted_the_kind_out(lib):
    from interagent.evaluation.closed_loop import episode_figures, summarise
    from interagent.evaluation.interaction import acted_out
    from interagent.metrics import body_positions_from_qpos

    t = tiny_controller()
    b = BatchedController(t.model, t.norms, t.text_encoder, pairs=1, execute=2, threads=1, lead_in=_lead(lib))
    res = b.run([Job("one person waves at the other.", 1.0, 0)], 12 / 30)[0]
    fig = episode_figures("wave", res["qpos"].astype(np.float64), res, 1.0)
    pos = body_positions_from_qpos(res["qpos"][:6].astype(np.float64))
    assert fig["lead_in"]["clip"] == "wave_0" and fig["acted_out_in_lead_in"] == acted_out("wave", pos)
    assert summarise([fig])["acted_out_in_lead_in"] == float(fig["acted_out_in_lead_in"])
    plain = BatchedController(t.model, t.norms, t.text_encoder, pairs=1, execute=2, threads=1).run([Job("one person waves at the other.", 1.0, 0)], 0.2)[0]
    assert "lead_in" not in episode_figures("wave", plain["qpos"].astype(np.float64), plain, 1.0) and plain["lead_in"] is None


def test_the_studio_reads_a_variants_own_lead_in_from_its_metadata(tiny_variants):
    import json

    assert tiny_variants.lead_in("sig3") == 0.0 and tiny_variants.lead_in("retrieval") == 0.0
    meta = tiny_variants.path("sig3").with_suffix(".json")
    info = json.loads(meta.read_text())
    info["model_config"]["lead_in_s"] = 1.5
    meta.write_text(json.dumps(info))
    assert tiny_variants.lead_in("sig3") == 1.5 and tiny_variants.lead_in("sig3+blended") == 1.5
    meta.write_text("{broken")
    assert tiny_variants.lead_in("sig3") == 0.0


def test_a_studio_run_takes_the_lead_in_its_slider_asks_for(tiny_variants, tmp_path, monkeypatch):
    from interagent.motion import generator as G
    from interagent.motion.library import build_dataset

    monkeypatch.setenv("INTERAGENT_DATA", str(tmp_path / "data"))
    assert tiny_variants.controller("sig3", lead_in=0.0).lead_in is None
    with pytest.raises(FileNotFoundError, match="lead-in follows training clips"):
        tiny_variants.controller("sig3", lead_in=1.0)
    build_dataset(tmp_path / "data" / "motions" / "v1", n_clips=3 * len(G.KINDS), seed=0, workers=1, progress=False)
    c = tiny_variants.controller("sig3", lead_in=0.5)
    assert c.lead_in.seconds == 0.5 and c.lead_in.steps == 15 and c.lead_in.before_act_s is None
    assert tiny_variants.controller("sig3", lead_in=0.5, lead_in_before_act=0.3).lead_in.before_act_s == 0.3  # the studio's checkbox
    c.set_prompt("two people shake hands.")
    assert c.lead["kind"] == "handshake" and not c.step().sampled
    assert tiny_variants.controller("sig3").lead_in is None  # the variant's own: none


def test_a_lead_in_before_the_act_ends_before_its_clip_acts_the_kind_out(lib):
    from interagent.evaluation.interaction import acted_out
    from interagent.metrics import body_positions_from_qpos

    lead = LeadIn(2.0, StateFollower(_tracker(), EnvConfig()), ClipRetriever(lib, _Text()), 1, before_act_s=0.3)
    clip = lib.get("handshake_0")
    pos = body_positions_from_qpos(clip.qpos().astype(np.float64))
    act = lead.act_frame(clip)
    assert acted_out("handshake", pos[:act]) and not acted_out("handshake", pos[: act - 1])  # the first prefix that passes
    steps = min(60, act - 9)
    assert lead.choose("two people shake hands.")[1]["seconds"] == round(steps / 30, 3)
    t = tiny_controller()
    c = Controller(t.model, t.norms, t.text_encoder, execute=2, seed=0, lead_in=lead)
    c.set_prompt("two people shake hands.")
    sampled = [c.step().sampled for _ in range(steps + 1)]
    assert not any(sampled[:steps]) and sampled[steps]
    with pytest.raises(ValueError, match="margin before the act"):
        LeadIn(1.0, lead.follower, lead.retriever, 1, before_act_s=-1.0)
