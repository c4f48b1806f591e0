"""`interagent bench studio`: the studio running a variant live, measured from one client.

A websocket client (`ui.wire`) counts the pose updates of the first body batch it receives:
that is the number of frames delivered to it, after viser drops frames a slow client cannot
take. The server's CPU share is its process CPU time over the wall time (1.0 = one core busy), the
runs' share that of the live runs' processes (interagent/session_process.py).
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

from ui.wire import BODY_NODE, WireClient


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def count_frames(port: int, seconds: float, node: str = BODY_NODE) -> dict:
    """Receive for `seconds` after the initial scene; frames = updates of `node`'s positions."""
    with WireClient(port, node) as c:
        c.receive(2.0)  # the initial scene first
        got = c.receive(seconds)
    wall = got["seconds"]
    return {"fps": round(got["frames"] / wall, 1), "messages_per_s": round(got["messages"] / wall, 1), "kbytes_per_s": round(got["bytes"] / wall / 1024, 1)}


def children_cpu_seconds() -> float:
    """CPU seconds used so far by this process's live children (the live runs' processes)."""
    import multiprocessing

    total = 0.0
    for child in multiprocessing.active_children():
        try:
            fields = Path(f"/proc/{child.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime
    return total


def bench_studio(variant: str = "sig3", seconds: float = 10.0, compare: str | None = None, threads: int = 1, inference: str = "fast") -> dict:
    """The studio as `app.py` runs it (`inference`: the controllers' path, compiled by default)."""
    import torch

    from interagent.motion.library import MotionLibrary, PreviewLibrary
    from ui.studio import create_studio
    from ui.variants import VariantStore

    torch.set_num_threads(threads)
    try:
        source = MotionLibrary.open_default()
    except FileNotFoundError:
        source = PreviewLibrary()
    port = free_port()
    app = create_studio(source, port=port, verbose=False, variants=VariantStore(threads=threads, inference=inference))
    try:
        app.start()
        app.gui.variant.value = variant
        if compare:
            app.gui.compare.value, app.gui.variant_b.value = True, compare
        if not app.run_prompt("two people shake hands."):
            raise RuntimeError(app.gui.status.content)
        deadline = time.monotonic() + 300  # loading, and compiling the first time
        while (app.session is None or app.session.head < 2) and time.monotonic() < deadline:
            time.sleep(0.05)
        cpu0, runs0, wall0, frames0 = os.times(), children_cpu_seconds(), time.monotonic(), app.session.head
        delivered = count_frames(port, seconds)
        cpu1, runs1, wall = os.times(), children_cpu_seconds(), time.monotonic() - wall0
        sim_frames = app.session.head - frames0
        figures = app.session.figures()
    finally:
        app.close()
    cpu = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    return {"variant": variant, "compare": compare, "inference": inference, **delivered, "target_fps": 30,
            "server_cpu_share": round(cpu / wall, 2), "runs_cpu_share": round((runs1 - runs0) / wall, 2),
            "cpu_share_of_machine": round((cpu + runs1 - runs0) / wall / (os.cpu_count() or 1), 2),
            "simulated_frames_per_s": round(sim_frames / wall, 1), "rtf": [f["rtf"] for f in figures]}  # fmt: skip
