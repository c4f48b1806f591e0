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


def bench_env(num_envs: int = 128, seconds: float = 5.0) -> dict:
    """Control steps per second of the whole tracking env (physics, features, reward, resets;
    zero actions, no policy) against a bare batched mj_step loop over the same worlds."""
    import mujoco.batch
    import torch

    from interagent.motion.dataset import MotionLibrary, PreviewLibrary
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
    env = TrackingEnv(ReferenceBank.from_clips(clips), EnvConfig(num_envs=num_envs))
    action = np.zeros((num_envs, 2, C.N_DOF))
    for _ in range(10):
        env.step(action)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.step(action)
        steps += num_envs
    env_rate = steps / (time.perf_counter() - start)
    # The same worlds in a bare loop: the env's states, stepped with the same controls.
    batch = mujoco.batch.Batch(env.world.model, num_envs, nthread=2, persistent=True)
    qpos, qvel, ctrl = batch.bind("qpos"), batch.bind("qvel"), batch.bind("ctrl")
    qpos[:], qvel[:], ctrl[:] = env.qpos, env.qvel, env.ctrl
    batch.forward()
    snapshot = (qpos.copy(), qvel.copy())
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        batch.step(nstep=C.SUBSTEPS)
        steps += num_envs
        if steps % (num_envs * 30) == 0:  # keep the pairs in the same kind of states
            qpos[:], qvel[:] = snapshot
            batch.forward()
    raw_rate = steps / (time.perf_counter() - start)
    return {"env_steps_per_s": round(env_rate), "raw_steps_per_s": round(raw_rate), "ratio": round(env_rate / raw_rate, 3), "num_envs": num_envs}
