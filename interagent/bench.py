"""Benchmarks that print figures (never asserted in tests)."""

from __future__ import annotations

import time

import mujoco
import numpy as np


def bench_physics(seconds: float = 3.0) -> dict:
    """Raw mj_step throughput of the pair: one call with nstep (the fast path) and one Python
    call per step, both holding a standing PD target (the pair falls and lies on the floor
    part of the time, with ~30 contacts, as in training)."""
    from interagent.sim import constants as C
    from interagent.sim.scene import build_world

    world = build_world()
    m, d = world.model, world.data
    out = {}
    for mode in ("nstep", "python_loop"):
        world.reset()
        steps, ncon = 0, []
        start = time.perf_counter()
        while time.perf_counter() - start < seconds:
            if mode == "nstep":
                mujoco.mj_step(m, d, nstep=C.SUBSTEPS * 30)
                steps += C.SUBSTEPS * 30
            else:
                for _ in range(C.SUBSTEPS * 30):
                    mujoco.mj_step(m, d)
                steps += C.SUBSTEPS * 30
            ncon.append(d.ncon)
            if steps % (C.SUBSTEPS * 300) == 0:
                world.reset()
        rate = steps / (time.perf_counter() - start)
        out[f"{mode}_physics_steps_per_s"] = round(rate)
        out[f"{mode}_control_steps_per_s"] = round(rate / C.SUBSTEPS)
        out[f"{mode}_mean_contacts"] = round(float(np.mean(ncon)), 1)
    out["threads"] = 1
    return out


def bench_env(num_envs: int = 128, seconds: float = 5.0, rounds: int = 10, compile: bool = True) -> dict:
    """Control steps per second of the whole tracking env (physics, features, reward, resets;
    zero actions, no policy) against a bare batched mj_step loop over the same worlds: the
    states, controls and solver warm starts the env stepped through, replayed (loading a state
    is not timed). The two alternate in `rounds` slices of `seconds` each in all, so that a
    change in the machine's speed hits both alike. `compile=False` runs the env's tensor
    work op by op (see `EnvConfig.compile`)."""
    import mujoco.batch
    import torch

    from interagent.motion.library import MotionLibrary, PreviewLibrary
    from interagent.sim import constants as C
    from interagent.tracking.env import EnvConfig, TrackingEnv
    from interagent.tracking.reference import ReferenceBank

    torch.set_num_threads(2)
    try:
        lib = MotionLibrary.open_default()
        clips = [lib.get(c) for c in lib.clip_ids("train")[:200]]
    except FileNotFoundError:
        lib = PreviewLibrary(per_kind=3)
        clips = [lib.get(c) for c in lib.clip_ids()]
    env = TrackingEnv(ReferenceBank.from_clips(clips), EnvConfig(num_envs=num_envs, compile=compile))
    action = np.zeros((num_envs, 2, C.N_DOF))
    fields = ("qpos", "qvel", "ctrl", "qacc_warmstart")
    env_fields = dict(zip(fields, (env.qpos, env.qvel, env.ctrl, env.batch.bind("qacc_warmstart"))))
    for _ in range(10):
        env.step(action)
    recorded = []
    for _ in range(60):  # the states to replay
        ctrl = env.ctrl.copy()
        ctrl[:, env.ctrl_idx] = env.targets(action)
        recorded.append({**{k: v.copy() for k, v in env_fields.items()}, "ctrl": ctrl})
        env.step(action)
    batch = mujoco.batch.Batch(env.world.model, num_envs, nthread=env.cfg.threads, persistent=True)
    bound = {k: batch.bind(k) for k in fields}
    env_steps = raw_steps = 0
    env_time = raw_time = 0.0
    for _ in range(rounds):
        start = time.perf_counter()
        while time.perf_counter() - start < seconds / rounds:
            env.step(action)
            env_steps += num_envs
        env_time += time.perf_counter() - start
        busy = 0.0
        while busy < seconds / rounds:
            state = recorded[(raw_steps // num_envs) % len(recorded)]
            for k in fields:
                bound[k][:] = state[k]
            batch.forward(stage=mujoco.mjtStage.mjSTAGE_VEL)  # as the env's last step left it
            t0 = time.perf_counter()
            batch.step(nstep=C.SUBSTEPS, stage=mujoco.mjtStage.mjSTAGE_VEL)
            busy += time.perf_counter() - t0
            raw_steps += num_envs
        raw_time += busy
    env_rate, raw_rate = env_steps / env_time, raw_steps / raw_time
    return {"env_steps_per_s": round(env_rate), "raw_steps_per_s": round(raw_rate), "ratio": round(env_rate / raw_rate, 3), "num_envs": num_envs, "compiled": compile}


def bench_attention(base: str = "cpu", repeats: int = 30, ratio: float = 0.5) -> dict:
    """Wall time of one denoising step (both agents, the guided batch of 2) of Inter-DiT with
    sparse SIG attention at `ratio` against dense FIG attention at the same width, and of the
    window's IG attention layer alone; medians over `repeats` calls, history tokens excluded
    (a sampler encodes them once per sampling)."""
    from dataclasses import replace

    import torch

    from interagent.model.config import named_config
    from interagent.model.inter_dit import InterDiT
    from interagent.sim import constants as C

    out = {"base": base, "threads": torch.get_num_threads(), "ratio": ratio}
    calls = {}
    for name in ("sig3", "fig3"):
        cfg = named_config(f"{base}-{name}")
        if name == "sig3":
            cfg = replace(cfg, sparsity=ratio)
        torch.manual_seed(0)
        model = InterDiT(cfg).eval()
        b = 2  # conditional + unconditional copy
        x = {"p": torch.randn(b, 2, cfg.horizon, C.PROPRIO_DIM), "e": torch.randn(b, 2, cfg.horizon, cfg.extero_dim),
             "a": torch.randn(b, 2, cfg.horizon, C.ACTION_DIM)}  # fmt: skip
        hist = {"p": torch.randn(1, 2, cfg.history_tokens, C.PROPRIO_DIM), "e": torch.randn(1, 2, cfg.history_tokens, cfg.extero_dim),
                "clock": torch.zeros(1)}  # fmt: skip
        t, text = torch.full((b,), 500), torch.randn(b, cfg.text_dim)
        with torch.no_grad():
            tokens = model.history_cues(hist).repeat(2)
        q_in = torch.randn(2 * b, cfg.width)
        e_in = x["e"].reshape(2 * b, cfg.horizon, -1)
        calls[name] = (lambda m=model, x=x, t=t, text=text, tokens=tokens: m(x, t, text, tokens),
                       lambda m=model, e=e_in, q=q_in: m.window_extero(e, q))  # fmt: skip
    times = {f"{n}_{w}": [] for n in calls for w in ("step", "layer")}
    with torch.no_grad():
        for _ in range(repeats + 3):  # interleaved, so that load changes hit both alike
            for name, (step, layer) in calls.items():
                for what, fn in (("step", step), ("layer", layer)):
                    t0 = time.perf_counter()
                    fn()
                    times[f"{name}_{what}"].append(time.perf_counter() - t0)
    for name in calls:
        out[f"{name}_ms_per_denoise_step"] = round(1000 * float(np.median(times[f"{name}_step"][3:])), 3)
        out[f"{name}_ms_ig_attention_layer"] = round(1000 * float(np.median(times[f"{name}_layer"][3:])), 3)
    out["sig_over_fig_step"] = round(out["sig3_ms_per_denoise_step"] / out["fig3_ms_per_denoise_step"], 3)
    return out


def bench_control(make_controller, make_batched, paths: tuple[str, ...] = ("reference", "fast"), seconds: float = 10.0, rounds: int = 4,
                  pairs: int = 0, prompt: str = "two people shake hands.") -> dict:
    """The closed loop of one pair on each inference path (rules.INFERENCE_PATHS; the same episode,
    the same numbers to float tolerance), in `rounds` interleaved slices of `seconds` in all,
    so that a change in the machine's speed hits every path alike: per path the ms per
    denoising step, the real-time factor and where the time goes, and the ratios against the
    first path. With `pairs` N, also N pairs together in one batched closed loop: simulated
    seconds of all pairs per wall second. `make_controller(path)` / `make_batched(N)` build them."""
    from interagent.control import run_episode
    from interagent.sim import constants as C

    controllers = {p: make_controller(p) for p in paths}
    for c in controllers.values():  # warm-up (and compiling, for the compiled path)
        run_episode(c, prompt, 0.2)
    keys = ("physics_s", "features_s", "sampling_s", "other_s", "wall_s")
    totals = {p: dict.fromkeys(keys, 0.0) | {"steps": 0, "denoised": 0} for p in paths}
    for _ in range(rounds):
        for p, c in controllers.items():
            c.reset()
            before = c.denoised
            res = run_episode(c, prompt, seconds / rounds)
            for k in keys + ("steps",):
                totals[p][k] += res[k]
            totals[p]["denoised"] += c.denoised - before
    out = {"seconds": seconds, "rounds": rounds}
    for p, c in controllers.items():
        t = totals[p]
        out[p] = {"ms_per_denoise_step": round(1000 * t["sampling_s"] / t["denoised"], 2), "rtf": round(t["steps"] / C.CONTROL_HZ / t["wall_s"], 3),
                  "split": {k: round(t[k] / t["wall_s"], 3) for k in keys[:-1]}, "compiled": getattr(c.net, "compiled", None) is not None and not getattr(c.net, "failed", False)}  # fmt: skip
    first = paths[0]
    for p in paths[1:]:
        out[f"{p}_speedup_per_step"] = round(out[first]["ms_per_denoise_step"] / out[p]["ms_per_denoise_step"], 2)
        out[f"{p}_speedup_rtf"] = round(out[p]["rtf"] / out[first]["rtf"], 2)
    c = controllers[paths[-1]]
    out["execute"], out["denoise_steps"], out["width"] = c.execute, c.steps, c.cfg.width
    if pairs:
        from interagent.batched_control import Job
        from interagent.rules import REST_GAP

        b = make_batched(pairs)
        jobs = [Job(prompt, REST_GAP, s) for s in range(pairs)]
        b.run(jobs, 0.2)  # warm-up
        res = b.run(jobs, seconds)
        wall = res[0]["wall_s"]
        out["batched"] = {"pairs": pairs, "sim_s_per_wall_s": res[0]["batch_rtf"], "wall_s": wall,
                          "split": {k: round(v / wall, 3) for k, v in b.timing.items()}}  # fmt: skip
    return out


def bench_checkpoint_control(checkpoint: str, variant: str = "sig3", width: int | None = None, seed: int = 0, threads: int = 2,
                             compile: bool = False, seconds: float = 10.0, rounds: int = 4, pairs: int = 0, **sampling) -> dict:  # fmt: skip
    """`bench_control` of the Inter-DiT checkpoint on the reference and fast paths (and the
    compiled one with `compile`); without the checkpoint (or with `width`), of an untrained
    model of the variant's size (or of that width). `sampling`: the sampler's settings
    (steps, guidance, execute, rescale, guidance_interval)."""
    from pathlib import Path

    from interagent.batched_control import BatchedController
    from interagent.control import Controller

    inference_paths = ("reference", "fast") + (("compiled",) if compile else ())
    trained = width is None and Path(checkpoint).is_file()
    if trained:
        from interagent.model.checkpoint import LoadedModels

        cache = LoadedModels()
        model = cache.get(checkpoint)[0]
        make = lambda p: Controller.from_checkpoint(checkpoint, cache=cache, seed=seed, path=p, **sampling)
        make_batched = lambda n: BatchedController.from_checkpoint(checkpoint, pairs=n, cache=cache, threads=threads, **sampling)
    else:
        from interagent.model.text import make_text_encoder

        model, norms = untrained_inter_dit(variant, width)
        sampling = {k: v for k, v in sampling.items() if k != "lead_in_before_act"}  # read beside a checkpoint only (control.with_lead_in)
        encoder = make_text_encoder(model.cfg.text_encoder)
        make = lambda p: Controller(model, norms, encoder, seed=seed, path=p, **sampling)
        make_batched = lambda n: BatchedController(model, norms, encoder, pairs=n, threads=threads, **sampling)
    res = bench_control(make, make_batched, inference_paths, seconds, rounds, pairs)
    return dict(res, trained_checkpoint=trained, parameters=sum(p.numel() for p in model.parameters()), threads=threads)


def untrained_inter_dit(variant: str = "sig3", width: int | None = None):
    """An untrained Inter-DiT of the named variant's size (or of `width`, a head per 32
    channels, at least 4) with unit normalisers: what a benchmark times without a checkpoint."""
    from dataclasses import replace

    import torch

    from interagent.features import Normalizer
    from interagent.model.config import named_config
    from interagent.model.inter_dit import InterDiT
    from interagent.sim import constants as C

    cfg = named_config(variant)
    cfg = replace(cfg, width=width, heads=max(4, width // 32)) if width else cfg
    torch.manual_seed(0)
    model = InterDiT(cfg).eval()
    dims = {"p": C.PROPRIO_DIM, "e": cfg.extero_dim, "a": C.ACTION_DIM}
    norms = {k: Normalizer(np.zeros(d, np.float32), np.ones(d, np.float32)) for k, d in dims.items()}
    return model, norms
