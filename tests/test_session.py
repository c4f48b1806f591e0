"""Live sessions: the worker runs ahead of the display cursor by a bounded lead, side-by-side
runs stay in sync, commands reach every run, and bad input, a failing or an unstable step is
reported (an unstable one also starts the episode over)."""

import time

import numpy as np
import pytest
from test_control import tiny_controller

from interagent.rules import MAX_PROMPT_CHARS, check_prompt
from interagent.session import ENGLISH_ONLY, LiveRun, LiveSession, english_only_notice


def wait_for(predicate, timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.01)
    return predicate()


@pytest.fixture
def session():
    made = []

    def make(runs=1, **kw):
        s = LiveSession([LiveRun(f"r{i}", tiny_controller(seed=5)) for i in range(runs)], **kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def test_the_worker_stays_a_bounded_lead_ahead_of_the_cursor(session):
    s = session(lead=4)
    assert s.head == 0 and not s.running  # nothing runs before a prompt
    s.set_prompt("two people shake hands.")
    assert wait_for(lambda: s.head == 5)
    time.sleep(0.2)
    assert s.head == 5  # cursor 0 + 1 + lead: it waits for the display
    assert s.advance_cursor(100) == 4  # never past the newest frame
    assert wait_for(lambda: s.head == 9)
    s.set_running(False)
    s.advance_cursor(100)
    time.sleep(0.2)
    assert s.head == 9  # paused: no more simulation
    assert s.seek(2) == 2 and s.frame(0, 2)[0].shape == (2, 35)  # scrub back: recorded frames
    s.step_once()
    assert s.cursor == 3 and s.head == 9


def test_side_by_side_runs_are_in_sync_and_equal_with_the_same_variant_and_seed(session):
    s = session(runs=2, lead=3)
    s.set_prompt("two people hug.")
    for _ in range(4):
        assert wait_for(lambda: s.head >= s.cursor + 4)
        s.advance_cursor(3)
    assert abs(s.runs[0].frames - s.runs[1].frames) <= 1
    n = s.head
    np.testing.assert_array_equal(np.asarray(s.runs[0].controller.episode.qpos[:n]), np.asarray(s.runs[1].controller.episode.qpos[:n]))
    s.push(0)
    assert all(r.controller.episode.events for r in s.runs)  # commands reach every run


def test_reset_and_pin_start_over_with_the_prompt_kept(session):
    from interagent.motion import generator as L

    clip, _ = L.generate("wave", L.sample_params("wave", np.random.default_rng(0)), "w", [])
    s = session(lead=2)
    s.set_prompt("one person waves back.")
    assert wait_for(lambda: s.head == 3)
    s.pin(1, clip)
    assert s.cursor == 0 and s.prompt == "one person waves back."
    assert wait_for(lambda: s.head == 3)
    q = np.asarray(s.runs[0].controller.episode.qpos[:3])
    np.testing.assert_allclose(q[:, 1], clip.qpos()[1:4, 1], atol=1e-6)  # the pinned agent replays the clip
    figures = s.runs[0].figures()
    assert figures["frames"] == 3 and figures["fell"] == [False, False] and "skating_mm" in figures


def test_prompts_are_checked():
    assert check_prompt("  two people bow. ") == "two people bow."
    with pytest.raises(ValueError, match="empty"):
        check_prompt("   ")
    with pytest.raises(ValueError, match=f"at most {MAX_PROMPT_CHARS}"):
        check_prompt("x" * (MAX_PROMPT_CHARS + 1))
    with pytest.raises(TypeError, match="text"):
        check_prompt(["hug"])


def test_a_failing_step_stops_the_session_with_a_message(session):
    s = session(lead=2)

    def broken():
        raise RuntimeError("boom")

    s.runs[0].controller.step = broken
    s.set_prompt("two people bow.")
    assert wait_for(lambda: not s.running)
    assert "RuntimeError: boom" in s.message and s.head == 0


def test_a_full_episode_stops_and_says_so(session):
    s = session(lead=100, max_seconds=0.2)
    s.set_prompt("two people bow.")
    assert wait_for(lambda: not s.running)
    assert s.head == 6 and "full" in s.message


def test_prompts_the_english_only_encoder_cannot_read_are_flagged():
    for text in ("两个人握手", "два человека обнимаются", "123 !!", "ok 两个人握手了吗"):
        assert english_only_notice(text) == ENGLISH_ONLY, text
    for text in ("two people shake hands.", "Zwei Personen schütteln sich die Hände", "two people 握手 and bow."):
        assert english_only_notice(text) is None, text


def nan_plans_after(controller, steps: int) -> None:
    """From control step `steps` on, every sampled plan is NaN (what a diverged model gives)."""
    plan = controller.plan_actions

    def planned():
        out = plan()
        if controller.step_count >= steps:
            controller.plan = [np.full_like(p, np.nan) for p in controller.plan]
        return out

    controller.plan_actions = planned


def nan_once_controller(inner, steps: int, progress=lambda fraction, what: None):
    """`inner(progress=...)`'s controller whose first plan sampled from control step `steps` on
    is NaN, and none after (a live run's factory, built in the run's process)."""
    controller = inner(progress=progress)
    plan, spoilt = controller.plan_actions, []

    def planned():
        out = plan()
        if controller.step_count >= steps and not spoilt:
            spoilt.append(True)
            controller.plan = [np.full_like(p, np.nan) for p in controller.plan]
        return out

    controller.plan_actions = planned
    return controller


def next_message(s, timeout=20.0):
    """The session's next message (take_message hands each one out once), or None."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if (message := s.take_message()) is not None:
            return message
        time.sleep(0.01)
    return None


def test_an_unstable_step_resets_the_episode_pauses_and_says_so(session):
    s = session(runs=2, lead=3)
    nan_plans_after(s.runs[1].controller, 2)
    s.set_prompt("two people bow.")
    message = next_message(s)
    assert "r1: the simulation became unstable at" in message and "started again" in message and not s.running
    assert s.head == 0 and s.cursor == 0 and not s.stopped  # both runs start over, in sync
    assert all(r.unstable_at is None for r in s.runs) and s.prompt == "two people bow."
    assert all(r.controller.episode.prompts == [(0, "two people bow.")] for r in s.runs)  # the prompt is kept
    s.set_running(True)  # Play: it runs again (and meets the same NaN plan)
    assert "unstable" in next_message(s) and not s.running and s.head == 0


def test_a_message_is_handed_out_once_and_a_new_prompt_clears_it(session):
    s = session(lead=2)
    nan_plans_after(s.runs[0].controller, 2)
    s.set_prompt("two people bow.")
    assert "unstable" in next_message(s) and s.take_message() is None
    del s.runs[0].controller.plan_actions  # the model's own plans again
    s.set_prompt("two people hug.")
    assert s.message == "" and wait_for(lambda: s.head == 3) and s.take_message() is None


def test_the_studio_calls_reach_every_run(session, tmp_path):
    s = session(runs=2, lead=2)
    assert s.names == ["r0", "r1"] and s.episode_clip() is None and s.recent_attention(10) == (0, [])
    s.set_sampler("guidance", 3.5)
    assert [r.controller.guidance for r in s.runs] == [3.5, 3.5]
    s.set_sampler("guidance", 2.0, run=0)  # the studio's slider: the first variant's alone
    assert [r.controller.guidance for r in s.runs] == [2.0, 3.5]
    s.set_sampler("temperature", 0.0, run=0)
    assert [r.controller.temperature for r in s.runs] == [0.0, 1.0]
    with pytest.raises(ValueError, match="unknown sampler setting 'steps'"):
        s.set_sampler("steps", 3)
    steps = s.runs[0].controller.onset[1]
    s.set_sampler("onset_s", 0.5)
    s.set_sampler("onset_guidance", 3.0, run=1)  # the length, then the guidance: the other parts kept
    assert [r.controller.onset for r in s.runs] == [(0.5, steps, s.runs[0].controller.onset[2]), (0.5, steps, 3.0)]
    with pytest.raises(ValueError, match="onset must last"):
        s.set_sampler("onset_s", -1.0)
    with pytest.raises(ValueError, match="onset's guidance"):
        s.set_sampler("onset_guidance", float("nan"))
    assert s.runs[1].controller.onset == (0.5, steps, 3.0)  # a refused value changes nothing
    assert s.set_start_gap(2.0) and not s.set_start_gap(2.0) and s.start_gap == 2.0
    assert [r.controller.start_gap for r in s.runs] == [2.0, 2.0]
    with pytest.raises(ValueError, match="start gap"):
        s.set_start_gap(9.0)
    s.set_prompt("two people wave.")
    assert wait_for(lambda: s.head == 3)
    s.set_running(False)
    first, attention = s.recent_attention(2)
    assert first == s.runs[0].frames - 2 and len(attention) == 2 and attention[0].shape[:2] == (2, 2)
    clip = s.episode_clip("mine")
    assert clip.clip_id == "mine" and clip.num_frames == s.runs[0].frames
    paths = s.save(tmp_path / "eps", "stamp-wave", seed=5)
    assert [p.name for p in paths] == ["stamp-wave-r0.npz", "stamp-wave-r1.npz"] and all(p.is_file() for p in paths)
    assert [f["variant"] for f in s.figures()] == ["r0", "r1"]
    from interagent.control import Episode

    meta = Episode.load(paths[1]).meta
    assert meta["variant"] == "r1" and meta["seed"] == 5 and meta["figures"]["frames"] >= 3


# -- runs in processes of their own (interagent/session_process.py) ------------------------------
def tiny_factory(seed: int = 5, progress=lambda fraction, what: None):
    """A live run's recipe: the tiny controller, built in the run's process."""
    progress(0.5, "building the tiny controller")
    return tiny_controller(seed=seed)


def missing_checkpoint(progress=lambda fraction, what: None):
    raise FileNotFoundError("no checkpoint for variant 'nope' (checkpoints/inter_dit_nope.safetensors)")


def test_a_run_in_its_own_process_lives_the_episode_of_one_in_this_process():
    import functools

    from interagent.session_process import ProcessRun

    said = []
    remote = ProcessRun("remote", functools.partial(tiny_factory, 5)).wait_ready(lambda fraction, what: said.append(what))
    local = LiveRun("local", tiny_controller(seed=5))
    s = LiveSession([remote, local], lead=3)
    try:
        assert said == ["building the tiny controller"] and remote.controller.can_react
        np.testing.assert_array_equal(s.frame(0, 0)[0], s.frame(1, 0)[0])  # the same start state before a step
        s.set_prompt("two people hug.")
        assert wait_for(lambda: s.head >= 4)
        s.set_running(False)
        n = s.head
        for k in range(n):
            np.testing.assert_array_equal(s.frame(0, k)[0], s.frame(1, k)[0])
            np.testing.assert_array_equal(s.frame(0, k)[1], s.frame(1, k)[1])
        assert remote.figures()["fell"] == local.figures()["fell"] and remote.figures()["jerk"] == local.figures()["jerk"]
        s.set_sampler("guidance", 2.5)
        assert remote.controller.guidance == 2.5 == local.controller.guidance
        s.set_sampler("onset_guidance", 4.0)  # mirrored, and the child's controller takes it
        assert remote.controller.onset == local.controller.onset and remote.controller.onset[2] == 4.0
        s.push(0)
        episode = remote.episode()  # the child's whole episode, copied over
        assert episode.events == local.episode().events and episode.prompts == [(0, "two people hug.")]
        with pytest.raises(ValueError, match="agent 0 or 1"):  # the child's error, raised here as itself
            remote.controller.pin(3, None)
        s.reset()
        assert remote.frames == 0 and s.head == 0
        np.testing.assert_array_equal(s.frame(0, 0)[0], s.frame(1, 0)[0])
    finally:
        s.close()
    assert not remote.alive


def test_a_run_whose_process_fails_or_dies_says_so():
    import functools

    from interagent.session_process import ProcessRun

    with pytest.raises(FileNotFoundError, match="inter_dit_nope"):  # loading fails: the child's error
        ProcessRun("nope", missing_checkpoint).wait_ready()
    run = ProcessRun("doomed", functools.partial(tiny_factory, 5)).wait_ready()
    s = LiveSession([run], lead=2)
    try:
        s.set_prompt("two people bow.")
        assert wait_for(lambda: s.head >= 2)
        run._process.kill()
        run._process.join()
        s.advance_cursor(10)  # the worker steps again, and finds the process gone
        assert wait_for(lambda: not s.running)
        assert "doomed: its process ended unexpectedly" in s.message and not s.alive
    finally:
        s.close()


def test_a_guarded_variant_catches_a_shoved_agent_and_its_figures_say_when(tiny_variants):
    from ui.live import caught

    assert tiny_variants.has_guard()  # the shipped balance policy (or tracker) serves any folder's variants
    assert tiny_variants.controller("sig3").guard is None
    run = LiveRun("sig3", tiny_variants.controller("sig3", guard=True))
    assert run.controller.guard is not None
    run.controller.set_prompt("two people shake hands.")
    for k in range(12):
        if k == 6:
            run.controller.push(1, (0.0, 1.2, 0.0))
        run.step()
    fig = run.figures()
    assert fig["caught_at_s"][1] and fig["caught_at_s"][1][0] == 6 / 30  # caught at the shove itself
    assert caught(fig).startswith("agent 1 at 0.2 s") and caught({"caught_at_s": [[], []]}) == "no"
    events = [e for _, e in run.controller.episode.events]
    assert "agent 1 caught by the balance guard" in events and len(fig["caught_at_s"][1]) == events.count("agent 1 caught by the balance guard")
    run.reset()
    assert run.figures()["caught_at_s"] == [[], []]
