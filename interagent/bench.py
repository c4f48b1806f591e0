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
