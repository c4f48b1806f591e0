"""InterAgent Studio: a viser page over the simulated pair.

Two things can be on screen: a *clip* (a library clip or a saved episode, played back
kinematically) or the *live* session (interagent/session.py): one pair driven by Inter-DiT
from a prompt, or two pairs side by side (variant A and variant B, same prompt and seed, in
sync). A display thread draws the current frame at the control rate; the live session's
worker simulates a few frames ahead, so sampling never freezes the page.

Several browser tabs share one studio: the GUI state, the session and the picture are the
same in every tab (viser's GUI is per server), each tab keeps its own camera.

The app wires the panel (ui/gui.py) to its calls and hands them to the player on screen
(ui/players.py: ClipPlayer, ui/live.py: LivePlayer); ui/stage.py draws, ui/cameras.py frames.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Protocol

import numpy as np
import viser

from interagent import paths
from interagent.control import Episode
from interagent.motion.clip import MotionClip
from interagent.rules import LEAD_BEFORE_ACT_S
from interagent.session import SAMPLER_SETTINGS, LiveSession, english_only_notice
from interagent.sim import constants as C
from interagent.sim.scene import World, WorldConfig, build_world
from ui import memory
from ui.cameras import Cameras, frame_camera, frame_points
from ui.gui import PIN_CHOICES, build_gui, edge_choice, episode_files, kind_of
from ui.live import LivePlayer
from ui.players import ClipPlayer, Player
from ui.recorder import Recorder
from ui.scene_draw import DrawMode
from ui.stage import Stage
from ui.variants import VariantStore

__all__ = ["ClipSource", "StudioApp", "create_studio", "frame_camera", "frame_points"]


class ClipSource(Protocol):
    """What the studio needs from a motion library."""

    def clip_ids(self) -> list[str]: ...

    def get(self, clip_id: str) -> MotionClip: ...


class StudioApp:
    """A viser server, the MuJoCo world drawn in it, and the player on screen: a clip or the live session."""

    def __init__(self, server: viser.ViserServer, source: ClipSource, world: World, *, draw_mode: DrawMode,
                 variants: VariantStore | None = None, examples: list[str] | None = None,
                 episodes_dir: str | Path | None = None, seed: int = 0, gap_from_prompt: bool = False):  # fmt: skip
        self.server, self.source, self.world = server, source, world
        ids = list(source.clip_ids())
        if not ids:
            raise ValueError("the clip source holds no clips")
        self.ids = ids
        self.variants = variants or VariantStore()
        self.episodes_dir = Path(episodes_dir) if episodes_dir else paths.data_dir() / "episodes"
        self.seed = seed
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.playing, self.speed = True, 1.0
        self._gap_note = ""  # what the last Run's prompt did to the start gap, said once it is live
        self._error_shown = False
        self.stage = Stage(server, world, draw_mode)
        first = source.get(ids[0])
        self.gui = build_gui(server.gui, ids, examples or [], self.variants, first.num_frames, episode_files(self.episodes_dir), gap_from_prompt)
        self.clips = ClipPlayer(first)
        self.live = LivePlayer(self.gui, self.variants, seed, lambda text, error=False: self.say(text, error))  # the app's say, however wrapped
        self.player: Player = self.clips
        self.cameras = Cameras(server, lambda: self.player.root_xy())
        self.recorder = Recorder(self.episodes_dir.parent / "videos", lambda text, error=False: self.say(text, error))
        self._connect()
        server.on_client_connect(self.cameras.on_connect)
        server.on_client_disconnect(memory.release)  # a tab that leaves: its buffers go back to the system
        self.select_clip(ids[0])

    def _connect(self) -> None:
        """Wire the widgets to the app's calls."""
        gui = self.gui
        for handle in (gui.edges_shown, gui.edges_top_k, gui.edges_agent, gui.edges_layer, gui.edges_head):
            handle.on_update(lambda _: self.redraw())

        # viser also fires on_update for values the server itself assigns; the state is
        # updated before the widget, so comparing with it skips our own writes.
        def on_clip(event: viser.GuiEvent) -> None:
            if event.target.value != self.clip_id or self.player is not self.clips:
                self.select_clip(event.target.value)

        def on_frame(event: viser.GuiEvent) -> None:
            if int(event.target.value) != self.frame:
                self.seek(int(event.target.value))

        def on_pick(event: viser.GuiEvent) -> None:
            if not event.target.value.startswith("("):
                gui.prompt.value = event.target.value

        gui.kind.on_update(lambda e: self.show_kind(e.target.value))
        gui.clip.on_update(on_clip)
        gui.frame.on_update(on_frame)
        gui.play.on_click(lambda _: self.toggle_play())
        gui.speed.on_update(lambda e: self.set_speed(e.target.value))
        gui.guidance.on_update(lambda e: self.live.set_sampler("guidance", e.target.value))
        gui.temperature.on_update(lambda e: self.live.set_sampler("temperature", e.target.value))
        gui.onset_s.on_update(lambda e: self.live.set_sampler("onset_s", e.target.value))
        gui.onset_guidance.on_update(lambda e: self.live.set_sampler("onset_guidance", e.target.value))
        gui.variant.on_update(lambda e: self.show_own_guidance(e.target.value))
        gui.start_gap.on_update(lambda e: self.set_start_gap(e.target.value))
        gui.run.on_click(lambda _: self.run_prompt(gui.prompt.value))
        gui.examples.on_update(on_pick)
        gui.recent.on_update(on_pick)
        gui.step.on_click(lambda _: self.step_once())
        gui.reset.on_click(lambda _: self.reset_live())
        gui.replay.on_click(lambda _: self.replay())
        gui.push0.on_click(lambda _: self.push(0))
        gui.push1.on_click(lambda _: self.push(1))
        gui.save.on_click(lambda _: self.save_episode())
        gui.load.on_click(lambda _: self.load_episode(gui.episode_file.value))
        gui.record.on_click(lambda _: self.record_video())
        gui.pin_apply.on_click(lambda _: self.apply_pin(gui.pin_agent.value, gui.pin_clip.value))
        gui.frame_pair.on_click(lambda _: self.frame_all_cameras())

    # -- what is on screen ---------------------------------------------------------------
    @property
    def mode(self) -> str:
        """Either "clip" or "live"."""
        return self.player.mode

    @property
    def frame(self) -> int:
        return self.player.frame

    @property
    def clip(self) -> MotionClip:
        """The clip the clip player holds (shown unless the live session is)."""
        return self.clips.clip

    @property
    def clip_id(self) -> str:
        return self.clips.clip_id

    @property
    def session(self) -> LiveSession | None:
        return self.live.session

    @property
    def pinned_agent(self) -> int | None:
        return self.live.pinned_agent

    def say(self, text: str, error: bool = False) -> None:
        """A message in the page (errors, saved files, loading, notices). An error goes away
        once a later action succeeds."""
        self.gui.status.content = text
        self._error_shown = error and bool(text)

    def _succeeded(self) -> None:
        """An action went through: an error left from an earlier one is cleared."""
        if self._error_shown:
            self.say("")

    def frame_all_cameras(self) -> None:
        self.cameras.frame_all()

    def redraw(self) -> None:
        with self._lock:
            self._show()

    def _show(self) -> None:
        """Pose the world(s) at the current frame and send all poses in one atomic batch."""
        choice, top_k, visible = edge_choice(self.gui), int(self.gui.edges_top_k.value), bool(self.gui.edges_shown.value)
        with self.server.atomic():
            self.stage.show(self.player.pairs(), self.player.grey_agent, choice, top_k, visible)
            self.gui.frame.value = self.player.frame

    # -- clips -------------------------------------------------------------------------------
    def _to_clips(self) -> None:
        """The clip player takes the screen (the live session pauses)."""
        if self.player is not self.clips:
            self.player.leave()
        self.player = self.clips
        self.stage.hide_labels()

    def show_kind(self, kind: str) -> None:
        """The Kind filter: the clip picker offers that kind's clips (or all)."""
        chosen = [i for i in self.ids if kind == "all" or kind_of(i) == kind]
        self.gui.clip.options = chosen
        if self.clip_id not in chosen:
            self.select_clip(chosen[0])

    def select_clip(self, clip_id: str) -> None:
        with self._lock:
            self._to_clips()
            self._show_clip(self.clip if clip_id == self.clip_id else self.source.get(clip_id))
        self._succeeded()
        self.frame_all_cameras()

    def _show_clip(self, clip: MotionClip) -> None:
        self.clips.load(clip)
        texts = "\n".join(f"- {t}" for t in clip.texts) or "_(no texts)_"
        with self.server.atomic():
            if clip.clip_id in self.ids:
                self.gui.clip.value = clip.clip_id
            self.gui.frame.value = 0
            self.gui.frame.max = max(clip.num_frames - 1, 1)
            self.gui.info.content = (
                f"`{clip.clip_id}` · kind **{clip.kind}** · {clip.num_frames} frames · {clip.seconds:.1f} s at {clip.fps:g} fps"
            )
            self.gui.texts.content = f"**Texts**\n\n{texts}"
        self._show()

    def load_episode(self, name: str) -> bool:
        path = self.episodes_dir / name if not Path(name).is_absolute() else Path(name)
        try:
            ep = Episode.load(path)
        except (FileNotFoundError, ValueError) as err:
            self.say(f"**Cannot load the episode:** {err}", error=True)
            return False
        clip = ep.to_clip(f"episode:{path.stem}")
        clip.attention = np.asarray(ep.attention, dtype=np.float32)
        with self._lock:
            self._to_clips()
            self._show_clip(clip)
        self.say(f"Loaded `{path.name}` ({len(ep.qpos)} frames); play or scrub it on the timeline.")
        self.frame_all_cameras()
        return True

    # -- playback (whatever is on screen) ------------------------------------------------
    def seek(self, frame: int) -> None:
        with self._lock:
            self.player.seek(frame)
            self._show()

    def set_playing(self, playing: bool, tell_player: bool = True) -> None:
        """The studio plays (or not) and the button says so; with `tell_player` the player
        (a live session: its simulation) is started or stopped as well."""
        with self._lock:
            self.playing = bool(playing)
            if tell_player:
                self.player.set_running(self.playing)
            self.gui.play.label = "Pause" if self.playing else "Play"
            self.gui.play.icon = viser.Icon.PLAYER_PAUSE if self.playing else viser.Icon.PLAYER_PLAY

    def toggle_play(self) -> None:
        """The Play / Pause button."""
        self.set_playing(not self.playing)
        self._succeeded()

    def set_speed(self, speed: float) -> None:
        with self._lock:
            self.speed = float(speed)
            self.gui.speed.value = self.speed

    def step_once(self) -> None:
        self.set_playing(False)
        self.player.step()
        self._succeeded()
        self.redraw()

    def reset_live(self) -> None:
        """The Reset button: the live episode starts again and plays (same seed); a clip goes back to its start."""
        with self._lock:
            if self.player.restart():
                self.set_playing(True)
            self._show()
        self._succeeded()

    def replay(self) -> None:
        """The Replay button: the recorded frames again from the start."""
        self.seek(0)
        self.set_playing(True)
        self._succeeded()

    # -- live ------------------------------------------------------------------------------
    def run_prompt(self, text) -> bool:
        """The Run button: check the prompt, load the variants if needed, and go live."""
        self._gap_note = self._start_where_the_prompt_does(text)
        return self.live.run(text, on_ready=self._go_live)

    def _start_where_the_prompt_does(self, text) -> str:
        """With *Start gap from the prompt* on, an episode's first prompt (nothing acted out yet,
        no agent pinned) moves the start gap to where the library's clips of the kind it reads
        as start (`VariantStore.prompt_start`); the note that says so ("" where nothing moved)."""
        s = self.live.session
        if not self.gui.gap_from_prompt.value or not isinstance(text, str) or not text.strip() or self.pinned_agent is not None:
            return ""
        if s is not None and s.prompt is not None:
            return ""
        try:
            found = self.live.variants.prompt_start(text)
        except (OSError, ValueError, RuntimeError):  # no text encoder or library here: the slider stays
            return ""
        if found is None:
            return ""
        kind, gap = found
        self.gui.start_gap.value = gap
        lead = float(self.gui.lead_in.value)
        if lead > 0:  # the lead-in starts the pair where its clip starts (lead_in.LeadIn)
            until = f" (or until {LEAD_BEFORE_ACT_S:g} s before the clip acts it out, if sooner)" if self.gui.lead_before_act.value else ""
            return (f"Read as {kind.replace('_', ' ')}: for its first {lead:g} s{until} the tracker follows one of its clips from where it "
                    f"starts (about {gap:.2f} m apart), then the model drives.")  # fmt: skip
        return f"Read as {kind.replace('_', ' ')}: the pair starts {gap:.2f} m apart, where its clips start."

    def warm_prompt_reading(self) -> threading.Thread:
        """Load what *Start gap from the prompt* reads a prompt with (the text encoder, the
        library's start gaps) in the background, so the first Run does not wait for it."""
        def warm():
            try:
                self.live.variants.prompt_start("two people shake hands.")
            except Exception:  # noqa: BLE001  the first Run says what is missing, if anything
                pass

        thread = threading.Thread(target=warm, name="studio-warm-prompt-reading", daemon=True)
        thread.start()
        return thread

    def _go_live(self, text: str) -> None:
        for setting in SAMPLER_SETTINGS:
            self.live.set_sampler(setting, getattr(self.gui, setting).value)
        with self._lock:
            self.live.start_prompt(text)
            self.player = self.live
            self.stage.name_pairs(self.live.session.names)
            # the prompt set the session going; starting it again would undo a stop it has made
            # since (the first steps unstable: reset and paused), which the display then shows
            self.set_playing(True, tell_player=False)
            if self.live.session.stopped:  # a full episode: it says so until saved or reset
                self.say(self.live.session.message, error=True)
            else:  # a message from before goes; a prompt the text encoder cannot read is flagged
                self.say(english_only_notice(text) or self._gap_note)
        self.frame_all_cameras()

    def show_own_guidance(self, variant: str) -> None:
        """A variant picked: the sliders move to the guidance its checkpoint samples with (a
        main model at 9 and one at 1 are not run at one scale by mistake), to its temperature
        to its onset sampler's length and guidance, and to its lead-in (none for the shipped ones)."""
        self.gui.guidance.value = self.live.variants.guidance(variant)
        self.gui.temperature.value = self.live.variants.temperature(variant)
        self.gui.onset_s.value, self.gui.onset_guidance.value = self.live.variants.onset(variant)
        self.gui.lead_in.value = self.live.variants.lead_in(variant)

    def set_start_gap(self, value: float) -> None:
        """Where the live pair starts, metres between the pelvises: the episode starts again
        there (with an agent pinned, both start where the clip has them instead)."""
        if not self.live.set_start_gap(value):
            return  # unchanged, or no session yet (a new session takes the slider's value)
        if self.pinned_agent is not None:
            gap = self.session.start_gap
            self.say(f"Start gap {gap:.2f} m: it applies once the pin is released (a pinned clip sets where both start).")
        elif self.player is self.live:
            self.reset_live()
            self.frame_all_cameras()  # the pair spans another width now

    def push(self, agent: int) -> None:
        if self.player is not self.live:
            self.say("A push acts on the live simulation: run a prompt first.", error=True)
            return
        if self.pinned_agent == agent:
            self.say(f"Agent {agent} is pinned to a clip; push the other one.", error=True)
            return
        mps = float(self.gui.push_mps.value)
        self.session.push(agent, (0.0, mps, 0.0))
        self.say(f"Pushed agent {agent} ({mps:g} m/s).")

    def apply_pin(self, who: str, clip_name: str) -> None:
        agent, clip = PIN_CHOICES[who], None
        if agent is not None:
            clip = self.live.last_episode() if clip_name == "last episode" else self.source.get(clip_name)
            if clip is None:
                self.say("There is no episode yet to pin to: run a prompt first, or pick a library clip.", error=True)
                return
        try:
            self.live.pin(agent, clip)
        except ValueError as err:
            self.say(f"**Cannot pin:** {err}.", error=True)
            return
        with self.server.atomic():  # the widgets show the pin however it was set
            self.gui.pin_agent.value = who
            if clip_name in self.gui.pin_clip.options:
                self.gui.pin_clip.value = clip_name
        self.say("Released the pin." if agent is None else f"Agent {agent} replays `{clip.clip_id}`; the other reacts. Press Run.")
        self.redraw()

    def save_episode(self) -> list[Path]:
        out = self.live.save(self.episodes_dir)
        if not out:
            self.say("Nothing to save yet: run a prompt first.", error=True)
            return []
        self.gui.episode_file.options = episode_files(self.episodes_dir)
        self.gui.episode_file.value = out[0].name
        self.say("Saved " + ", ".join(f"`{p}`" for p in out))
        return out

    def record_video(self) -> Path | None:
        """The Record button: save the live episode, then render it (the first pair's) as an MP4
        in the background, the SIG edges drawn when they are shown; the page says when it is written."""
        saved = self.save_episode()
        if not saved:
            return None
        out = self.recorder.record(saved[0], edges=bool(self.gui.edges_shown.value))
        if out is not None:
            self.say(f"Saved `{saved[0]}`; rendering `{out}` in the background…")
        return out

    # -- lifecycle -----------------------------------------------------------------------
    def _tick(self, dt: float) -> None:
        if self.player.tick(dt, self.playing, self.speed):
            self._show()
            if self.mode == "live" and self.gui.follow.value:
                self.cameras.follow(self.player.now_xy())
        if self.playing and self.player.halted:  # the live session stopped by itself: the button offers Play
            self.set_playing(False)

    def _loop(self) -> None:
        last = time.perf_counter()
        period = 1.0 / C.CONTROL_HZ
        while not self._stop.is_set():
            now = time.perf_counter()
            with self._lock:
                try:
                    self._tick(min(now - last, 0.25))
                except Exception as err:  # noqa: BLE001  never let one bad frame stop the display
                    self.say(f"**Display error:** {type(err).__name__}: {err}", error=True)
            last = now
            self._stop.wait(max(0.0, period - (time.perf_counter() - now)))

    def start(self) -> StudioApp:
        """Start the display thread (idempotent)."""
        if self._thread is None or not self._thread.is_alive():
            self._stop.clear()
            self._thread = threading.Thread(target=self._loop, name="studio-display", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.session is not None:
            self.session.close()
        self.recorder.close()
        self.server.stop()

    def serve_forever(self) -> None:
        """Play until Ctrl-C, then shut down."""
        self.start()
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            self.close()


def create_studio(
    source: ClipSource,
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    world_config: WorldConfig | None = None,
    draw_mode: DrawMode = "batched",
    verbose: bool = True,
    variants: VariantStore | None = None,
    examples: list[str] | None = None,
    episodes_dir: str | Path | None = None,
    gap_from_prompt: bool = False,
) -> StudioApp:
    """Build the studio (server listening, display thread not yet started); `gap_from_prompt`
    turns *Start gap from the prompt* on (app.py does)."""
    server = viser.ViserServer(host=host, port=port, label="InterAgent Studio", verbose=verbose)
    try:
        return StudioApp(server, source, build_world(world_config), draw_mode=draw_mode, variants=variants,
                         examples=examples, episodes_dir=episodes_dir, gap_from_prompt=gap_from_prompt)  # fmt: skip
    except Exception:
        server.stop()
        raise
