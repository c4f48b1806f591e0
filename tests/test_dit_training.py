"""Inter-DiT training data and trainer: windows, DDP equivalence, resuming."""

import json
import math
import os
from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from interagent.diffusion import CosineSchedule
from interagent.features import state_features
from interagent.model.checkpoint import load_inter_dit
from interagent.model.config import named_config
from interagent.model.data import Rollouts, WindowSampler, actor_first, actor_of
from interagent.model.train import InterDiTTrainer, TrainConfig, global_batch
from interagent.tracking.collect import write_shard

torch.set_num_threads(1)
TINY = dict(depth=1, width=32, heads=2, sig_heads=4, mlp_ratio=1.0, text_dim=8, history=24, history_samples=4)


def _rollouts(folder, n=3, frames=30, seed=0):
    """Synthetic rollouts in the collection format: a standing pair with drifting joints."""
    from interagent.sim.scene import build_world

    rng = np.random.default_rng(seed)
    base = build_world().get_qpos()
    rolls = []
    for r in range(n):
        qpos = np.repeat(base[None], frames, 0).astype(np.float32)
        qpos[:, :, 7:] += np.cumsum(rng.normal(0, 0.01, size=(frames, 2, 28)), 0)
        qvel = rng.normal(0, 0.1, size=(frames, 2, 34)).astype(np.float32)
        target = qpos[:, :, 7:] + 0.01
        rolls.append({"qpos": qpos, "qvel": qvel, "target": target, "clip_id": f"clip_{r}", "kind": "test",
                      "texts": [f"text {r} a", f"text {r} b"], "rollout": 0, "try": 1})  # fmt: skip
    folder.mkdir(parents=True, exist_ok=True)
    write_shard(folder / "shard_0000.npz", rolls, {f"clip_{r}": "train" for r in range(n)})
    return folder


def _sampler(folder, cfg):
    data = Rollouts.load(folder)
    g = torch.Generator().manual_seed(0)
    table = {t: torch.randn(cfg.text_dim, generator=g) for t in data.texts}
    return WindowSampler(data, cfg, table)


def test_windows_align_history_states_and_actions(tmp_path):
    cfg = replace(named_config("fig3"), **TINY)
    folder = _rollouts(tmp_path / "roll")
    sampler = _sampler(folder, cfg)
    x0, hist, text, texts = sampler.batch(5, np.random.default_rng(1))
    assert x0["p"].shape == (5, 2, 4, 223) and x0["e"].shape == (5, 2, 4, 675) and x0["a"].shape == (5, 2, 4, 28)
    assert hist["p"].shape == (5, 2, cfg.history_tokens, 223) and text.shape == (5, 8)
    # Rebuild one sample by hand: the same draws, raw frames, then normalise.
    rng = np.random.default_rng(1)
    d = sampler.data
    r = rng.choice(sampler.rollouts, size=5, p=sampler.weights)[0]
    length = np.diff(d.offsets)[r]
    n = int(rng.random(5)[0] * (length - 4))
    start = d.offsets[r]
    f = state_features(d.qpos[start + n + 1 : start + n + 5], d.qvel[start + n + 1 : start + n + 5], "fig")
    torch.testing.assert_close(x0["p"][0], sampler.norm["p"].normalize(f["p"]).transpose(0, 1))
    a = torch.from_numpy(d.target[start + n : start + n + 4] - d.qpos[start + n][None, :, 7:])  # a_n .. a_{n+3} - q_n
    torch.testing.assert_close(x0["a"][0], sampler.norm["a"].normalize(a).transpose(0, 1))
    absolute = _sampler(folder, replace(cfg, action="absolute"))
    x0_abs = absolute.batch(5, np.random.default_rng(1))[0]
    torch.testing.assert_close(x0_abs["a"][0], absolute.norm["a"].normalize(torch.from_numpy(d.target[start + n : start + n + 4])).transpose(0, 1))
    assert hist["clock"][0].item() == pytest.approx(n / 30)  # the prompt's clock: the anchor's second in its rollout
    hidx = start + np.maximum(n + np.array(cfg.history_offsets()), 0)  # before the start: first frame
    fh = state_features(d.qpos[hidx], d.qvel[hidx], "fig")
    torch.testing.assert_close(hist["e"][0], sampler.norm["e"].normalize(fh["e"]).transpose(0, 1))
    assert texts[0] in d.meta[r]["texts"]


def test_history_noise_perturbs_the_history_only(tmp_path):
    cfg = replace(named_config("fig3"), **TINY)
    sampler = _sampler(_rollouts(tmp_path / "roll"), cfg)
    sched = CosineSchedule(cfg.train_timesteps)
    clean = global_batch(sampler, TrainConfig(batch=16), cfg, 3, sched)
    noisy = global_batch(sampler, TrainConfig(batch=16, history_noise=0.2), cfg, 3, sched)
    for k in clean[0]:  # the window, its diffusion noise, timesteps and text are the same draws
        torch.testing.assert_close(noisy[0][k], clean[0][k])
        torch.testing.assert_close(noisy[4][k], clean[4][k])
    torch.testing.assert_close(noisy[2], clean[2])
    torch.testing.assert_close(noisy[3], clean[3])
    for k in ("p", "e"):
        delta = (noisy[1][k] - clean[1][k]).flatten(1)
        std = delta.std(dim=1)
        assert (std > 0).all() and (std < 0.2 * 1.05).all()  # a std per sample, at most the setting
        assert std.max() / std.min() > 2  # drawn per sample, not one level for the batch


def test_text_noise_turns_the_text_embeddings_only_and_keeps_their_norm(tmp_path):
    """Conditioning augmentation: each embedding turns by about the setting and keeps its
    norm; everything else in the batch is the same draw as without it."""
    cfg = replace(named_config("fig3"), **TINY)
    sampler = _sampler(_rollouts(tmp_path / "roll"), cfg)
    sched = CosineSchedule(cfg.train_timesteps)
    clean = global_batch(sampler, TrainConfig(batch=16), cfg, 3, sched)
    noisy = global_batch(sampler, TrainConfig(batch=16, text_noise=0.5), cfg, 3, sched)
    for k in clean[0]:
        torch.testing.assert_close(noisy[0][k], clean[0][k])
        torch.testing.assert_close(noisy[4][k], clean[4][k])
    for k in clean[1]:
        torch.testing.assert_close(noisy[1][k], clean[1][k])
    torch.testing.assert_close(noisy[3], clean[3])
    kept = clean[2].norm(dim=-1) > 0  # the rows the condition dropout left: still dropped with noise
    torch.testing.assert_close(noisy[2][~kept], clean[2][~kept])
    assert kept.any()
    torch.testing.assert_close(noisy[2][kept].norm(dim=-1), clean[2][kept].norm(dim=-1))
    cos = (noisy[2][kept] * clean[2][kept]).sum(-1) / clean[2][kept].norm(dim=-1) ** 2
    assert (cos < 0.99).all() and cos.mean() == pytest.approx(1 / math.sqrt(1 + 0.5**2), abs=0.08)


def _ddp_worker(rank, world, folder, init_file, out):
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world))
    torch.distributed.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    torch.set_num_threads(1)
    cfg = replace(named_config("fig3"), **TINY)  # no Gumbel noise: that, like dropout, is drawn per rank
    trainer = InterDiTTrainer(_sampler(folder, cfg), TrainConfig(batch=8, iterations=2, warmup=1), out / f"rank{rank}", model_cfg=cfg)
    losses = [trainer.train_step()["loss"]]
    grads = [p.grad.detach().clone() for p in trainer.model.parameters()]  # the first step's averaged gradient
    losses.append(trainer.train_step()["loss"])
    if rank == 0:
        torch.save({"losses": losses, "grads": grads}, out / "ddp.pt")
    # Both ranks reach here before either tears gloo down: a rank that closes its connections
    # while the other still uses them aborts it (seen once under heavy load).
    torch.distributed.barrier()
    torch.distributed.destroy_process_group()


@pytest.mark.slow
def test_ddp_with_two_gloo_processes_matches_one_process(tmp_path):
    folder = _rollouts(tmp_path / "roll")
    cfg = replace(named_config("fig3"), **TINY)
    single = InterDiTTrainer(_sampler(folder, cfg), TrainConfig(batch=8, iterations=2, warmup=1), tmp_path / "single", model_cfg=cfg)
    losses = [single.train_step()["loss"]]
    grads = [p.grad.detach().clone() for p in single.model.parameters()]
    losses.append(single.train_step()["loss"])
    mp.start_processes(_ddp_worker, args=(2, folder, tmp_path / "init", tmp_path), nprocs=2, join=True, start_method="spawn")
    ddp = torch.load(tmp_path / "ddp.pt")
    np.testing.assert_allclose(ddp["losses"], losses, rtol=1e-4)  # float summation order differs
    for a, b in zip(ddp["grads"], grads):  # (Adam would amplify float noise in near-zero gradients)
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-7)


def test_training_lowers_the_loss_and_resumes(tmp_path):
    folder = _rollouts(tmp_path / "roll", n=2)
    cfg = replace(named_config("fig3"), **TINY)
    tcfg = TrainConfig(batch=8, iterations=60, warmup=5, lr=3e-3, save_every=30)
    trainer = InterDiTTrainer(_sampler(folder, cfg), replace(tcfg, iterations=30), tmp_path / "run", model_cfg=cfg)
    trainer.run(log=lambda *_: None)
    again = InterDiTTrainer(_sampler(folder, cfg), tcfg, tmp_path / "run", model_cfg=cfg)
    assert again.step == 30
    again.run(log=lambda *_: None)
    assert again.step == 60
    losses = [h["loss"] for h in again.history]
    first = [h["loss"] for h in trainer.history[:10]]
    assert np.mean(losses[-10:]) < np.mean(first)
    model, norms, meta = load_inter_dit(tmp_path / "run" / "last.safetensors")
    assert meta["step"] == 60 and set(norms) == {"p", "e", "a"}


def test_export_ships_half_precision_weights_without_the_optimiser(tmp_path, capsys, monkeypatch):
    from interagent.cli import main

    folder = _rollouts(tmp_path / "roll", n=2)
    cfg = replace(named_config("sig3"), **TINY)
    trainer = InterDiTTrainer(_sampler(folder, cfg), TrainConfig(batch=4, iterations=2, warmup=1), tmp_path / "run", model_cfg=cfg)
    trainer.run(log=lambda *_: None)
    out = tmp_path / "ship.safetensors"
    assert main(["dit", "export", "--run", str(tmp_path / "run"), "--out", str(out), "--half", "--weights", "raw", "--json"]) == 0
    model, norms, meta = load_inter_dit(out)
    assert meta["step"] == 2 and out.stat().st_size < (tmp_path / "run" / "last.safetensors").stat().st_size / 4
    for (name, a), b in zip(model.named_parameters(), trainer.model.parameters()):
        torch.testing.assert_close(a, b.detach(), atol=2e-3, rtol=2e-3, msg=name)
    # By default the moving average of the weights ships.
    assert main(["dit", "export", "--run", str(tmp_path / "run"), "--out", str(out), "--json"]) == 0
    capsys.readouterr()
    model, _, meta = load_inter_dit(out)
    assert meta["weights"] == "ema" and model.cfg.guidance == cfg.guidance
    for name, a in model.state_dict().items():
        torch.testing.assert_close(a, trainer.ema[name], msg=name)
    # The sampling default can be set for the shipped model.
    args = ["--guidance", "7", "--guidance-interval", "0.2", "1"]
    assert main(["dit", "export", "--run", str(tmp_path / "run"), "--out", str(out), *args, "--json"]) == 0
    shipped = load_inter_dit(out)[0].cfg
    assert shipped.guidance == 7.0 and shipped.guidance_interval == (0.2, 1.0)
    bare = tmp_path / "bare"  # a name without the suffix gets it, its metadata beside it
    assert main(["dit", "export", "--run", str(tmp_path / "run"), "--out", str(bare), "--steps", "10", "--json"]) == 0
    assert (tmp_path / "bare.safetensors").is_file() and (tmp_path / "bare.json").is_file() and not bare.exists()
    assert load_inter_dit(tmp_path / "bare.safetensors")[0].cfg.sample_steps == 10
    assert main(["dit", "export", "--run", str(tmp_path / "run"), "--out", str(out), "--steps", "2", "--last-level", "0.1", "--json"]) == 0
    shipped = load_inter_dit(out)[0].cfg
    assert (shipped.sample_steps, shipped.sample_last_level) == (2, 0.1)
    assert out.stat().st_mode & 0o044 == 0o044  # readable by everyone who runs the studio, as its metadata
    # A shipped checkpoint exported again keeps its weights and where they came from.
    again = tmp_path / "again.safetensors"
    assert main(["dit", "export", "--run", str(out), "--out", str(again), "--last-level", "0.05", "--json"]) == 0
    capsys.readouterr()
    model_a, _, meta_a = load_inter_dit(again)
    model_o, _, meta_o = load_inter_dit(out)
    assert (meta_a["source_run"], meta_a["weights"], meta_a["step"]) == (meta_o["source_run"], meta_o["weights"], meta_o["step"])
    assert model_a.cfg.sample_last_level == 0.05 and model_a.cfg.sample_steps == 2
    # The blended execution's follow share ships with the model too, and its controllers run with it unless told otherwise.
    assert model_a.cfg.follow_share == 0.3
    assert main(["dit", "export", "--run", str(out), "--out", str(again), "--follow-share", "0.2", "--json"]) == 0
    capsys.readouterr()
    assert load_inter_dit(again)[0].cfg.follow_share == 0.2
    from interagent.batched_control import BatchedController
    from interagent.control import Controller
    from interagent.plan_tracking import LEGS

    for make in (lambda **kw: Controller.from_checkpoint(again, **kw), lambda **kw: BatchedController.from_checkpoint(again, pairs=1, **kw)):
        assert make(execution="blended").follow_share == 0.2
        assert make(execution="blended", follow_share=0.5).follow_share == 0.5
    np.testing.assert_allclose(Controller.from_checkpoint(again, execution="blended").weights, np.where(LEGS, 0.2, 0.0))
    # So does the onset sampler: a flag overrides one of its settings, the model's own fill in the rest.
    assert Controller.from_checkpoint(again).onset == (0.0, 20, 1.0)  # a model exported before it: none
    onset = ["--onset-s", "0.5", "--onset-steps", "12", "--onset-guidance", "2.5"]
    assert main(["dit", "export", "--run", str(out), "--out", str(again), *onset, "--json"]) == 0
    capsys.readouterr()
    for make in (lambda **kw: Controller.from_checkpoint(again, **kw), lambda **kw: BatchedController.from_checkpoint(again, pairs=1, **kw)):
        assert make().onset == (0.5, 12, 2.5)
        assert make(onset=(0.0, None, None)).onset == (0.0, 12, 2.5)
    # And the lead-in: its seconds ship in the config; 0 runs without one, the model's own needs the library.
    led = tmp_path / "led.safetensors"
    assert main(["dit", "export", "--run", str(again), "--out", str(led), "--lead-in", "1.0", "--json"]) == 0
    capsys.readouterr()
    assert load_inter_dit(led)[0].cfg.lead_in_s == 1.0 and load_inter_dit(led)[0].cfg.onset_s == 0.5  # the other defaults kept
    for make in (lambda **kw: Controller.from_checkpoint(led, **kw), lambda **kw: BatchedController.from_checkpoint(led, pairs=1, **kw)):
        assert make(lead_in=0.0).lead_in is None and make(lead_in=0.0).onset == (0.5, 12, 2.5)
    monkeypatch.setenv("INTERAGENT_DATA", str(tmp_path / "no_data"))
    with pytest.raises(FileNotFoundError, match="lead-in follows training clips"):
        Controller.from_checkpoint(led)
    for (name, a), b in zip(model_a.state_dict().items(), model_o.state_dict().values()):
        torch.testing.assert_close(a, b, msg=name)


def test_the_weights_moving_average_follows_the_weights_and_resumes(tmp_path):
    folder = _rollouts(tmp_path / "roll", n=2)
    cfg = replace(named_config("fig3"), **TINY)
    tcfg = TrainConfig(batch=4, iterations=4, warmup=1, lr=1e-2, ema=0.5, save_every=2)
    trainer = InterDiTTrainer(_sampler(folder, cfg), replace(tcfg, iterations=2), tmp_path / "run", model_cfg=cfg)
    before = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    trainer.train_step()
    for k, v in trainer.model.state_dict().items():  # one step of decay 0.5: halfway
        torch.testing.assert_close(trainer.ema[k], 0.5 * (before[k] + v), msg=k)
    trainer.run(log=lambda *_: None)
    again = InterDiTTrainer(_sampler(folder, cfg), tcfg, tmp_path / "run", model_cfg=cfg)
    for k in trainer.ema:
        torch.testing.assert_close(again.ema[k], trainer.ema[k], msg=k)


def test_teacher_forced_error_compares_the_first_action_with_the_recorded_one(tmp_path):
    from interagent.control import Controller, teacher_forced_error

    class _Text:
        dim = 8

        def encode(self, texts):
            return torch.ones(len(texts), 8)

    folder = _rollouts(tmp_path / "roll", n=2)
    cfg = replace(named_config("sig3"), **TINY)
    sampler = _sampler(folder, cfg)
    from interagent.model.inter_dit import InterDiT

    controller = Controller(InterDiT(cfg).eval(), sampler.norm, _Text())  # untrained: predicts the mean residual
    data = sampler.data
    res = teacher_forced_error(controller, data, [0, 1], every=5)
    frames = [n for r in (0, 1) for n in range(0, int(np.diff(data.offsets)[r]) - 1, 5)]
    assert res["samples"] == len(frames)
    want = np.mean([np.sqrt(np.mean((data.qpos[data.offsets[r] + n, :, 7:] - data.target[data.offsets[r] + n]) ** 2))
                    for r in (0, 1) for n in range(0, int(np.diff(data.offsets)[r]) - 1, 5)])  # fmt: skip
    assert res["hold_rms_rad"] == pytest.approx(want, abs=1e-4)
    # The untrained model asks for q_n + the mean residual, which is the recorded +0.01 here.
    assert res["action_rms_rad"] < 0.5 * res["hold_rms_rad"]


def test_a_run_saved_before_residual_actions_resumes_as_absolute(tmp_path):
    import json as _json

    from interagent.model.checkpoint import saved_config

    folder = _rollouts(tmp_path / "roll", n=2)
    cfg = replace(named_config("fig3"), **TINY, action="absolute")
    trainer = InterDiTTrainer(_sampler(folder, cfg), TrainConfig(batch=4, iterations=2, warmup=1), tmp_path / "run", model_cfg=cfg)
    trainer.run(log=lambda *_: None)
    meta_path = tmp_path / "run" / "last.json"
    meta = _json.loads(meta_path.read_text())
    del meta["model_config"]["action"]  # as written before the setting existed
    meta_path.write_text(_json.dumps(meta))
    assert saved_config(meta) == cfg
    again = InterDiTTrainer(_sampler(folder, cfg), TrainConfig(batch=4, iterations=3, warmup=1), tmp_path / "run", model_cfg=cfg)
    assert again.step == 2


def test_a_warm_start_takes_the_weights_and_normalisers_and_a_resumed_run_keeps_its_own(tmp_path):
    from interagent import checkpoint

    cfg = replace(named_config("sig3"), **TINY)
    first = InterDiTTrainer(_sampler(_rollouts(tmp_path / "a", n=2), cfg), TrainConfig(batch=4, iterations=3, warmup=1, lr=1e-2), tmp_path / "run_a", model_cfg=cfg)
    first.run(log=lambda *_: None)
    # Other rollouts (another seed, so other statistics): the new run keeps the old normalisers.
    other = _sampler(_rollouts(tmp_path / "b", n=3, seed=1), cfg)
    assert not np.allclose(other.norm["p"].mean, first.sampler.norm["p"].mean)
    tcfg = TrainConfig(batch=4, iterations=4, warmup=1, init=str(tmp_path / "run_a" / "last.safetensors"))
    warm = InterDiTTrainer(other, replace(tcfg, iterations=2), tmp_path / "run_b", model_cfg=cfg)
    assert warm.step == 0 and not warm.opt.state  # a new schedule and a fresh optimiser
    for k, v in first.model.state_dict().items():
        torch.testing.assert_close(warm.model.state_dict()[k], v, msg=k)
        torch.testing.assert_close(warm.ema[k], v, msg=k)
    for k in "pea":
        np.testing.assert_array_equal(warm.sampler.norm[k].mean, first.sampler.norm[k].mean)
    warm.run(log=lambda *_: None)
    # Resuming on the same data refits nothing: the run's own normalisers come back.
    again = InterDiTTrainer(_sampler(tmp_path / "b", cfg), tcfg, tmp_path / "run_b", model_cfg=cfg)
    assert again.step == 2
    np.testing.assert_array_equal(again.sampler.norm["e"].std, first.sampler.norm["e"].std)
    # A checkpoint of another model is refused by name.
    with pytest.raises(checkpoint.CheckpointError, match="width=32"):
        InterDiTTrainer(other, tcfg, tmp_path / "run_c", model_cfg=replace(cfg, width=64))


def test_dit_train_warm_starts_from_a_checkpoint_and_resumes_with_its_own_settings(tmp_path, monkeypatch, capsys):
    import json as _json

    from interagent.cli import main

    monkeypatch.setenv("INTERAGENT_DATA", str(tmp_path / "data"))  # the text-embedding cache
    folder = str(_rollouts(tmp_path / "roll", n=2))
    common = ["dit", "train", "--variant", "fig3", "--rollouts", folder, "--batch", "2", "--threads", "1", "--json"]
    assert main([*common, "--run", str(tmp_path / "a"), "--iterations", "1", "--warmup", "1"]) == 0
    first = str(tmp_path / "a" / "last.safetensors")
    # Warm-started without naming the variant (the command line's default is sig3): the run is
    # the fig3 it starts from, in its model and in its recorded name.
    plain = [c for c in common if c not in ("--variant", "fig3")]
    assert main([*plain, "--run", str(tmp_path / "b"), "--iterations", "2", "--until", "1", "--init", first, "--lr", "3e-5", "--warmup", "7"]) == 0
    assert _json.loads(capsys.readouterr().out.strip().splitlines()[-1])["variant"] == "fig3"
    assert main([*plain, "--run", str(tmp_path / "b"), "--iterations", "2"]) == 0  # resumed without the flags
    capsys.readouterr()
    meta = _json.loads((tmp_path / "b" / "last.json").read_text())
    assert meta["step"] == 2 and meta["train_config"]["lr"] == 3e-5 and meta["train_config"]["warmup"] == 7
    assert meta["train_config"]["model"] == "fig3" and meta["model_config"]["extero"] == "fig" and meta["model_config"]["streams"] == 3
    assert meta["train_config"]["init"] == first
    assert main([*common, "--run", str(tmp_path / "c"), "--init", str(tmp_path / "missing.safetensors")]) != 0
    assert "checkpoint not found" in capsys.readouterr().err and not (tmp_path / "c").exists()


def test_the_hold_weight_makes_the_interaction_dominate(tmp_path):
    from interagent.tracking.collect import write_shard

    cfg = replace(named_config("fig3"), **TINY)
    folder = _rollouts(tmp_path / "roll", n=3, frames=40)
    with np.load(folder / "shard_0000.npz") as z:  # the same rollouts, the clip ending at frame 10 of 40
        rolls = [{"qpos": z["qpos"][a:b], "qvel": z["qvel"][a:b], "target": z["target"][a:b], "clip_id": f"clip_{r}", "kind": "test",
                  "texts": ["t"], "rollout": 0, "try": 1, "hold_from_frame": 10} for r, (a, b) in enumerate(zip(z["offsets"][:-1], z["offsets"][1:]))]  # fmt: skip
    write_shard(folder / "shard_0000.npz", rolls, {f"clip_{r}": "train" for r in range(3)})
    data = Rollouts.load(folder)
    table = {"t": torch.zeros(cfg.text_dim)}
    even, weighted = WindowSampler(data, cfg, table), WindowSampler(data, cfg, table, hold_weight=0.2)
    assert even.hold_share() == pytest.approx(26 / 36)  # anchors 0..35, of which 10..35 in the hold
    assert weighted.hold_share() == pytest.approx(0.2 * 26 / (10 + 0.2 * 26))
    n = weighted.anchors(np.zeros(20000, np.int64), np.random.default_rng(0))
    assert n.min() >= 0 and n.max() <= 35 and (n >= 10).mean() == pytest.approx(weighted.hold_share(), abs=0.01)
    with pytest.raises(ValueError, match="hold weight"):
        WindowSampler(data, cfg, table, hold_weight=1.5)


def test_the_start_weight_draws_a_clips_first_second_more_often(tmp_path):
    from interagent.model.data import START_S

    cfg = replace(named_config("fig3"), **TINY)
    data = Rollouts.load(_rollouts(tmp_path / "roll", n=2, frames=100))  # anchors 0..95, no hold
    first = int(START_S * 30)
    table = {t: torch.zeros(cfg.text_dim) for t in data.texts}
    even, weighted = WindowSampler(data, cfg, table), WindowSampler(data, cfg, table, start_weight=4.0)
    rng = np.random.default_rng(0)
    n_even, n = (s.anchors(np.zeros(40000, np.int64), rng) for s in (even, weighted))
    assert (n_even < first).mean() == pytest.approx(first / 96, abs=0.01)
    assert (n < first).mean() == pytest.approx(4 * first / (4 * first + 96 - first), abs=0.01)
    assert n.min() >= 0 and n.max() <= 95 and (n >= first).any()
    with pytest.raises(ValueError, match="start weight"):
        WindowSampler(data, cfg, table, start_weight=0.5)


def test_phrasings_draw_a_share_of_the_texts_from_the_kinds_phrasings_with_the_clips_hand(tmp_path):
    from interagent.model.data import phrasing_texts
    from interagent.motion.texts import MORE_TRAIN, TRAIN, hand_of, phrasing_pool
    from interagent.tracking.collect import write_shard

    cfg = replace(named_config("fig3"), **TINY)
    folder = _rollouts(tmp_path / "roll", n=2, frames=40)
    own = [["two people shake hands with their left hands."], ["two people hug each other."]]
    with np.load(folder / "shard_0000.npz") as z:
        rolls = [{"qpos": z["qpos"][a:b], "qvel": z["qvel"][a:b], "target": z["target"][a:b], "clip_id": f"clip_{r}", "kind": kind,
                  "texts": own[r], "rollout": 0, "try": 1} for r, ((a, b), kind) in enumerate(zip(zip(z["offsets"][:-1], z["offsets"][1:]), ("handshake", "hug")))]  # fmt: skip
    write_shard(folder / "shard_0000.npz", rolls, {f"clip_{r}": "train" for r in range(2)})
    data = Rollouts.load(folder)
    texts = phrasing_texts(data)
    table = {t: torch.zeros(cfg.text_dim) for t in texts}
    assert hand_of(own[0]) == "left" and hand_of(own[1]) is None
    handshakes, hugs = phrasing_pool("handshake", "left"), phrasing_pool("hug", None)
    assert len(handshakes) == len(TRAIN["handshake"]) + len(MORE_TRAIN["handshake"]) and not any("right" in t.split() for t in handshakes)
    assert set(handshakes) | set(hugs) == set(texts)
    plain = WindowSampler(data, cfg, table).batch(64, np.random.default_rng(3))[3]
    assert WindowSampler(data, cfg, table, phrasings=0.0).batch(64, np.random.default_rng(3))[3] == plain  # off: the same batches as before
    drawn = WindowSampler(data, cfg, table, phrasings=0.5).batch(2000, np.random.default_rng(0))[3]
    theirs = [t for t in drawn if t not in own[0] + own[1]]
    assert 0.4 < len(theirs) / len(drawn) < 0.5  # half drawn from the pools, a few of those the clip's own phrasing again
    assert all(t in handshakes or t in hugs for t in drawn) and {t for t in drawn if t in hugs} - set(own[1])
    with pytest.raises(ValueError, match="another phrasing"):
        WindowSampler(data, cfg, table, phrasings=1.5)


def test_training_the_text_embedder_only_keeps_every_other_weight(tmp_path):
    cfg = replace(named_config("fig3"), **TINY)
    sampler = _sampler(_rollouts(tmp_path / "roll"), cfg)
    trainer = InterDiTTrainer(sampler, TrainConfig(batch=8, iterations=3, warmup=1, train_only="text"), tmp_path / "run", model_cfg=cfg)
    with torch.no_grad():  # as after training: adaLN-Zero's modulations and final layers start at zero, passing no gradient back
        for p in trainer.model.parameters():
            if not p.any():
                p.normal_(0.0, 0.05)
    before = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    for _ in range(3):
        trainer.train_step()
    after = trainer.model.state_dict()
    moved = {k for k in before if not torch.equal(before[k], after[k])}
    assert moved and all(k.startswith("text_embed.") for k in moved)
    assert {k for k in before if k.startswith("text_embed.") and k.endswith("weight")} <= moved
    with pytest.raises(ValueError, match="train_only"):
        InterDiTTrainer(sampler, TrainConfig(batch=8, train_only="blocks"), tmp_path / "other", model_cfg=cfg)


def test_more_training_phrasings_keep_away_from_the_held_out_and_val_paraphrases():
    from interagent.model.text import make_text_encoder
    from interagent.motion.texts import HELD_OUT, MORE_TRAIN, TRAIN, VAL_PARAPHRASES, filled

    assert set(MORE_TRAIN) == set(TRAIN)
    more, kept_apart = [t for _, t in filled(MORE_TRAIN)], [t for _, t in filled(HELD_OUT) + filled(VAL_PARAPHRASES)]
    assert not set(more) & (set(kept_apart) | {t for _, t in filled(TRAIN)})
    encoder = make_text_encoder("minilm")
    a = torch.nn.functional.normalize(torch.as_tensor(np.asarray(encoder.encode(more)), dtype=torch.float32), dim=-1)
    b = torch.nn.functional.normalize(torch.as_tensor(np.asarray(encoder.encode(kept_apart)), dtype=torch.float32), dim=-1)
    assert float((a @ b.T).max()) < 0.9  # no near copy of a wording kept for evaluation


def test_closed_loop_windows_are_anchored_where_the_tracker_acted(tmp_path):
    from interagent.tracking.collect import write_shard

    cfg = replace(named_config("fig3"), **TINY)
    folder = _rollouts(tmp_path / "roll", n=2, frames=40)
    with np.load(folder / "shard_0000.npz") as z:
        driver = np.zeros(len(z["qpos"]), np.uint8)
        driver[5:15] = 1  # Inter-DiT drove frames 5..14 of the first rollout
        rolls = [{"qpos": z["qpos"][a:b], "qvel": z["qvel"][a:b], "target": z["target"][a:b], "driver": driver[a:b], "clip_id": f"clip_{r}",
                  "kind": "test", "texts": ["t"], "rollout": 0, "try": 1} for r, (a, b) in enumerate(zip(z["offsets"][:-1], z["offsets"][1:]))]  # fmt: skip
    write_shard(folder / "shard_0000.npz", rolls, {f"clip_{r}": "train" for r in range(2)})
    data = Rollouts.load(folder)
    assert data.driver is not None and data.driver.sum() == 10
    assert Rollouts.load_many([folder, folder]).driver.sum() == 20
    sampler = WindowSampler(data, cfg, {"t": torch.zeros(cfg.text_dim)})
    drawn = []
    orig = sampler.driven
    sampler.driven = lambda frames: (drawn.append(frames.copy()), orig(frames))[1]
    sampler.batch(64, np.random.default_rng(0))
    final = drawn[-1]
    assert not orig(final).any()  # no window holds an action Inter-DiT executed
    assert orig(np.array([2, 11, 14, 15])).tolist() == [True, True, True, False]


def test_a_rollout_driven_nearly_throughout_is_passed_over_not_a_failure(tmp_path):
    """A failed attempt's prefix may hold no window the tracker executed: its draws go to
    other rollouts, as many times as a batch needs."""
    from interagent.tracking.collect import write_shard

    cfg = replace(named_config("fig3"), **TINY)
    folder = _rollouts(tmp_path / "roll", n=2, frames=40)
    with np.load(folder / "shard_0000.npz") as z:
        driver = np.zeros(len(z["qpos"]), np.uint8)
        driver[: z["offsets"][1]] = 1  # Inter-DiT drove every frame of the first rollout
        rolls = [{"qpos": z["qpos"][a:b], "qvel": z["qvel"][a:b], "target": z["target"][a:b], "driver": driver[a:b], "clip_id": f"clip_{r}",
                  "kind": "test", "texts": ["t"], "rollout": 0, "try": 1} for r, (a, b) in enumerate(zip(z["offsets"][:-1], z["offsets"][1:]))]  # fmt: skip
        first = int(z["offsets"][1])
    write_shard(folder / "shard_0000.npz", rolls, {f"clip_{r}": "train" for r in range(2)})
    sampler = WindowSampler(Rollouts.load(folder), cfg, {"t": torch.zeros(cfg.text_dim)})
    drawn = []
    orig = sampler.driven
    sampler.driven = lambda frames: (drawn.append(frames.copy()), orig(frames))[1]
    for seed in range(5):
        sampler.batch(64, np.random.default_rng(seed))  # once raised "too few frames the tracker drove"
        assert (drawn[-1] >= first).all()  # every window in the tracker's rollout


def test_a_checkpoint_from_before_the_text_mlp_and_the_clock_loads_as_it_was_trained(tmp_path):
    from interagent.model.checkpoint import LEGACY, load_inter_dit, saved_config

    folder = _rollouts(tmp_path / "roll", n=2)
    old = replace(named_config("sig3"), **TINY, text_embed="linear", clock_s=0.0)
    trainer = InterDiTTrainer(_sampler(folder, old), TrainConfig(batch=4, iterations=2, warmup=1), tmp_path / "run", model_cfg=old)
    trainer.run(log=lambda *_: None)
    meta_path = tmp_path / "run" / "last.json"
    meta = json.loads(meta_path.read_text())
    for key in ("text_embed", "clock_s"):  # as written before the settings existed
        del meta["model_config"][key]
    meta_path.write_text(json.dumps(meta))
    assert saved_config(meta) == old and LEGACY["text_embed"] == "linear"
    model = load_inter_dit(tmp_path / "run" / "last.safetensors")[0]
    assert isinstance(model.text_embed, torch.nn.Linear) and model.clock_embed is None
    x0, hist, text, _ = _sampler(folder, old).batch(2, np.random.default_rng(0))
    assert "clock" not in hist
    assert model(x0, torch.tensor([3, 400]), text, hist)["a"].shape == x0["a"].shape


def test_a_checkpoints_hash_covers_its_metadata(tmp_path):
    """Generations are cached per checkpoint hash: a re-export with another guidance (metadata
    only) is another checkpoint."""
    from interagent import checkpoint

    checkpoint.save(tmp_path / "a.safetensors", {"w": torch.ones(3)}, {"kind": "x", "guidance": 1.0})
    first = checkpoint.checkpoint_hash(tmp_path / "a.safetensors")
    checkpoint.save(tmp_path / "a.safetensors", {"w": torch.ones(3)}, {"kind": "x", "guidance": 4.0})
    assert checkpoint.checkpoint_hash(tmp_path / "a.safetensors") != first
    checkpoint.save(tmp_path / "a.safetensors", {"w": torch.ones(3)}, {"kind": "x", "guidance": 1.0})
    assert checkpoint.checkpoint_hash(tmp_path / "a.safetensors") == first


def test_residual_states_are_the_windows_change_from_the_current_frame_and_decode_back(tmp_path):
    from interagent.control import decode_states, replay_window
    from interagent.motion.clip import MotionClip, clip_qvel

    folder = _rollouts(tmp_path / "roll")
    cfg = replace(named_config("sig3_residual_state"), **TINY)
    sampler = _sampler(folder, cfg)
    assert "dp" in sampler.norm
    x0, hist, _, _ = sampler.batch(5, np.random.default_rng(1))
    absolute = _sampler(folder, replace(cfg, state="absolute"))
    x0_abs, hist_abs, _, _ = absolute.batch(5, np.random.default_rng(1))  # the same draws
    torch.testing.assert_close(hist["p"], hist_abs["p"])
    torch.testing.assert_close(x0["a"], x0_abs["a"])
    raw = absolute.norm["p"].denormalize(x0_abs["p"])
    now = absolute.norm["p"].denormalize(hist_abs["p"][:, :, -1:])  # the history's newest frame is the current one
    torch.testing.assert_close(sampler.norm["dp"].denormalize(x0["p"]), raw - now, atol=1e-4, rtol=1e-4)
    # the controllers' decoding gives the absolute states back, as the absolute model's does
    np.testing.assert_allclose(decode_states(x0["p"], hist["p"], sampler.norm, cfg), raw.numpy(), atol=1e-4)
    np.testing.assert_allclose(decode_states(x0_abs["p"], hist_abs["p"], absolute.norm, absolute.cfg), raw.numpy(), atol=1e-5)
    # a pinned agent's replay is written in the same terms: its change from the clip's current frame
    d = sampler.data
    q = d.qpos[:30].astype(np.float64)
    clip = MotionClip("test", "test", ["text"], q[:, :, :3], q[:, :, 3:7], q[:, :, 7:])
    rep = replay_window(clip, clip_qvel(clip), 1, 5, cfg, sampler.norm)
    p = state_features(clip.qpos()[5:10][None], clip_qvel(clip)[5:10][None], cfg.extero)["p"][0, :, 1]
    torch.testing.assert_close(sampler.norm["dp"].denormalize(rep), p[1:] - p[:1], atol=1e-4, rtol=1e-4)


def test_a_residual_state_run_saves_its_normaliser_and_an_old_checkpoint_loads_without_it(tmp_path):
    folder = _rollouts(tmp_path / "roll", n=2)
    cfg = replace(named_config("sig3_residual_state"), **TINY)
    trainer = InterDiTTrainer(_sampler(folder, cfg), TrainConfig(batch=4, iterations=2, warmup=1), tmp_path / "run", model_cfg=cfg)
    trainer.run(log=lambda *_: None)
    model, norms, meta = load_inter_dit(tmp_path / "run" / "last.safetensors")
    assert model.cfg.state == "residual" and set(norms) == {"p", "e", "a", "dp"}
    plain = replace(cfg, state="absolute")
    InterDiTTrainer(_sampler(folder, plain), TrainConfig(batch=4, iterations=2, warmup=1), tmp_path / "plain", model_cfg=plain).run(log=lambda *_: None)
    meta_path = tmp_path / "plain" / "last.json"
    old = json.loads(meta_path.read_text())
    del old["model_config"]["state"]  # as written before the setting existed
    meta_path.write_text(json.dumps(old))
    model, norms, _ = load_inter_dit(tmp_path / "plain" / "last.safetensors")
    assert model.cfg.state == "absolute" and set(norms) == {"p", "e", "a"}


def test_export_averages_a_model_with_its_fine_tune_and_refuses_other_models(tmp_path, capsys):
    from interagent.cli import main

    folder = _rollouts(tmp_path / "roll", n=2)
    cfg = replace(named_config("sig3"), **TINY)
    tcfg = TrainConfig(batch=4, iterations=2, warmup=1, lr=1e-2)
    InterDiTTrainer(_sampler(folder, cfg), tcfg, tmp_path / "a", model_cfg=cfg).run(log=lambda *_: None)
    start = tmp_path / "a.safetensors"
    assert main(["dit", "export", "--run", str(tmp_path / "a"), "--out", str(start), "--json"]) == 0
    tuned = InterDiTTrainer(_sampler(folder, cfg), replace(tcfg, init=str(start)), tmp_path / "b", model_cfg=cfg)
    tuned.run(log=lambda *_: None)
    out = tmp_path / "mix.safetensors"
    args = ["dit", "export", "--run", str(start), "--average", str(tmp_path / "b" / "last.safetensors"), "--out", str(out)]
    assert main([*args, "--average-share", "0.25", "--half", "--json"]) == 0
    capsys.readouterr()
    model, norms, meta = load_inter_dit(out)
    a, b = load_inter_dit(start)[0].state_dict(), tuned.ema
    for name, v in model.state_dict().items():  # 3/4 the start, 1/4 its fine-tune's moving average
        torch.testing.assert_close(v, 0.75 * a[name] + 0.25 * b[name], atol=2e-3, rtol=2e-3, msg=name)
    assert meta["averaged_with"] == [{"checkpoint": str(tmp_path / "b" / "last.safetensors"), "step": 2, "source_run": str(tmp_path / "b" / "last.safetensors"),
                                      "share": 0.25}]  # fmt: skip
    assert not torch.equal(model.state_dict()[name], a[name].half().float())
    # Exported again with other sampling defaults, the average keeps its weights and its ingredients.
    again = tmp_path / "again.safetensors"
    assert main(["dit", "export", "--run", str(out), "--out", str(again), "--last-level", "0.05", "--json"]) == 0
    capsys.readouterr()
    assert load_inter_dit(again)[2]["averaged_with"] == meta["averaged_with"]
    # Another model's weights or another data's normalisers would read other inputs: refused, named.
    other = _rollouts(tmp_path / "other", n=2, seed=5)
    InterDiTTrainer(_sampler(other, cfg), tcfg, tmp_path / "c", model_cfg=cfg).run(log=lambda *_: None)
    assert main([*args[:5], str(tmp_path / "c" / "last.safetensors"), *args[6:]]) == 2
    assert "holds other normalisers" in capsys.readouterr().err
    wide = replace(cfg, width=48)
    InterDiTTrainer(_sampler(folder, wide), tcfg, tmp_path / "d", model_cfg=wide).run(log=lambda *_: None)
    assert main([*args[:5], str(tmp_path / "d" / "last.safetensors"), *args[6:]]) == 2
    assert "holds another model (width=48)" in capsys.readouterr().err
    assert main([*args, "--average-share", "1"]) == 2
    assert "strictly between 0 and 1" in capsys.readouterr().err
    assert main([*args[:4], *args[6:], "--average-share", "0.5"]) == 2
    assert "needs checkpoints to average with" in capsys.readouterr().err


def test_the_actor_goes_to_slot_0_and_a_model_without_roles_takes_them_on(tmp_path):
    cfg = replace(named_config("sig3"), **TINY)
    data = Rollouts.load(_rollouts(tmp_path / "a", n=3))
    r = 1  # agent 1 of rollout 1 moves most: its joints travel five times as far
    lo, hi = data.offsets[r], data.offsets[r + 1]
    data.qpos[lo:hi, 1, 7:] = data.qpos[lo, 1, 7:] + 5 * (data.qpos[lo:hi, 0, 7:] - data.qpos[lo, 0, 7:])
    before = data.qpos.copy()
    canon = actor_first(data)  # no library: each rollout's own frames say who acts
    assert canon.meta[r]["actor"] == 1 and actor_of(canon.qpos[lo:hi]) == 0
    np.testing.assert_array_equal(canon.qpos[lo:hi], before[lo:hi, ::-1])
    np.testing.assert_array_equal(canon.target[lo:hi], data.target[lo:hi, ::-1])
    np.testing.assert_array_equal(data.qpos, before)  # the input is kept
    for other in (0, 2):
        a, b = data.offsets[other], data.offsets[other + 1]
        np.testing.assert_array_equal(canon.qpos[a:b], before[a:b, ::-1] if canon.meta[other]["actor"] else before[a:b])
    # A run with roles warm-started from a model without them keeps its weights; the roles start opposite.
    from interagent.model.inter_dit import ROLE_NORM, initial_roles

    first = InterDiTTrainer(_sampler(tmp_path / "a", cfg), TrainConfig(batch=4, iterations=2, warmup=1, lr=1e-2), tmp_path / "run_a", model_cfg=cfg)
    first.run(log=lambda *_: None)
    init = TrainConfig(batch=4, iterations=2, warmup=1, init=str(tmp_path / "run_a" / "last.safetensors"))
    warm = InterDiTTrainer(_sampler(tmp_path / "a", cfg), init, tmp_path / "run_b", model_cfg=replace(cfg, agent_roles=True))
    roles = initial_roles(cfg.width)
    assert torch.equal(warm.model.role_pos.detach(), roles) and torch.allclose(roles[0], -roles[1])
    assert float(roles[0].norm()) == pytest.approx(ROLE_NORM)
    for k, v in first.model.state_dict().items():
        torch.testing.assert_close(warm.model.state_dict()[k], v, msg=k)
    before = warm.model.role_pos.detach().clone()
    warm.run(log=lambda *_: None)
    assert not torch.equal(warm.model.role_pos.detach(), before)  # learnt, at its own rate
    from interagent.model.train import ROLE_LR_SCALE

    rest, roles = warm.opt.param_groups
    assert roles["params"][0] is warm.model.role_pos and roles["lr"] == pytest.approx(ROLE_LR_SCALE * rest["lr"]) and rest["lr"] > 0
    again = InterDiTTrainer(_sampler(tmp_path / "a", cfg), replace(init, iterations=3), tmp_path / "run_b", model_cfg=replace(cfg, agent_roles=True))
    assert again.step == 2 and again.model_cfg.agent_roles
    torch.testing.assert_close(again.model.role_pos, warm.model.role_pos)
    torch.testing.assert_close(again.opt.state[again.model.role_pos]["exp_avg"], warm.opt.state[warm.model.role_pos]["exp_avg"])
