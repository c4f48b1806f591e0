"""`interagent bench soak`: the studio under a day's use, compressed into minutes.

The studio drives the main model live while K browser-like websocket clients (`ui.wire`)
connect, read frames for a while, leave and come back; every few seconds the prompt changes
(good prompts and bad ones: empty, too long, not English, not text), an agent is pushed or the
episode is reset. The report: memory (resident set) at the start, the end and its peak, with
the slope over the second half; frames delivered per client and the slowest stretch each saw;
every unexpected error (an exception out of a studio call, a display error, a client that
stopped receiving).
"""

from __future__ import annotations

import random
import threading
import time

import numpy as np
import psutil

GOOD = ("two people shake hands.", "two people hug.", "one person waves at the other.", "two people bow to each other.",
        "one person pushes the other.", "the two walk towards each other.", "two people high five.")  # fmt: skip
BAD = ("", "   ", "x" * 400, "两个人握手", 42, None)
"""Prompts the studio must refuse (or flag) with a message, never with an exception."""
WARMUP_S = 20.0
"""Memory is measured from here on: the first seconds load the model and fill caches."""


def _client(port: int, stop: threading.Event, seed: int, stats: dict, errors: list) -> None:
    """Connect, read 5-25 s, leave for 0.5-2 s, again, until `stop`."""
    from ui.wire import WireClient

    rng = random.Random(seed)
    while not stop.is_set():
        try:
            with WireClient(port) as c:
                c.receive(2.0)  # the initial scene
                stretch = c.receive(rng.uniform(5.0, 25.0))
        except Exception as err:  # noqa: BLE001  a client that cannot connect or read is a finding
            if not stop.is_set():
                errors.append(f"client {seed}: {type(err).__name__}: {err}")
            continue
        fps = stretch["frames"] / max(stretch["seconds"], 1e-9)
        stats["connections"] += 1
        stats["frames"] += stretch["frames"]
        stats["seconds"] += stretch["seconds"]
        stats["slowest_fps"] = min(stats["slowest_fps"], fps)
        if stretch["frames"] == 0:
            errors.append(f"client {seed}: no frames in {stretch['seconds']:.1f} s")
        stop.wait(rng.uniform(0.5, 2.0))


def _act(app, rng: random.Random, errors: list, counts: dict) -> None:
    """One thing a user does: a good or a bad prompt, a push, a reset."""
    what = rng.choices(("good", "bad", "push", "reset"), weights=(4, 2, 2, 1))[0]
    counts[what] += 1
    try:
        if what == "good":
            if not app.run_prompt(rng.choice(GOOD)):
                errors.append(f"a good prompt was refused: {app.gui.status.content}")
        elif what == "bad":
            if app.run_prompt(rng.choice(BAD)) and not app.gui.status.content:
                errors.append("a bad prompt ran without a word")
        elif what == "push" and app.session is not None:
            app.push(rng.choice((0, 1)))
        elif what == "reset" and app.session is not None:
            app.reset_live()
    except Exception as err:  # noqa: BLE001
        errors.append(f"{what}: {type(err).__name__}: {err}")


def _studio(variants, source, errors: list):
    """The studio on a free port, its display errors also written to `errors`."""
    from interagent.motion.library import MotionLibrary, PreviewLibrary
    from ui.bench import free_port
    from ui.studio import create_studio
    from ui.variants import VariantStore

    if source is None:
        try:
            source = MotionLibrary.open_default()
        except FileNotFoundError:
            source = PreviewLibrary()
    port = free_port()
    app = create_studio(source, port=port, verbose=False, variants=variants or VariantStore())
    said = app.say

    def say(text: str, error: bool = False) -> None:  # display errors are findings; refusals of bad input are not
        if error and "Display error" in text:
            errors.append(text)
        said(text, error)

    app.say = say
    return app, port


def _go_live(app, variant: str) -> None:
    """Run the first prompt and wait until the pair moves (the model and the text encoder load first)."""
    app.gui.variant.value = variant
    if not app.run_prompt(GOOD[0]):
        raise RuntimeError(app.gui.status.content)
    deadline = time.monotonic() + 180
    while (app.session is None or app.session.head < 2) and time.monotonic() < deadline:
        time.sleep(0.1)
    if app.session is None:
        raise RuntimeError(f"the studio did not go live: {app.gui.status.content}")


def soak(minutes: float = 30.0, tabs: int = 5, variant: str = "sig3", every_s: float = 4.0, seed: int = 0, threads: int = 2,
         log=print, variants=None, source=None) -> dict:  # fmt: skip
    """Run the soak for `minutes` with `tabs` clients (the shipped checkpoints and the motion
    library unless `variants` / `source` are given); returns `report`'s figures."""
    import torch

    torch.set_num_threads(threads)
    errors: list[str] = []
    app, port = _studio(variants, source, errors)
    proc, rng, stop = psutil.Process(), random.Random(seed), threading.Event()
    stats = [{"connections": 0, "frames": 0, "seconds": 0.0, "slowest_fps": float("inf")} for _ in range(tabs)]
    clients = [threading.Thread(target=_client, args=(port, stop, k, stats[k], errors), daemon=True) for k in range(tabs)]
    counts = {"good": 0, "bad": 0, "push": 0, "reset": 0}
    rss: list[tuple[float, float]] = []
    try:
        app.start()
        _go_live(app, variant)
        for t in clients:
            t.start()
        start = time.monotonic()
        next_act = start + every_s
        while (now := time.monotonic()) - start < 60.0 * minutes:
            if now >= next_act:
                _act(app, rng, errors, counts)
                next_act = now + every_s * rng.uniform(0.5, 1.5)
            rss.append((now - start, proc.memory_info().rss / 2**20))
            time.sleep(1.0)
            if len(rss) % 60 == 0:
                log(f"soak {(now - start) / 60:.1f}/{minutes:g} min  rss {rss[-1][1]:.0f} MB  frames {sum(s['frames'] for s in stats)}  errors {len(errors)}")
        episode_s = app.session.head / 30.0 if app.session else 0.0
    finally:
        stop.set()
        for t in clients:
            t.join(timeout=30)
        app.close()
    return report(rss, stats, errors, counts, minutes, tabs, episode_s)


def report(rss: list[tuple[float, float]], stats: list[dict], errors: list[str], counts: dict, minutes: float, tabs: int, episode_s: float) -> dict:
    """The soak's figures: memory from the end of the warm-up on, per-client delivery, errors."""
    t, m = np.array(rss).T if rss else (np.zeros(1), np.zeros(1))
    warm = m[t >= min(WARMUP_S, t[-1])]
    half = t >= t[-1] / 2
    slope = float(np.polyfit(t[half] / 60.0, m[half], 1)[0]) if half.sum() >= 3 else 0.0
    per_client = [{"connections": s["connections"], "frames": s["frames"], "fps": round(s["frames"] / max(s["seconds"], 1e-9), 1),
                   "slowest_fps": round(s["slowest_fps"], 1) if s["connections"] else None} for s in stats]  # fmt: skip
    return {"minutes": minutes, "tabs": tabs, "rss_start_mb": round(float(warm[0]), 1), "rss_end_mb": round(float(m[-1]), 1),
            "rss_peak_mb": round(float(m.max()), 1), "rss_peak_after_warmup_mb": round(float(warm.max()), 1), "rss_slope_mb_per_min": round(slope, 2),
            "frames": sum(s["frames"] for s in stats), "clients": per_client,
            "every_client_received": all(s["connections"] > 0 and s["frames"] > 0 for s in stats),
            "actions": counts, "last_episode_s": round(episode_s, 1), "errors": errors[:20], "error_count": len(errors)}  # fmt: skip
