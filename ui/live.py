"""The live player: Inter-DiT variants loaded into a LiveSession (interagent/session.py) and
played from its display cursor, with the panel's live figures and the edge-share plot."""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from interagent.motion.clip import MotionClip
from interagent.rules import LEAD_BEFORE_ACT_S, check_prompt
from interagent.session import LiveSession
from interagent.sig_edges import part_shares
from interagent.sim import constants as C
from ui.gui import PICK, StudioGui, edge_choice, no_checkpoint_message
from ui.stage import PAIR_OFFSET
from ui.variants import VariantStore

PLOT_SECONDS = 10.0


def plot_series(first: int, attention: list, choice: dict) -> tuple | None:
    """The body-part plot's data from the recent steps' attention (the first of them step
    `first`): times and each part's share, the steps without attention (the tracker holding
    the pair after the prompt's clock: nothing sampled) left out rather than drawn as zeros;
    None while fewer than two steps have any."""
    if len(attention) < 2:
        return None
    share = part_shares(attention, choice["layer"], choice["head"], choice["agents"])
    t = np.arange(first, first + len(attention)) / C.CONTROL_HZ
    keep = share.sum(1) > 0
    if keep.sum() < 2:
        return None
    return (t[keep].astype(np.float64), *share[keep].T.astype(np.float64))
FIGURE_ROWS = (
    ("real-time factor", lambda f: f["rtf"]), ("floating (mm)", lambda f: f["floating_mm"]),
    ("skating (mm/frame)", lambda f: f["skating_mm"]), ("jerk (m/s³)", lambda f: f["jerk"]), ("simulated (s)", lambda f: f["seconds"]),
)  # fmt: skip


def slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")[:40] or "episode"


def fell(figures: dict) -> str:
    return ", ".join(f"agent {a} at {t} s" for a, t in enumerate(figures["fell_at_s"]) if t is not None) or "no"


def caught(figures: dict) -> str:
    """When the balance guard caught each agent ("no" where it never did)."""
    return ", ".join(f"agent {a} at {', '.join(f'{t} s' for t in ts)}" for a, ts in enumerate(figures["caught_at_s"]) if ts) or "no"


class LivePlayer:
    """The live session (none until the first Run), its loading and its pin. `say(text, error)`
    puts a message in the page."""

    mode = "live"

    def __init__(self, gui: StudioGui, variants: VariantStore, seed: int, say: Callable[..., None]):
        self.gui, self.variants, self.seed, self.say = gui, variants, seed, say
        self.session: LiveSession | None = None
        self._key: tuple | None = None
        self.loading = False
        self._queued: str | None = None  # the last prompt Run was pressed for while the model loaded or went live
        self._queue_lock = threading.Lock()  # `loading` and `_queued` change together under it
        self._acc = 0.0
        self._shown: tuple | None = None
        self._last_figures = 0.0
        self.recent: list[str] = []
        self.pinned_agent: int | None = None
        self.pin_clip: MotionClip | None = None

    # ---- the Player interface ----------------------------------------------------------
    @property
    def frame(self) -> int:
        return self.session.cursor if self.session is not None else 0

    @property
    def grey_agent(self) -> int | None:
        return self.pinned_agent

    @property
    def halted(self) -> bool:
        """The session stopped by itself (unstable and reset, full, failed) and all of it is shown."""
        s = self.session
        return s is not None and s.prompt is not None and not s.running and s.cursor >= s.head - 1

    def pairs(self) -> list[tuple[np.ndarray, np.ndarray | None]]:
        s = self.session
        return [s.frame(r, s.cursor) for r in range(len(s.runs))]

    def root_xy(self) -> np.ndarray:
        """Every pair's start, pair b at its offset."""
        s = self.session
        return np.stack([s.frame(r, 0)[0][:, :2] + PAIR_OFFSET[:2] * r for r in range(len(s.runs))])

    def now_xy(self) -> np.ndarray:
        """Every pair's root positions (pairs * 2, 2) at the shown frame, pair b at its offset."""
        return np.concatenate([q[:, :2] + PAIR_OFFSET[:2] * r for r, (q, _) in enumerate(self.pairs())])

    def tick(self, dt: float, playing: bool, speed: float) -> bool:
        s = self.session
        if s is None:
            return False
        if playing:
            self._acc += dt * speed * C.CONTROL_HZ
            n = int(self._acc)
            before = s.cursor
            s.advance_cursor(n)
            self._acc = self._acc - n if s.cursor - before == n else 0.0
        shown = (s.cursor, s.head if s.cursor >= s.head - 1 else -1)
        redraw, self._shown = shown != self._shown, shown
        if time.monotonic() - self._last_figures > 0.5:
            self._last_figures = time.monotonic()
            self.update_panel()
        return redraw

    def seek(self, frame: int) -> None:
        self.session.seek(frame)

    def step(self) -> None:
        self.session.step_once()

    def restart(self) -> bool:
        self.session.reset()
        return True

    def set_running(self, running: bool) -> None:
        if self.session is not None:
            self.session.set_running(running)

    def leave(self) -> None:
        self.set_running(False)

    # ---- going live ----------------------------------------------------------------------
    def wanted_variants(self) -> tuple[str, ...]:
        a = self.gui.variant.value
        return (a, self.gui.variant_b.value) if self.gui.compare.value else (a,)

    def run(self, text, on_ready: Callable[[str], None]) -> bool:
        """Check the prompt; call on_ready(prompt) once the wanted variants are loaded (in a
        loading thread where they are not yet). False, with a message, where it cannot run."""
        try:
            text = check_prompt(text)
        except (TypeError, ValueError) as err:
            self.say(f"**Cannot run:** {err}.", error=True)
            return False
        if not self.variants.names():
            self.say(no_checkpoint_message(self.variants), error=True)
            return False
        with self._queue_lock:
            if self.loading:  # the newest prompt asked for runs once the model is in
                self._queued = text
                self.say(f"Still loading the model; it acts out “{text}” once loaded.")
                return True
        key = (self.wanted_variants(), bool(self.gui.guard.value), float(self.gui.lead_in.value),
               bool(self.gui.lead_before_act.value))  # the guard or the lead-in changed loads the runs again
        if self.session is None or self._key != key or not self.session.alive:
            self.loading = True
            threading.Thread(target=self._load_and_run, args=(key, text, on_ready), name="studio-load", daemon=True).start()
            return True
        on_ready(text)
        return True

    def _load_and_run(self, key: tuple, text: str, on_ready: Callable[[str], None]) -> None:
        bar = self.gui.loading
        bar.visible, bar.value = True, 5.0
        runs = []
        try:
            gap, (names, guard, lead_in, before_act) = self.gui.start_gap.value, key
            margin = LEAD_BEFORE_ACT_S if before_act else None
            for name in names:  # every run loads at once, each in a process of its own
                runs.append(self.variants.live_run(name, seed=self.seed, start_gap=gap, guard=guard, lead_in=lead_in, lead_in_before_act=margin))
            for i, run in enumerate(runs):
                def progress(fraction, what, i=i):
                    bar.value = 100.0 * (i + fraction) / len(names)
                    self.say(f"Loading: {what}…")
                run.wait_ready(progress)
            old, self.session, runs = self.session, LiveSession(runs), []  # the session's now: it ends them
            if old is not None:
                old.close()
            if self.session.set_start_gap(self.gui.start_gap.value):  # the slider moved while it loaded
                self.session.reset()
            self._key = key
            if self.pinned_agent is not None:
                self.session.pin(self.pinned_agent, self.pin_clip)
            self.say("")
            with self._queue_lock:  # the last prompt run while it loaded goes first
                text, self._queued = self._queued or text, None
            while text is not None:  # going live takes a moment: a prompt run meanwhile follows
                on_ready(text)
                with self._queue_lock:
                    text, self._queued = self._queued, None
                    self.loading = text is not None
        except Exception as err:  # noqa: BLE001  a missing or corrupt checkpoint: say so, keep the studio usable
            for run in runs:
                run.close()
            self.say(f"**Cannot load the model:** {err}", error=True)
        finally:
            bar.visible = False
            with self._queue_lock:
                self.loading, self._queued = False, None

    def start_prompt(self, text: str) -> None:
        """The loaded session acts `text` out; the prompt joins the recent ones."""
        self.session.set_prompt(text)
        if self.gui.prompt.value.strip() == text:  # the prompt as run; another text typed meanwhile stays
            self.gui.prompt.value = text
        if text in self.recent:
            self.recent.remove(text)
        self.recent.insert(0, text)
        self.recent = self.recent[:10]
        # a menu, as Examples is: it rests on its heading, so the pick a browser may echo back
        # while the options change is the heading, not an earlier prompt put back in the field
        self.gui.recent.options = [PICK] + self.recent
        self.gui.recent.value = PICK
        self.gui.info.content = f"**Live:** {' vs '.join(self.session.names)}"
        self._shown = None

    # ---- commands ------------------------------------------------------------------------
    def set_sampler(self, setting: str, value: float) -> None:
        """A sampler slider (guidance, temperature, the onset's length and guidance) is the first
        variant's; a second one (side by side) samples with its own."""
        if self.session is not None:
            self.session.set_sampler(setting, value, run=0)

    def set_start_gap(self, value: float) -> bool:
        """True when the session's start gap changed (a new session takes the slider's value)."""
        return self.session is not None and self.session.set_start_gap(float(value))

    def pin(self, agent: int | None, clip: MotionClip | None) -> None:
        """Pin `agent` to `clip` (None releases); a ValueError, the pin unchanged, where a live
        variant cannot react (retrieval + tracker)."""
        if self.session is not None:
            self.session.pin(agent, clip)
        self.pinned_agent, self.pin_clip = agent, clip

    def last_episode(self) -> MotionClip | None:
        return self.session.episode_clip("last episode") if self.session is not None else None

    def save(self, folder: Path) -> list[Path]:
        """Every run's episode in `folder` (none before the first frame)."""
        if self.session is None or self.session.head == 0:
            return []
        stem = f"{time.strftime('%Y%m%d-%H%M%S')}-{slug(self.session.prompt or '')}"
        return self.session.save(folder, stem, seed=self.seed)

    # ---- the panel -----------------------------------------------------------------------
    def update_panel(self) -> None:
        """The live figures, the session's news, the timeline's length and the edge-share plot."""
        s = self.session
        figs = s.figures()
        rows = ["| | " + " | ".join(s.names) + " |", "|---|" + "---|" * len(s.runs)]
        for label, fn in (("fallen", fell), ("caught by the guard", caught), *FIGURE_ROWS):
            rows.append(f"| {label} | " + " | ".join(str(fn(f)) for f in figs) + " |")
        self.gui.figures.content = "\n".join(rows)
        message = s.take_message()
        if message:
            self.say(message, error=True)
        self.gui.frame.max = max(s.head - 1, 1)
        self._plot_shares()

    def _plot_shares(self) -> None:
        """The partner-body-part share of the kept weight over the last seconds."""
        first, attention = self.session.recent_attention(int(PLOT_SECONDS * C.CONTROL_HZ))
        series = plot_series(first, attention, edge_choice(self.gui))
        if series is not None:
            self.gui.mass_plot.data = series
