"""A live run in a process of its own: `ProcessRun` is a `LiveRun` (interagent/session.py) whose
controller lives in a spawned child process, so that sampling, physics and the tracker run
beside the studio's drawing (which then holds the interpreter alone) and each run of a
side-by-side session gets a core of its own.

The child builds its controller from a picklable factory (`factory(progress=...)` returns a
Controller) and answers one request at a time over a pipe; the parent mirrors what the display
reads every frame (each step's qpos and attention, the start state after a reset) and asks the
child for the rest (the whole episode, to save it or pin an agent to it). A step is begun and
ended separately, so the session can start every run's step before waiting for any. An error
in the child comes back as the same exception (its type and message); a child that dies is
reported by name and exit code.
"""

from __future__ import annotations

import multiprocessing
import threading
import time
from collections.abc import Callable

import numpy as np

from interagent.session import LiveRun, body_positions, no_attention

READY_TIMEOUT_S = 600.0
"""Loading a variant in the child (imports, weights, the text encoder; compiling, with the
compiled path) gives up after this long."""


def _portable(err: BaseException) -> BaseException:
    """`err` if it survives pickling, else a RuntimeError with its type and message."""
    import pickle

    try:
        pickle.loads(pickle.dumps(err))
        return err
    except Exception:  # noqa: BLE001  any exception that cannot cross the pipe as itself
        return RuntimeError(f"{type(err).__name__}: {err}")


def _describe(c) -> dict:
    """What the parent mirrors of a fresh controller."""
    return {"qpos": c.world.get_qpos(), "zero_attention": no_attention(c), "can_react": bool(c.can_react),
            "guidance": getattr(c, "guidance", None), "temperature": getattr(c, "temperature", None), "onset": getattr(c, "onset", None), "start_gap": float(c.start_gap)}  # fmt: skip


def _step(c) -> dict:
    ep = c.episode
    nq, na = len(ep.qpos), len(ep.attention)
    t0 = time.perf_counter()
    info = c.step()
    seconds = time.perf_counter() - t0
    xpos = None if info.unstable else body_positions(c)
    return {"qpos": ep.qpos[nq:], "attention": ep.attention[na:], "fell": tuple(info.fell), "unstable": bool(info.unstable),
            "timings": dict(info.timings), "xpos": xpos, "seconds": seconds, "guarded": tuple(info.guarded)}  # fmt: skip


def _reset(c) -> np.ndarray:
    c.reset()
    return c.world.get_qpos()


REQUESTS: dict[str, Callable] = {
    "step": _step,
    "reset": _reset,
    "set": lambda c, name, value: setattr(c, name, value),
    "set_prompt": lambda c, text: c.set_prompt(text),
    "pin": lambda c, agent, clip: c.pin(agent, clip),
    "push": lambda c, agent, velocity: c.push(agent, velocity),
    "episode": lambda c: c.episode,
}


def serve(conn, factory: Callable, threads: int) -> None:
    """The child: build the controller (progress reported as it loads), then answer requests
    until "close" or the parent goes away."""
    import torch

    torch.set_num_threads(threads)
    try:
        controller = factory(progress=lambda fraction, what: conn.send(("progress", (fraction, what))))
        conn.send(("ready", _describe(controller)))
    except BaseException as err:  # noqa: BLE001  a missing or corrupt checkpoint: the parent says so
        conn.send(("error", _portable(err)))
        return
    while True:
        try:
            name, args = conn.recv()
        except (EOFError, OSError):
            return
        if name == "close":
            return
        try:
            conn.send(("ok", REQUESTS[name](controller, *args)))
        except Exception as err:  # noqa: BLE001  a bad command: the parent raises it
            conn.send(("error", _portable(err)))


class RemoteController:
    """The controller attributes and commands a live session uses, forwarded to the child;
    the sampler settings and the start gap are mirrored, so reading them costs nothing."""

    def __init__(self, run: ProcessRun):
        self._run = run

    @property
    def can_react(self) -> bool:
        return self._run.info["can_react"]

    def _setting(name):  # noqa: N805  a property factory used in the class body
        def get(self):
            return self._run.info[name]

        def put(self, value):
            self._run.call("set", name, value)
            self._run.info[name] = value

        return property(get, put)

    guidance = _setting("guidance")
    temperature = _setting("temperature")
    onset = _setting("onset")
    start_gap = _setting("start_gap")
    del _setting

    @property
    def episode(self):
        """The child's whole episode (a copy)."""
        return self._run.call("episode")

    def set_prompt(self, text: str) -> None:
        self._run.call("set_prompt", text)

    def pin(self, agent: int | None, clip=None) -> None:
        self._run.call("pin", agent, clip)

    def push(self, agent: int, velocity=(0.0, 1.2, 0.0)) -> None:
        self._run.call("push", agent, tuple(float(v) for v in velocity))

    def reset(self) -> None:
        self._run.reset_child()


class ProcessRun(LiveRun):
    """A LiveRun whose controller lives in a child process. `factory(progress=...)` builds the
    controller there (a picklable callable: a module-level function, or a partial of one); the
    child's torch uses `threads` threads. The child starts at once; `wait_ready(progress)`
    waits for its controller (every ProcessRun of a session can load at the same time)."""

    def __init__(self, name: str, factory: Callable, threads: int = 1):
        super().__init__(name, RemoteController(self))
        ctx = multiprocessing.get_context("spawn")  # no torch threads or GUI state forked
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=serve, args=(child, factory, threads), name=f"live-run-{name}", daemon=True)
        self._process.start()
        child.close()
        self._rpc = threading.Lock()
        self._pending = False
        self.info: dict = {}
        self._qpos: list = []
        self._attention: list = []

    def wait_ready(self, progress: Callable[[float, str], None] = lambda fraction, what: None) -> ProcessRun:
        """Wait for the child's controller, relaying its loading progress; the child's error
        (a missing checkpoint, ...) is raised here, and the child ended."""
        deadline = time.monotonic() + READY_TIMEOUT_S
        while True:
            if not self._conn.poll(max(deadline - time.monotonic(), 0.0)):
                self.close()
                raise TimeoutError(f"{self.name}: its process did not load in {READY_TIMEOUT_S:.0f} s")
            kind, payload = self._receive()
            if kind == "progress":
                progress(*payload)
            elif kind == "error":
                self.close()
                raise payload
            else:
                self.info = payload
                return self

    # ---- talking to the child -------------------------------------------------------------
    def _receive(self):
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            self._process.join(timeout=1.0)
            raise RuntimeError(f"{self.name}: its process ended unexpectedly (exit code {self._process.exitcode})") from None

    def _send(self, name: str, args: tuple) -> None:
        try:
            self._conn.send((name, args))
        except (BrokenPipeError, OSError):
            raise RuntimeError(f"{self.name}: its process ended unexpectedly (exit code {self._process.exitcode})") from None

    def _answer(self):
        kind, payload = self._receive()
        if kind == "error":
            raise payload
        return payload

    def call(self, name: str, *args):
        """One request, answered (a step begun and not ended is ended first, its answer dropped)."""
        with self._rpc:
            if self._pending:
                self._pending = False
                self._receive()
            self._send(name, args)
            return self._answer()

    @property
    def alive(self) -> bool:
        return self._process.is_alive()

    # ---- the LiveRun interface ------------------------------------------------------------
    @property
    def frames(self) -> int:
        return min(len(self._qpos), len(self._attention))

    def frame(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        n = self.frames
        if n == 0:
            return self.info["qpos"], self.info["zero_attention"]
        k = int(np.clip(k, 0, n - 1))
        return self._qpos[k], self._attention[k]

    def recent_attention(self, frames: int) -> tuple[int, list]:
        n = len(self._attention)
        first = max(n - frames, 0)
        return first, self._attention[first:n]

    def episode(self):
        return self.call("episode")

    def begin_step(self) -> None:
        with self._rpc:
            if self._pending:
                self._pending = False
                self._receive()
            self._send("step", ())
            self._pending = True

    def end_step(self) -> bool:
        with self._rpc:
            if not self._pending:
                raise RuntimeError(f"{self.name}: no step was begun")
            self._pending = False
            out = self._answer()
        self._qpos.extend(out["qpos"])
        self._attention.extend(out["attention"])
        return self._record(out["fell"], out["unstable"], out["timings"], out["xpos"], out["seconds"], out["guarded"])

    def reset_child(self) -> None:
        self.info["qpos"] = self.call("reset")
        self._qpos, self._attention = [], []

    def close(self) -> None:
        """End the child (asked first; terminated if it does not end within two seconds)."""
        if self._process.is_alive():
            try:
                with self._rpc:
                    self._conn.send(("close", ()))
            except (BrokenPipeError, OSError):
                pass
            self._process.join(timeout=2.0)
            if self._process.is_alive():
                self._process.terminate()
                self._process.join(timeout=2.0)
        self._conn.close()
