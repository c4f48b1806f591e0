"""Fast closed loops: every pair of a batch lives the episode a single controller with its seed
lives (free, pinned, pushed), a blown-up pair stops alone, and the fast and compiled inference
paths give the reference path's actions."""

import numpy as np
import pytest
import torch
from test_control import tiny_controller

from interagent.batched_control import BatchedController, Job, run_jobs
from interagent.control import run_episode
from interagent.motion import generator as G

torch.set_num_threads(1)


def _single(job: Job, seconds: float, **overrides):
    c = tiny_controller(seed=job.seed, **overrides)
    if job.pin is not None:
        c.pin(*job.pin)
        c.reset()
    else:
        c.reset(start_gap=job.start_gap)
    c.set_prompt(job.text)
    pushes = {p[0]: p for p in job.pushes}
    for k in range(int(round(seconds * 30))):
        if k in pushes:
            c.push(pushes[k][1], pushes[k][2])
        c.step()
    return c


def _batched(pairs: int, **overrides) -> BatchedController:
    c = tiny_controller(**overrides)
    return BatchedController(c.model, c.norms, c.text_encoder, pairs=pairs, execute=c.execute, threads=1)


@pytest.mark.parametrize("roles, onset", [(False, False), (True, False), (False, True)])
def test_each_pair_of_a_batch_lives_the_single_controllers_episode(roles, onset):
    from interagent.model.data import actor_of

    overrides = dict(agent_roles=roles)
    if onset:  # the first 0.3 s of every prompt sampled with three guided steps
        overrides |= dict(onset_s=0.3, onset_steps=3, onset_guidance=2.0)

    clip, _ = G.generate("wave", G.sample_params("wave", np.random.default_rng(0)), "w", ["one waves."])
    jobs = [Job("two people shake hands.", 1.0, 4), Job("one person kicks the other.", 1.6, 7),
            Job("one waves.", 1.0, 2, pin=(0, clip)), Job("two people hug.", 0.8, 4, pushes=[(10, 1, (0.0, 1.5, 0.0))])]  # fmt: skip
    batch = _batched(len(jobs), **overrides)
    results = batch.run(jobs, 1.0)
    if roles:  # the pinned pair's actor is its clip's: the waver, agent 1 of this clip
        assert actor_of(clip.qpos()) == 1 and batch.planner.actors.tolist() == [0, 0, 1, 0]
    for job, res in zip(jobs, results):
        single = _single(job, 1.0, **overrides)
        assert single.actor == (1 if roles and job.pin is not None else 0)
        assert res["steps"] == 30 and not res["unstable"]
        # float32 matrix products of another batch size round differently (by CPU); 30 steps of contact physics carry it to ~1e-5
        np.testing.assert_allclose(res["qpos"], np.asarray(single.episode.qpos), atol=1e-4)
        np.testing.assert_allclose(res["actions"], np.asarray(single.episode.actions), atol=1e-4)
    # the pinned agent replays its clip; the pushed pair differs from the same job unpushed
    np.testing.assert_allclose(results[2]["qpos"][:, 0], clip.qpos()[1:31, 0], atol=1e-9)
    calm = _batched(1, **overrides).run([Job("two people hug.", 0.8, 4)], 1.0)[0]
    assert np.abs(calm["qpos"][11:] - results[3]["qpos"][11:]).max() > 1e-3
    np.testing.assert_allclose(calm["qpos"][:10], results[3]["qpos"][:10], atol=1e-5)  # another batch size: rounding only


def test_run_jobs_fills_the_last_batch_and_keeps_the_order():
    jobs = [Job("two people shake hands.", 1.0, s) for s in range(3)]
    seen = []
    out = run_jobs(_batched(2), jobs, 0.2, on_done=lambda k, r: seen.append(k))
    assert seen == [0, 1, 2] and len(out) == 3
    alone = _batched(1).run([jobs[2]], 0.2)[0]
    np.testing.assert_allclose(out[2]["qpos"], alone["qpos"], atol=1e-5)
    assert np.abs(out[0]["qpos"] - out[1]["qpos"]).max() > 0  # other seeds, other episodes


def test_a_batch_refuses_bad_sizes_and_gaps():
    with pytest.raises(ValueError, match="at least one pair"):
        _batched(0)
    b = _batched(2)
    with pytest.raises(ValueError, match="runs 2 pairs"):
        b.reset([Job("hi.")])
    with pytest.raises(ValueError, match="start gap"):
        b.reset([Job("hi.", 9.0), Job("hi.")])


def test_a_blown_up_pair_stops_alone():
    b = _batched(2)
    b.reset([Job("two people hug.", 1.0, 0), Job("two people hug.", 1.0, 1)])
    for _ in range(3):
        b.step()
    qvel = b.qvel[1]
    qvel[:] = np.nan
    b.qvel[1] = qvel
    for _ in range(3):
        b.step()
    assert b.unstable.tolist() == [False, True] and b.length[1] == 4 and b.alive.tolist() == [True, False]
    assert np.isfinite(b.qpos).all()  # parked in its last good state
    assert run_episode is not None


def _episode(path: str):
    from interagent.control import Controller

    base = tiny_controller(seed=5)
    c = Controller(base.model, base.norms, base.text_encoder, execute=2, seed=5, path=path)
    run_episode(c, "two people shake hands.", 0.5)
    return c


def test_the_fast_path_gives_the_reference_paths_actions():
    ref, fast = _episode("reference"), _episode("fast")
    np.testing.assert_allclose(np.asarray(fast.episode.actions), np.asarray(ref.episode.actions), atol=1e-5)
    np.testing.assert_allclose(np.asarray(fast.episode.qpos), np.asarray(ref.episode.qpos), atol=1e-5)
    with pytest.raises(ValueError, match="unknown inference path"):
        _episode("turbo")


def test_the_compiled_path_falls_back_to_eager_where_compiling_fails(monkeypatch):
    def no_compiler(*args, **kwargs):
        raise RuntimeError("no C++ compiler")

    monkeypatch.setattr(torch, "compile", no_compiler)
    ref = _episode("fast")
    with pytest.warns(RuntimeWarning, match="torch.compile failed"):
        c = _episode("compiled")
    assert c.net.failed
    np.testing.assert_array_equal(np.asarray(c.episode.actions), np.asarray(ref.episode.actions))


def test_warming_up_compiles_both_call_shapes_and_leaves_the_episode_as_it_was(monkeypatch):
    from interagent.control import Controller

    shapes = []

    def recording_compiler(model, **kwargs):  # stands in for torch.compile: the model itself, its calls' batch sizes noted
        def run(x, *rest):
            shapes.append(next(iter(x.values())).shape[0])
            return model(x, *rest)

        return run

    monkeypatch.setattr(torch, "compile", recording_compiler)
    base = tiny_controller(seed=5)
    c = Controller(base.model, base.norms, base.text_encoder, execute=2, seed=5, path="compiled")
    c.warm_up()
    assert set(shapes) == {1, 2} and not c.episode.qpos and c.step_count == 0  # compiled for guidance 1 and for the guided pair
    run_episode(c, "two people shake hands.", 0.5)  # the model compiled, against the fast path's folded weights
    np.testing.assert_allclose(np.asarray(c.episode.actions), np.asarray(_episode("fast").episode.actions), atol=1e-5)
    fast = Controller(base.model, base.norms, base.text_encoder, path="fast")
    fast.warm_up()  # nothing to warm
    assert fast.plan == [] and not fast.episode.qpos


def test_bench_control_prints_every_path_and_the_batch(capsys):
    import json

    from interagent.cli import main

    assert main(["bench", "control", "--width", "32", "--seconds", "0.4", "--rounds", "2", "--pairs", "2", "--threads", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"reference", "fast", "fast_speedup_per_step", "batched"} <= set(res) and res["width"] == 32 and not res["trained_checkpoint"]
    assert res["fast"]["ms_per_denoise_step"] > 0 and res["batched"]["pairs"] == 2 and res["batched"]["sim_s_per_wall_s"] > 0


def test_the_planners_feature_rings_give_the_history_window_of_the_states(monkeypatch):
    import interagent.control as control
    from interagent.control import history_window

    computed = []  # frames whose features each call computes
    real = control.state_features
    monkeypatch.setattr(control, "state_features", lambda q, v, kind: computed.append(q.shape[0]) or real(q, v, kind))
    b = _batched(3)
    b.reset([Job("two people shake hands.", 1.0, s) for s in range(3)])
    p = b.planner
    for step in range(40):
        if step == 17:  # a row that starts again mid-way refills its ring with its first state
            q, v = b._state()
            p.reset_rows([1], q[1:2], v[1:2], ["one person waves."], [9])
        b.step()
    during = list(computed)
    rows = np.array([0, 2, 1])
    slots = (p.slot + p.offsets) % p.cfg.history
    want = history_window(p.hist_q[rows][:, slots], p.hist_v[rows][:, slots], p.cfg, p.norms, p.frames[rows] / 30)
    got = p._history(rows)
    assert set(got) == set(want)
    for k in want:
        torch.testing.assert_close(got[k], want[k].float(), atol=1e-6, rtol=1e-6)
    # the first states, then per sampling only the frames remembered since the last (not 16 per row)
    assert during[0] == 3 and max(during[1:]) <= 3 * b.execute and len(during) >= 15


def test_a_prompts_onset_samples_with_its_own_steps_and_guidance(monkeypatch):
    """The samplings in a prompt's first onset_s seconds take the onset's steps and
    guidance; rows in and past their onset sample apart, each with its own; a new prompt
    opens again."""
    from interagent import batched_control, control
    from interagent.motion.rest_pose import rest_qpos

    calls = []

    def spy(module):
        real = module.sample
        monkeypatch.setattr(module, "sample", lambda *a, **k: calls.append((k["steps"], k["guidance"], a[2].shape[0])) or real(*a, **k))

    spy(control)
    spy(batched_control)
    c = tiny_controller(onset_s=0.2, onset_steps=3, onset_guidance=2.0)
    own = (c.cfg.sample_steps, c.cfg.guidance)
    assert c.onset == (0.2, 3, 2.0) and own == (5, 3.5)
    run_episode(c, "two people shake hands.", 0.4)  # samplings at control steps 0, 2, ..., 10: three in the 0.2 s onset
    assert calls == [(3, 2.0, 1)] * 3 + [(*own, 1)] * 3 and c.denoised == 3 * 3 + 3 * 5
    calls.clear()
    c.set_prompt("two people hug.")
    c.step()
    assert calls == [(3, 2.0, 1)]
    calls.clear()
    planner = batched_control.Planner(c.model, c.norms, c.text_encoder, rows=3, execute=2)
    qpos = np.stack([rest_qpos(1.0).reshape(2, -1)] * 3)
    planner.reset_rows([0, 1, 2], qpos, np.zeros((3, 2, 34)), ["one waves."] * 3, seeds=[0, 1, 2])
    planner.frames[1] = 30  # row 1's prompt began a second ago
    planner.targets([0, 1, 2], 0)
    assert calls == [(3, 2.0, 2), (*own, 1)]
