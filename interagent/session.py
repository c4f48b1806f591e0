"""Live sessions: one or more simulated pairs driven by Inter-DiT, stepped in a worker thread a
few frames ahead of a display cursor (what the studio shows; usable without a browser).

Every run has its own world and controller, in this process (`LiveRun`) or, as the studio
runs them, in a process of its own (`interagent.session_process.ProcessRun`); side by side, all
runs get the same prompt, pin and seed and are stepped frame by frame together, so frame k of
every run is simulated before any run gets frame k + 1 (in sync; runs in processes step at the
same time). The worker simulates while the newest frame of the
slowest run is less than `lead` frames ahead of the cursor, so the display plays in real time
whenever the model keeps up and waits at the newest frame when it does not; the page keeps
drawing meanwhile. Scrubbing the cursor back replays recorded frames; playing on from the
newest frame simulates again. Commands (prompt, pin, push, reset, guidance, start gap) are
applied between steps. A step that comes out unstable (a non-finite state, or non-finite
sampled actions) resets the episode and pauses the session with a message saying so.
"""

from __future__ import annotations

import threading
import time
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from interagent.control import Controller, Episode, onset_with
from interagent.metrics import PhysicalMetrics
from interagent.motion.clip import MotionClip
from interagent.rules import check_prompt, checked_gap
from interagent.sim import constants as C

ONSET_PARTS = {"onset_s": "seconds", "onset_guidance": "guidance"}
"""The sampler settings that change a part of the controller's onset (`control.onset_with`)."""
SAMPLER_SETTINGS = ("guidance", "temperature", *ONSET_PARTS)
"""What `LiveSession.set_sampler` sets: the studio's sampler sliders."""
MAX_SECONDS = 180.0
"""An episode holds at most this much simulated time (the attention of every step is kept);
then the run stops and asks to be saved or reset."""
ENGLISH_ONLY = "The text encoder reads English only: this prompt may be ignored."


def english_only_notice(text: str) -> str | None:
    """ENGLISH_ONLY where the text encoder cannot read `text`: it has no letters, or fewer than
    half of its letters are ASCII (Chinese, Cyrillic, ...); None for an English-looking prompt."""
    letters = [ch for ch in text if unicodedata.category(ch).startswith("L")]
    ascii_letters = sum(ch.isascii() for ch in letters)
    return ENGLISH_ONLY if 2 * ascii_letters <= len(letters) else None


def body_positions(controller) -> np.ndarray:
    """Both agents' body positions (2, 15, 3) in the controller's world now (the live metrics' input)."""
    return np.stack([controller.world.data.xpos[a.body_ids] for a in controller.world.agents])


def no_attention(controller) -> np.ndarray:
    """The attention shown before a fresh episode's first step: zeros (layers, 2, heads, 15, 15)."""
    heads = getattr(getattr(controller, "cfg", None), "sig_heads", 1)
    return np.zeros((2, 2, heads, C.N_BODIES, C.N_BODIES), np.float16)


@dataclass
class LiveRun:
    """One pair and its controller, stepped in this process; `figures()` are its live numbers.
    The session reads a run only through `frames`, `frame`, `recent_attention`, `begin_step` /
    `end_step`, `reset`, `episode` and its controller's commands (interagent/session_process.py:
    `ProcessRun`, the same run in a process of its own)."""

    alive = True  # a ProcessRun's is False once its process has died

    name: str
    controller: Controller
    metrics: PhysicalMetrics = field(default_factory=PhysicalMetrics)
    fell_at: list = field(default_factory=lambda: [None, None])
    caught_at: list = field(default_factory=lambda: [[], []])  # per agent, the frames the balance guard caught it at
    held: tuple = (False, False)  # the agents the guard held after the last step
    unstable_at: int | None = None
    compute_s: float = 0.0
    timings: dict = field(default_factory=lambda: {"physics_s": 0.0, "features_s": 0.0, "sampling_s": 0.0})

    @property
    def frames(self) -> int:
        ep = self.controller.episode
        return min(len(ep.qpos), len(ep.attention))

    def frame(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """qpos (2, 35) and attention (layers, 2, heads, 15, 15) of frame k (clipped to the
        recorded ones; a fresh episode's start state and zero attention before its first)."""
        c = self.controller
        ep = c.episode
        n = min(len(ep.qpos), len(ep.attention))  # the worker may be half-way through appending a step
        if n == 0:
            return c.world.get_qpos(), no_attention(c)
        k = int(np.clip(k, 0, n - 1))
        return ep.qpos[k], ep.attention[k]

    def recent_attention(self, frames: int) -> tuple[int, list]:
        """The attention of the last `frames` recorded frames, and the index of the first."""
        ep = self.controller.episode
        n = len(ep.attention)  # read once: the worker may append meanwhile
        first = max(n - frames, 0)
        return first, ep.attention[first:n]

    def episode(self) -> Episode:
        """The episode so far (to save it, or to pin an agent to it)."""
        return self.controller.episode

    def begin_step(self) -> None:
        """Start one control step (a ProcessRun's runs beside the others'); `end_step` ends it."""
        t0 = time.perf_counter()
        info = self.controller.step()
        xpos = None if info.unstable else body_positions(self.controller)
        self._done = (info, xpos, time.perf_counter() - t0)

    def end_step(self) -> bool:
        """The step begun: True when it came out unstable (then nothing more is measured)."""
        info, xpos, seconds = self._done
        return self._record(info.fell, info.unstable, info.timings, xpos, seconds, info.guarded)

    def step(self) -> bool:
        """One control step; True when it came out unstable."""
        self.begin_step()
        return self.end_step()

    def _record(self, fell, unstable: bool, timings: dict, xpos: np.ndarray | None, seconds: float, guarded=(False, False)) -> bool:
        self.compute_s += seconds
        for k, v in timings.items():
            self.timings[k] = self.timings.get(k, 0.0) + v
        k = max(self.frames - 1, 0)
        for a in (0, 1):
            if fell[a] and self.fell_at[a] is None:
                self.fell_at[a] = k
            if guarded[a] and not self.held[a]:
                self.caught_at[a].append(k)
        self.held = tuple(bool(g) for g in guarded)
        if unstable:
            self.unstable_at = k if self.unstable_at is None else self.unstable_at
            return True
        self.metrics.add(xpos)
        return False

    def reset(self) -> None:
        self.controller.reset()
        self.metrics.reset()
        self.fell_at, self.unstable_at, self.compute_s = [None, None], None, 0.0
        self.caught_at, self.held = [[], []], (False, False)
        self.timings = {"physics_s": 0.0, "features_s": 0.0, "sampling_s": 0.0}

    def close(self) -> None:
        """Nothing to end here (a ProcessRun ends its process)."""

    def figures(self) -> dict:
        sim_s = self.frames / C.CONTROL_HZ
        return {
            "variant": self.name, "frames": self.frames, "seconds": round(sim_s, 2),
            "fell": [f is not None for f in self.fell_at],
            "fell_at_s": [None if f is None else round(f / C.CONTROL_HZ, 2) for f in self.fell_at],
            "unstable": self.unstable_at is not None,
            "caught_at_s": [[round(f / C.CONTROL_HZ, 2) for f in frames] for frames in self.caught_at],
            "rtf": round(sim_s / self.compute_s, 2) if self.compute_s > 0 else None,
            **{k: round(v, 2) for k, v in self.metrics.summary().items() if k != "frames"},
        }  # fmt: skip


class LiveSession:
    """The live runs, a worker thread that steps them, and the display cursor it serves."""

    def __init__(self, runs: list[LiveRun], lead: int = 6, max_seconds: float = MAX_SECONDS):
        if not runs:
            raise ValueError("a live session needs at least one run")
        self.runs, self.lead = runs, lead
        self.max_frames = int(max_seconds * C.CONTROL_HZ)
        self.lock = threading.RLock()
        self.cursor = 0
        self.running = False
        self.prompt: str | None = None
        self.message = ""
        self._said = 0  # messages given so far; take_message hands each one out once
        self._taken = 0
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, name="live-session", daemon=True)
        self._thread.start()

    # ---- what the display reads ------------------------------------------------------
    @property
    def head(self) -> int:
        """Frames every run has (the newest frame shown in sync is head - 1)."""
        return min(r.frames for r in self.runs)

    @property
    def stopped(self) -> bool:
        return any(r.unstable_at is not None for r in self.runs) or self.head >= self.max_frames

    @property
    def alive(self) -> bool:
        """False once a run's process has died (a ProcessRun); the studio then loads afresh."""
        return all(r.alive for r in self.runs)

    @property
    def names(self) -> list[str]:
        return [r.name for r in self.runs]

    @property
    def start_gap(self) -> float:
        """Metres between the pelvises where the episode starts."""
        return self.runs[0].controller.start_gap

    def frame(self, run: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        """qpos (2, 35) and attention (layers, 2, heads, 15, 15) of frame k of run `run`."""
        return self.runs[run].frame(k)

    def recent_attention(self, frames: int, run: int = 0) -> tuple[int, list]:
        """The attention of run `run`'s last `frames` recorded frames, and the index of the first."""
        return self.runs[run].recent_attention(frames)

    def figures(self) -> list[dict]:
        """Every run's live numbers (LiveRun.figures)."""
        return [r.figures() for r in self.runs]

    def take_message(self) -> str | None:
        """The session's newest message (why it stopped or started over) once, else None."""
        if self._taken == self._said:
            return None
        self._taken = self._said
        return self.message or None

    # The display thread moves the cursor without the lock (a worker step can take a while).
    def advance_cursor(self, frames: int) -> int:
        """Move the cursor on by up to `frames`, never past the newest synced frame."""
        self.cursor = max(0, min(self.cursor + frames, self.head - 1))
        self._wake.set()
        return self.cursor

    def seek(self, k: int) -> int:
        self.cursor = int(np.clip(k, 0, max(self.head - 1, 0)))
        return self.cursor

    # ---- commands ------------------------------------------------------------------------
    def set_prompt(self, text) -> str:
        """Every run acts `text` out from its next step on (a stopped episode keeps its message)."""
        text = check_prompt(text)
        with self.lock:
            for r in self.runs:
                r.controller.set_prompt(text)
            self.prompt = text
            self.running = True
            self.message = self._stop_reason() if self.stopped else ""
            self._wake.set()
        return text

    def set_running(self, running: bool) -> None:
        with self.lock:
            self.running = bool(running) and self.prompt is not None
            self._wake.set()

    def set_sampler(self, setting: str, value: float, run: int | None = None) -> None:
        """A sampler setting (`SAMPLER_SETTINGS`): the "guidance" scale, the "temperature" of the
        starting noise, or the onset sampler's length "onset_s" (0: none) and "onset_guidance",
        that every run (or run number `run` alone) samples with from its next sampling on (the
        onset's within a prompt's first seconds); a baseline, which samples nothing, keeps none."""
        if setting not in SAMPLER_SETTINGS:
            raise ValueError(f"unknown sampler setting {setting!r}; settings: {', '.join(SAMPLER_SETTINGS)}")
        for r in self.runs if run is None else [self.runs[run]]:
            if setting in ONSET_PARTS:
                onset = getattr(r.controller, "onset", None)
                if onset is not None:
                    r.controller.onset = onset_with(onset, **{ONSET_PARTS[setting]: float(value)})
            elif getattr(r.controller, setting, None) is not None:
                setattr(r.controller, setting, float(value))

    def set_start_gap(self, gap: float) -> bool:
        """Where the episodes start (metres between the pelvises, checked); True if it changed.
        It applies from the next reset."""
        gap = checked_gap(gap)
        if self.start_gap == gap:
            return False
        with self.lock:
            for r in self.runs:
                r.controller.start_gap = gap
        return True

    def step_once(self) -> None:
        """One control step (paused): simulate it if needed and show it."""
        with self.lock:
            if self.cursor >= self.head - 1 and not self.stopped and self.prompt is not None:
                self._step_runs()
            self.cursor = max(0, min(self.cursor + 1, self.head - 1))

    def reset(self) -> None:
        with self.lock:
            for r in self.runs:
                r.reset()
                if self.prompt is not None:
                    r.controller.set_prompt(self.prompt)
            self.cursor, self.message = 0, ""

    def pin(self, agent: int | None, clip: MotionClip | None = None) -> None:
        """Pin `agent` to `clip` in every run (reactive mode) and start over; None releases. A
        ValueError, nothing pinned, where a run cannot react (retrieval + tracker)."""
        with self.lock:
            if agent is not None and (rigid := [r.name for r in self.runs if not r.controller.can_react]):
                raise ValueError(f"{', '.join(rigid)} cannot react to a pinned agent (it follows both agents of one clip)")
            for r in self.runs:
                r.controller.pin(agent, clip)
            self.reset()

    def push(self, agent: int, velocity=(0.0, 1.2, 0.0)) -> None:
        with self.lock:
            for r in self.runs:
                r.controller.push(agent, velocity)
            self.running = self.prompt is not None
            self._wake.set()

    def episode_clip(self, clip_id: str = "last episode", run: int = 0) -> MotionClip | None:
        """Run `run`'s episode so far as a clip (to pin an agent to it); None before its first frame."""
        with self.lock:
            ep = self.runs[run].episode()
            return ep.to_clip(clip_id) if ep.qpos else None

    def save(self, folder: str | Path, stem: str, **meta) -> list[Path]:
        """Every run's episode as `folder/<stem>-<run name>.npz`, its figures and `meta` in its
        metadata; the paths written."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        out = []
        with self.lock:
            for r in self.runs:
                ep = r.episode()
                ep.meta.update(variant=r.name, figures=r.figures(), **meta)
                path = folder / f"{stem}-{r.name}.npz"
                ep.save(path)
                out.append(path)
        return out

    def close(self) -> None:
        """Stop the worker, then end every run (a ProcessRun's process with it)."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=5.0)
        for r in self.runs:
            r.close()

    # ---- the worker ----------------------------------------------------------------------
    def _say(self, text: str) -> None:
        self.message = text
        self._said += 1

    def _step_runs(self) -> None:
        """One step of every run (in sync). An unstable one resets the episode, pauses the
        session and says so; a full episode stops it."""
        for r in self.runs:  # runs in processes of their own step side by side
            r.begin_step()
        unstable = [r.end_step() for r in self.runs]
        if any(unstable):
            reason = self._stop_reason()
            self.reset()
            self.running = False
            self._say(f"{reason}; the episode started again from its start: press Play to run it again")
        elif self.stopped:
            self.running = False
            self._say(self._stop_reason())

    def _work(self) -> None:
        while not self._stop.is_set():
            with self.lock:
                due = self.running and not self.stopped and self.head < self.cursor + 1 + self.lead
                if due:
                    try:
                        self._step_runs()
                    except Exception as err:  # noqa: BLE001  keep the session (and the studio) alive, and say why it stopped
                        self.running = False
                        self._say(f"the simulation stopped: {type(err).__name__}: {err}")
            if not due:
                self._wake.wait(0.05)
                self._wake.clear()

    def _stop_reason(self) -> str:
        for r in self.runs:
            if r.unstable_at is not None:
                return f"{r.name}: the simulation became unstable at {r.unstable_at / C.CONTROL_HZ:.1f} s (a non-finite state or action)"
        return f"the episode is full ({self.max_frames / C.CONTROL_HZ:.0f} s): save it or reset"
