"""A variant's closed-loop episodes for the evaluation tables, cached on disk
(`data/generations/<variant>-<hash of the checkpoint's weights and metadata>/`, one file per
prompt, start gap, seed, length and pinned agent), so that a rerun only runs what is missing."""

from __future__ import annotations

import hashlib
import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from interagent import paths
from interagent.checkpoint import checkpoint_hash
from interagent.rules import execution_suffix


def _method(checkpoint: str, baseline: str | None) -> str | None:
    """The baseline a file stands for: `baseline` where named, else by the file's kind (a
    tracker's checkpoint: retrieval + tracker; an InterGen++ or InterMask++ checkpoint: that
    model, tracked); None for an Inter-DiT."""
    from interagent.baselines import INTERGEN, INTERMASK, RETRIEVAL
    from interagent.baselines.kinematic import KIND as INTERGEN_KIND
    from interagent.baselines.masked import KIND as INTERMASK_KIND
    from interagent.checkpoint import read_kind
    from interagent.tracking.policy import KIND

    if baseline is not None:
        return baseline
    return {KIND: RETRIEVAL, INTERGEN_KIND: INTERGEN, INTERMASK_KIND: INTERMASK}.get(read_kind(checkpoint))


def _folder(checkpoint: str, baseline: str | None, execution: str = "actions") -> Path:
    return paths.data_dir() / "generations" / f"{baseline or Path(checkpoint).stem}{execution_suffix(execution)}-{checkpoint_hash(checkpoint, 12)}"


@lru_cache(maxsize=2)
def _controller(checkpoint: str, pairs: int, baseline: str | None = None, execution: str = "actions"):
    """The batched closed loop of an Inter-DiT checkpoint with `execution` (rules.EXECUTIONS:
    the tracker beside the checkpoint, else the shipped one); for a baseline (`_method`) that
    baseline with the tracker beside its file (one pair at a time: the tracker runs several
    times faster than real time); the physics uses as many threads as torch was given."""
    import torch

    from interagent.baselines import tracked_controller
    from interagent.batched_control import BatchedController

    baseline = _method(checkpoint, baseline)
    if baseline is not None:
        return tracked_controller(baseline, Path(checkpoint).parent, lib=_library())
    return BatchedController.from_checkpoint(checkpoint, pairs=pairs, threads=torch.get_num_threads(), execution=execution)


@lru_cache(maxsize=1)
def _library():
    from interagent.motion.library import MotionLibrary

    return MotionLibrary.open_default()


def _read_cached(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {"qpos": z["qpos"], **json.loads(bytes(z["info"]).decode())}


def _write_cached(path: Path, qpos: np.ndarray, info: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, qpos=np.asarray(qpos, dtype=np.float32), info=np.frombuffer(json.dumps(info).encode(), np.uint8))
    tmp.rename(path)


def generate(checkpoint, prompts: list[tuple], seconds: float, pairs: int = 32, progress: bool = True, name: str = "",
             baseline: str | None = None, execution: str = "actions") -> list[dict]:  # fmt: skip
    """Episodes of `seconds` for (text, start gap, seed[, pin]) prompts, from the cache where
    present, the missing ones `pairs` at a time in one batched closed loop
    (batched_control.py); pin: (agent, clip id) replayed by that agent. `baseline` names the
    method of a baseline's file (CLoSD and InterGen++ share one); `execution` how an Inter-DiT's
    windows drive the pair (cached apart from the others)."""
    from interagent.batched_control import Job, run_jobs

    ckpt = str(checkpoint)
    folder = _folder(ckpt, baseline, execution)
    jobs, files = [], []
    for text, gap, seed, *pin in prompts:
        pin = tuple(pin[0]) if pin and pin[0] is not None else None
        key = hashlib.sha1(json.dumps([text, round(gap, 3), seed, seconds] + ([list(pin)] if pin else [])).encode()).hexdigest()[:16]
        jobs.append((text, round(gap, 3), seed, pin))
        files.append(folder / f"{key}.npz")
    todo = [i for i, f in enumerate(files) if not f.is_file()]
    if todo:
        lib = _library() if any(jobs[i][3] for i in todo) else None
        batch = [Job(jobs[i][0], jobs[i][1], jobs[i][2], (jobs[i][3][0], lib.get(jobs[i][3][1])) if jobs[i][3] else None) for i in todo]

        def save(k: int, res: dict) -> None:
            text, gap, seed, pin = jobs[todo[k]]
            info = {"fell": bool(res["unstable"] or res["fell"]), "rtf": res["rtf"], "batch_rtf": res["batch_rtf"], "text": text, "gap": gap, "seed": seed,
                    "pin": list(pin) if pin else None}  # fmt: skip
            _write_cached(files[todo[k]], res["qpos"], info)

        run_jobs(_controller(ckpt, min(pairs, len(todo)), baseline, execution), batch, seconds, on_done=save, progress=progress, desc=f"{name} episodes ({len(todo)} to run)")
    return [_read_cached(f) for f in files]


def _cached_figure(cache: Path, key: list, compute):
    """A figure kept in the JSON file `cache` under `key`, computed (and written) where missing."""
    key = json.dumps(key)
    known = json.loads(cache.read_text()) if cache.is_file() else {}
    if key not in known:
        known[key] = compute()
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_text(json.dumps(known))
    return known[key]


def single_pair_rtf(checkpoint, text: str, gap: float, seconds: float = 4.0, baseline: str | None = None, execution: str = "actions") -> float:
    """One pair's real-time factor: simulated seconds per wall second of one episode of
    `seconds` from `text` (the prompt included: a generating baseline plans its motion there),
    run alone by the method's single controller (Inter-DiT's default eager path), after one
    untimed prompt that loads what loads on first use. Measured once per checkpoint and cached
    beside its episodes: a figure of the machine that measured it."""
    import time

    from interagent.baselines import tracked_controller
    from interagent.control import Controller
    from interagent.sim import constants as C

    ckpt = str(checkpoint)

    def measure() -> float:
        method = _method(ckpt, baseline)
        c = Controller.from_checkpoint(ckpt, execution=execution) if method is None else tracked_controller(method, Path(ckpt).parent, lib=_library())
        c.set_prompt(text)  # loads what loads on first use (the text encoder), outside the timing
        c.reset(start_gap=gap)
        start = time.perf_counter()
        c.set_prompt(text)
        for _ in range(max(1, int(round(seconds * C.CONTROL_HZ)))):
            if c.step().unstable:
                break
        return round(len(c.episode.qpos) / C.CONTROL_HZ / (time.perf_counter() - start), 3)

    return _cached_figure(_folder(ckpt, baseline, execution) / "rtf.json", [text, round(gap, 3), seconds], measure)


def teacher_forced_share(checkpoint, rollouts: str, count: int = 24, every: int = 10) -> float:
    """An Inter-DiT's first predicted action, teacher-forced on `count` of the tracker's val
    rollouts in `rollouts` (every `every`-th frame, each with its own text), over holding the
    pose, during the interaction (`control.teacher_forced_error`): 1 is no better than standing
    still. It ranks what a model learnt where closed-loop episodes cannot (every one falls).
    Cached beside the model's episodes."""
    from interagent.control import Controller, teacher_forced_error
    from interagent.model.data import Rollouts

    ckpt = str(checkpoint)

    def measure() -> float:
        data = Rollouts.load(rollouts, split="val")
        return teacher_forced_error(Controller.from_checkpoint(ckpt), data, data.spread(count), every=every)["error_over_hold_during"]

    return _cached_figure(_folder(ckpt, None) / "teacher_forced.json", [str(Path(rollouts).resolve()), count, every], measure)
