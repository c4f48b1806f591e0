"""Closed-loop control: the generate command end to end on a tiny checkpoint, reactive mode,
prompt switching, episodes on disk and clear errors."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from interagent.cli import main
from interagent.control import Controller, Episode, run_episode
from interagent.features import Normalizer
from interagent.model.config import named_config
from interagent.model.inter_dit import InterDiT
from interagent.motion import generator as G
from interagent.motion.rest_pose import rest_pair_qpos

torch.set_num_threads(1)
TINY = dict(depth=1, width=32, heads=2, sig_heads=4, mlp_ratio=1.0, text_dim=384)


class _Text:
    """Unit-norm rows, one per text, as the real encoders give."""

    dim = 384

    def encode(self, texts):
        rows = [torch.randn(384, generator=torch.Generator().manual_seed(sum(map(ord, t)))) for t in texts]
        return torch.nn.functional.normalize(torch.stack(rows), dim=-1)


def tiny_controller(seed=0, name="sig3", **overrides):
    cfg = replace(named_config(name), **TINY, **overrides)
    torch.manual_seed(3)
    model = InterDiT(cfg).eval()
    for p in model.parameters():
        if p.abs().sum() == 0 and p.dim() > 1:
            torch.nn.init.normal_(p, std=0.02)
    dims = {"p": 223, "e": cfg.extero_dim, "a": 28}
    if cfg.state == "residual":
        dims["dp"] = 223
    norms = {k: Normalizer(np.zeros(d, np.float32), np.full(d, 0.05 if k in ("a", "dp") else 1.0, np.float32)) for k, d in dims.items()}
    return Controller(model, norms, _Text(), execute=2, seed=seed)


def test_closed_loop_runs_records_and_is_deterministic():
    results, eps = [], []
    for _ in range(2):
        c = tiny_controller(seed=4)
        results.append(run_episode(c, "two people shake hands.", 1.0))
        eps.append(c.episode)
    assert results[0]["steps"] == 30 and not results[0]["unstable"]
    np.testing.assert_array_equal(np.asarray(eps[0].qpos), np.asarray(eps[1].qpos))
    att = np.asarray(eps[0].attention, dtype=np.float32)
    assert att.shape == (30, 2, 2, 4, 15, 15)  # (steps, layers, agents, heads, own j, other i)
    assert (att[:, 0] > 0).any(axis=(1, 2, 3, 4)).all() and (att[:, 1] > 0).any()  # kept edges of both layers
    # SIG keeps round(225 / 2) = 112 edges of each head per query: after the mean over queries, at least those
    assert ((att[:, 0] > 0).sum(axis=(3, 4)) >= 112).all()


def test_reset_with_the_same_seed_repeats_the_episode_and_a_push_is_recorded():
    c = tiny_controller(seed=2)
    run_episode(c, "two people hug.", 0.3)
    first = np.asarray(c.episode.qpos)
    c.reset()
    run_episode(c, "two people hug.", 0.3)
    np.testing.assert_array_equal(np.asarray(c.episode.qpos), first)
    before = c.world.data.qvel.copy()
    c.push(1, (0.0, 1.5, 0.0))
    moved = c.world.data.qvel - before
    a = c.world.agents[1]
    start = a.qvel.start if isinstance(a.qvel, slice) else a.qvel[0]
    np.testing.assert_allclose(moved[start : start + 3], [0.0, 1.5, 0.0])
    assert np.count_nonzero(moved) == 1 and c.episode.events[-1][1].startswith("push agent 1")
    with pytest.raises(ValueError, match="agent 0 or 1"):
        c.push(2)


def test_a_new_prompt_switches_the_behaviour():
    a, b = tiny_controller(), tiny_controller()
    run_episode(a, "two people hug.", 0.5)
    run_episode(b, "two people hug.", 0.5)
    a.set_prompt("one person kicks the other.")
    for _ in range(6):
        a.step()
        b.step()
    assert np.abs(np.asarray(a.episode.actions[-1]) - np.asarray(b.episode.actions[-1])).max() > 1e-4
    assert [p[1] for p in a.episode.prompts] == ["two people hug.", "one person kicks the other."]


def test_reactive_mode_replays_the_pinned_agent():
    clip, _ = G.generate("wave", G.sample_params("wave", np.random.default_rng(0)), "w", [])
    c = tiny_controller()
    c.pin(1, clip)
    c.reset(clip.qpos()[0])
    run_episode(c, "one person waves back.", 0.5)
    qpos = np.asarray(c.episode.qpos)
    np.testing.assert_allclose(qpos[:, 1], clip.qpos()[1 : len(qpos) + 1, 1], atol=1e-6)  # agent 1 follows the clip


def test_prompt_errors_are_named():
    c = tiny_controller()
    with pytest.raises(ValueError, match="empty"):
        c.set_prompt("   ")
    with pytest.raises(TypeError, match="must be text"):
        c.set_prompt(42)
    with pytest.raises(ValueError, match="guidance rescale"):
        Controller(c.model, c.norms, c.text_encoder, rescale=1.5)
    with pytest.raises(ValueError, match="guidance interval"):
        Controller(c.model, c.norms, c.text_encoder, guidance_interval=(0.9, 0.1))
    assert Controller(c.model, c.norms, c.text_encoder, guidance_interval=[0, 1]).guidance_interval == (0.0, 1.0)


def test_episode_round_trip_and_corrupt_file(tmp_path):
    c = tiny_controller()
    run_episode(c, "two people bow.", 0.3)
    c.episode.save(tmp_path / "ep.npz")
    back = Episode.load(tmp_path / "ep.npz")
    np.testing.assert_allclose(np.asarray(back.qpos), np.asarray(c.episode.qpos), atol=1e-6)
    assert back.prompts == [(0, "two people bow.")]
    clip = back.to_clip("ep")
    np.testing.assert_allclose(clip.qpos(), np.asarray(back.qpos), atol=1e-6)
    assert clip.texts == ["two people bow."] and clip.fps == 30
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(ValueError, match="bad.npz"):
        Episode.load(tmp_path / "bad.npz")


def test_generate_command_without_a_checkpoint_names_the_command(tmp_path, capsys):
    code = main(["generate", "--prompt", "hi", "--seconds", "0.1", "--checkpoint", str(tmp_path / "none.safetensors"), "--json"])
    assert code == 2
    assert "interagent dit train" in capsys.readouterr().err


def save_tiny_checkpoint(path, name="sig3"):
    """A tiny untrained Inter-DiT checkpoint, as `interagent dit export` writes it."""
    from dataclasses import asdict

    from interagent import checkpoint
    from interagent.model.checkpoint import KIND, inter_dit_tensors

    c = tiny_controller(name=name)
    checkpoint.save(path, inter_dit_tensors(c.model.state_dict(), c.norms), {"kind": KIND, "model_config": asdict(c.cfg), "step": 0})


def test_probe_command_reports_the_texts_share_and_the_teacher_forced_error(tmp_path, capsys):
    from test_dit_training import _rollouts

    save_tiny_checkpoint(tmp_path / "tiny.safetensors")
    folder = _rollouts(tmp_path / "roll", n=2, frames=24)
    assert main(["dit", "probe", "--checkpoint", str(tmp_path / "tiny.safetensors"), "--rollouts", str(folder), "--split", "train",
                 "--count", "2", "--every", "10", "--threads", "1", "--json"]) == 0  # fmt: skip
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["rollouts"] == 2 and res["samples"] == 6  # frames 0, 10, 20 of each rollout
    assert 0.0 <= res["text_share"] < 1.0 and res["error_over_hold"] > 0
    sel = res["ig_selectivity"]  # the tiny sig3's IG attention on those states
    assert sel["rows"] > 0 and sel["chance"] == 0.5 and 0.0 <= sel["overlap"] <= 1.0 and 0.5 <= sel["kept_mass"] <= 1.0


@pytest.mark.slow
def test_generate_command_end_to_end(tmp_path, capsys):
    save_tiny_checkpoint(tmp_path / "tiny.safetensors")
    out = tmp_path / "ep.npz"
    assert main(["generate", "--prompt", "two people shake hands.", "--seconds", "0.5", "--checkpoint", str(tmp_path / "tiny.safetensors"),
                 "--out", str(out), "--threads", "1", "--start-gap", "2.5", "--json"]) == 0  # fmt: skip
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["steps"] == 15 and "fell" in res and res["rtf"] > 0
    qpos = np.asarray(Episode.load(out).qpos)
    assert len(qpos) == 15 and np.linalg.norm(qpos[0, 0, :2] - qpos[0, 1, :2]) == pytest.approx(2.5, abs=0.05)


@pytest.mark.parametrize("action", ["residual", "absolute"])
def test_predicted_actions_are_decoded_as_the_model_was_trained(action):
    """A model that predicts zeros (DiT's zero-initialised output layers) with zero-mean action
    statistics asks for 'no change' (residual: hold the current angles) or for the zero pose."""
    cfg = replace(named_config("sig3"), **TINY, action=action)
    model = InterDiT(cfg).eval()  # untrained: predicts x0 = 0
    dims = {"p": 223, "e": cfg.extero_dim, "a": 28}
    norms = {k: Normalizer(np.zeros(d, np.float32), np.ones(d, np.float32)) for k, d in dims.items()}
    c = Controller(model, norms, _Text(), execute=2)
    c.set_prompt("two people wave.")
    c.plan_actions()
    want = c.history[-1][0][:, 7:] if action == "residual" else np.zeros((2, 28))
    np.testing.assert_allclose(c.plan[0], want, atol=1e-5)
    np.testing.assert_allclose(c.plan[1], want, atol=1e-5)  # every action of the window is relative to q_n


def test_the_closed_loop_starts_in_the_rest_pose_of_the_clips():
    c = tiny_controller()
    np.testing.assert_allclose(c.history[-1][0], rest_pair_qpos(), atol=1e-9)


def test_an_episode_starts_at_the_gap_asked_for_and_keeps_it_on_reset():
    from interagent.metrics import pelvis_gap

    c = tiny_controller()
    assert pelvis_gap(c.history[-1][0]) == pytest.approx(1.0, abs=1e-6)
    c.reset(start_gap=2.8)  # where the approach clips start
    np.testing.assert_allclose(c.history[-1][0], rest_pair_qpos(2.8), atol=1e-9)
    run_episode(c, "two people walk towards each other.", 0.2)
    c.reset()  # the same gap again
    assert pelvis_gap(c.history[-1][0]) == pytest.approx(2.8, abs=1e-6)
    with pytest.raises(ValueError, match="start gap must be 0.4-4.0 m"):
        c.reset(start_gap=0.1)
    with pytest.raises(TypeError, match="number of metres"):
        c.reset(start_gap="far")
    assert c.start_gap == 2.8  # a refused gap changes nothing


@pytest.mark.slow
def test_dit_eval_starts_each_kind_where_its_clips_start(tmp_path, monkeypatch, capsys):
    from interagent.metrics import pelvis_gap
    from interagent.motion.library import MotionLibrary, build_dataset

    monkeypatch.setenv("INTERAGENT_DATA", str(tmp_path / "data"))
    build_dataset(tmp_path / "data" / "motions" / "v3", n_clips=4 * len(G.KINDS), seed=0, workers=1, progress=False)
    save_tiny_checkpoint(tmp_path / "tiny.safetensors")
    common = ["dit", "eval", "--checkpoint", str(tmp_path / "tiny.safetensors"), "--seconds", "0.1", "--threads", "1", "--json"]
    assert main([*common, "--start-gap", "data"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    lib = MotionLibrary.open_default()
    for kind in ("approach", "pat_shoulder"):
        want = np.median([pelvis_gap(lib.get(c).qpos()[0]) for c in lib.clip_ids("train", kind=kind)])
        assert res["data_gaps"][kind]["start_m"] == pytest.approx(want, abs=0.005)
        starts = [e["start_gap_m"] for e in res["episodes_detail"] if e["kind"] == kind]
        assert starts and all(s == pytest.approx(want, abs=0.01) for s in starts)
    assert res["data_gaps"]["approach"]["start_m"] > 2.4 > 1.2 > res["data_gaps"]["approach"]["end_m"]
    assert main([*common, "--limit", "2"]) == 0  # the shipped figures' protocol: every episode 1 m apart
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["start_gap"] == 1.0 and all(e["start_gap_m"] == 1.0 for e in res["episodes_detail"])
    assert main([*common, "--kinds", "approach", "hug"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {e["kind"] for e in res["episodes_detail"]} == {"approach", "hug"}
    assert set(res["per_kind"]) == {"approach", "hug"} and res["acted_out_and_standing"] == 0.0  # 0.1 s: nothing acted out yet
    assert all(e["acted_out_and_standing"] is False and "acted_out" in e for e in res["episodes_detail"])
    assert main([*common, "--kinds", "moonwalk"]) != 0 and "no held_out texts of kind moonwalk" in capsys.readouterr().err
    with pytest.raises(SystemExit) as refused:
        main([*common, "--start-gap", "far"])
    assert refused.value.code == 2 and "argument --start-gap: must be a number of metres in [0.4, 4] or 'data'" in capsys.readouterr().err
    assert main([*common, "--texts", "val", "--pairs", "3"]) == 0  # the val clips' first texts: what models are chosen on
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    val = [lib.get(c) for c in lib.clip_ids("val")]
    assert [e["text"] for e in res["episodes_detail"]] == [c.texts[0] for c in val] and res["texts"] == "val"
    # a sideways shove of agent 0 in every episode: the same episodes pushed differ from them unpushed
    assert main([*common, "--kinds", "hug", "--seconds", "0.3", "--push", "0.6", "--push-at", "0.1"]) == 0
    pushed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main([*common, "--kinds", "hug", "--seconds", "0.3"]) == 0
    still = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert pushed["push"] == {"mps": 0.6, "at_s": 0.1, "agent": 0} and still["push"] is None
    assert [e["extent_rad"] for e in pushed["episodes_detail"]] != [e["extent_rad"] for e in still["episodes_detail"]]
    # the balance guard (the shipped policy: none beside the tiny model) catches every hard-shoved agent, and says so
    assert main([*common, "--kinds", "hug", "--seconds", "0.3", "--push", "1.5", "--push-at", "0.1", "--guard"]) == 0
    guarded = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert guarded["guard"] is True and still["guard"] is False and "guarded_share" not in still
    assert guarded["guarded_share"] == 1.0 and all(e["guard_taken"] >= 1 for e in guarded["episodes_detail"])
    # the guard's takes saved for a balance policy to settle from: the half second before each
    takes = tmp_path / "takes.npz"
    assert main([*common, "--kinds", "hug", "--seconds", "1.0", "--push", "1.5", "--push-at", "0.7", "--guard", "--catches", str(takes)]) == 0
    caught = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    saved = np.load(takes)
    assert caught["catches"]["takes"] == len(saved["segments"]) >= 1 and saved["segments"].shape[1:] == (16, 2, 35)
    assert set(saved["kinds"]) == {"hug"} and all(s >= 21 for s in saved["steps"]) and "qpos" not in caught["episodes_detail"][0]
    assert main([*common, "--kinds", "hug", "--catches", str(takes)]) != 0
    assert "--catches saves where the balance guard took an agent: it needs --guard" in capsys.readouterr().err
    # several sampling seeds pooled, two worker processes: each seed's episodes are its own run's
    assert main([*common, "--kinds", "hug", "--seconds", "0.3", "--seed", "3"]) == 0
    three = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main([*common, "--kinds", "hug", "--seconds", "0.3", "--seeds", "0", "3", "--workers", "2"]) == 0
    pooled = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert pooled["seeds"] == [0, 3] and pooled["episodes"] == 2 * still["episodes"] and [p["seed"] for p in pooled["per_seed"]] == [0, 3]
    for seed, alone in ((0, still), (3, three)):
        assert [e["extent_rad"] for e in pooled["episodes_detail"] if e["seed"] == seed] == [e["extent_rad"] for e in alone["episodes_detail"]]


def test_a_push_of_the_evaluation_is_one_sideways_shove_of_agent_0():
    from interagent.evaluation.closed_loop import push_of

    (step, agent, v), = push_of(0.6, 2.0)
    assert step == 60 and agent == 0 and v.tolist() == [0.0, 0.6, 0.0]
    assert push_of(0.0, 2.0) == []


def test_the_prompts_clock_counts_control_steps_and_restarts_with_a_new_prompt():
    c = tiny_controller(seed=1)
    c.set_prompt("two people shake hands.")
    for _ in range(6):
        c.step()
    assert c._history_features()["clock"].item() == pytest.approx(6 / 30)
    c.set_prompt("two people hug.")
    assert c._history_features()["clock"].item() == 0.0
    c.reset()
    assert c.step_count == 0 and c._history_features()["clock"].item() == 0.0


def test_the_history_window_keeps_each_frames_features_and_equals_the_one_from_the_states():
    from interagent.control import history_window

    c = tiny_controller(seed=1)
    c.set_prompt("two people shake hands.")
    for _ in range(7):
        c.step()
    frames = [c.history[len(c.history) - 1 + o] for o in c.offsets]
    want = history_window(np.stack([f[0] for f in frames])[None], np.stack([f[1] for f in frames])[None], c.cfg, c.norms, 7 / 30)
    got = c._history_features()
    assert all(f.features is not None for f in frames)  # kept for the next samplings
    assert set(got) == set(want)
    for k in want:
        torch.testing.assert_close(got[k], want[k], atol=1e-6, rtol=1e-6)


def test_pooled_seeds_summarise_every_episode_and_give_each_seeds_rates():
    from interagent.evaluation.closed_loop import pooled_seeds, summarise

    def episode(kind, acted, fell):
        return {"kind": kind, "acted_out": acted, "acted_out_and_standing": acted and not fell, "fell": fell, "unstable": False, "fell_at_s": 1.0 if fell else None,
                **dict.fromkeys(("extent_vs_data", "extent_rad", "rtf", "floating_mm", "skating_mm", "jerk", "penetration_mm"), 1.0)}  # fmt: skip

    runs = [[episode("hug", True, False), episode("wave", False, True)], [episode("hug", True, True), episode("wave", True, False)]]
    results = [{"texts": "val", "guidance": 1.0, **summarise(r), "episodes_detail": r} for r in runs]
    pooled = pooled_seeds(results, [4, 9])
    assert pooled["per_seed"] == [{"seed": 4, "acted_out_and_standing": 0.5, "acted_out": 0.5, "no_fall_rate": 0.5},
                                  {"seed": 9, "acted_out_and_standing": 0.5, "acted_out": 1.0, "no_fall_rate": 0.5}]  # fmt: skip
    assert pooled["acted_out"] == 0.75 and pooled["seed_range"]["acted_out"] == [0.5, 1.0] and pooled["episodes"] == 4
    assert pooled["per_kind"]["hug"] == {"episodes": 2, "acted_out_and_standing": 0.5, "acted_out": 1.0, "no_fall_rate": 0.5}
    assert pooled["texts"] == "val" and pooled["guidance"] == 1.0 and {e["seed"] for e in pooled["episodes_detail"]} == {4, 9}
    with pytest.raises(ValueError, match="one result per seed"):
        pooled_seeds(results, [4])


def test_a_controller_reading_prompts_as_training_phrasings_conditions_on_the_phrasing():
    from interagent.model.text import NearestTextEncoder

    snapped = tiny_controller()
    snapped.text_encoder = NearestTextEncoder(_Text(), {"handshake": ["two people shake hands."], "wave": ["two people wave."]})
    snapped.set_prompt("two people wave.")
    assert snapped.text_snap and snapped.read_as[0] == "two people wave." and abs(snapped.read_as[1] - 1.0) < 1e-5
    torch.testing.assert_close(snapped.text, _Text().encode(["two people wave."]))
    plain = Controller(snapped.model, snapped.norms, _Text(), text_snap=True)  # the constructor wraps the encoder itself
    assert isinstance(plain.text_encoder, NearestTextEncoder) and plain.text_snap
    assert tiny_controller().read_as is None
