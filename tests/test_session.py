"""Live sessions: the worker runs ahead of the display cursor by a bounded lead, side-by-side
runs stay in sync, commands reach every run, and bad input or a failing step is reported."""

import time

import numpy as np
import pytest
from test_control import _controller

from interagent.session import MAX_PROMPT_CHARS, LiveRun, LiveSession, check_prompt


def wait_for(predicate, timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.01)
    return predicate()


@pytest.fixture
def session():
    made = []

    def make(runs=1, **kw):
        s = LiveSession([LiveRun(f"r{i}", _controller(seed=5)) for i in range(runs)], **kw)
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
    from interagent.motion import library as L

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
