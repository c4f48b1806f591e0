"""A sampled window that is not finite (NaN / inf actions) is never executed: the controller
reports the step unstable, the batched loop stops that pair alone, and guidance scales that
cannot give finite actions are refused up front."""

import math

import numpy as np
import pytest
import torch
from test_control import tiny_controller

from interagent.batched_control import BatchedController, Job
from interagent.control import Controller

torch.set_num_threads(1)


@pytest.mark.parametrize("guidance", [math.nan, math.inf, -1.0, 1e6])
def test_a_guidance_scale_that_is_not_a_sane_number_is_refused(guidance):
    c = tiny_controller()
    with pytest.raises(ValueError, match="guidance scale"):
        Controller(c.model, c.norms, c.text_encoder, guidance=guidance)


@pytest.mark.parametrize("steps", [0, -3, 2.5])
def test_sampler_steps_must_be_a_whole_positive_number(steps):
    c = tiny_controller()
    with pytest.raises(ValueError, match="steps"):
        Controller(c.model, c.norms, c.text_encoder, steps=steps)


@pytest.mark.parametrize("level", [1.0, -0.5, math.nan])
def test_a_last_noise_level_outside_zero_to_one_is_refused(level):
    c = tiny_controller()
    with pytest.raises(ValueError, match="last step's noise level"):
        Controller(c.model, c.norms, c.text_encoder, last_level=level)
    assert Controller(c.model, c.norms, c.text_encoder, last_level=0.1).last_level == 0.1


@pytest.mark.parametrize("onset, what", [((-0.1, None, None), "onset must last"), ((11.0, None, None), "onset must last"),
                                           ((0.5, 0, None), "onset's steps"), ((0.5, None, math.inf), "onset's guidance")])
def test_an_onset_out_of_range_is_refused(onset, what):
    c = tiny_controller()
    with pytest.raises(ValueError, match=what):
        Controller(c.model, c.norms, c.text_encoder, onset=onset)


def test_non_finite_sampled_actions_are_reported_unstable_and_not_executed():
    c = tiny_controller()
    c.set_prompt("two people shake hands.")
    for _ in range(3):
        assert not c.step().unstable
    state = c.world.get_qpos().copy()
    c.plan = [np.full((2, 28), np.nan)] + c.plan
    info = c.step()
    assert info.unstable and c.plan == []
    np.testing.assert_array_equal(c.world.get_qpos(), state)  # nothing was executed
    assert len(c.episode.qpos) == 3 and c.episode.events[-1] == (3, "non-finite actions sampled")
    assert not c.step().unstable  # the next step samples afresh


def test_the_batched_loop_stops_only_the_pair_whose_actions_are_not_finite(monkeypatch):
    c = tiny_controller()
    batch = BatchedController(c.model, c.norms, c.text_encoder, pairs=2, execute=c.execute, threads=1)
    targets = batch.planner.targets

    def poisoned(ids, step, me=None):
        out = targets(ids, step, me)
        if step == 5:
            out[1] = np.nan
        return out

    monkeypatch.setattr(batch.planner, "targets", poisoned)
    a, b = batch.run([Job("two people hug.", 1.0, 0), Job("two people hug.", 1.0, 1)], 0.5)
    assert not a["unstable"] and a["steps"] == 15
    assert b["unstable"] and b["steps"] == 6 and np.isfinite(b["qpos"]).all()
