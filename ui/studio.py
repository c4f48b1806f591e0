"""InterAgent Studio: a viser page over the simulated pair.

Two things can be on screen: a *clip* (a library clip or a saved episode, played back
kinematically) or the *live* session (interagent/session.py): one pair driven by Inter-DiT
from a prompt, or two pairs side by side (variant A and variant B, same prompt and seed, in
sync). A display thread draws the current frame at the control rate; the live session's
worker simulates a few frames ahead, so sampling never freezes the page.

Several browser tabs share one studio: the GUI state, the session and the picture are the
same in every tab (viser's GUI is per server), each tab keeps its own camera.
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import mujoco
import numpy as np
import viser

from interagent import paths
from interagent.control import GAP_RANGE, REST_GAP, Episode, checked_gap
from interagent.motion.clip import MotionClip
from interagent.session import LiveRun, LiveSession, check_prompt
from interagent.sim import constants as C
from interagent.sim.scene import World, WorldConfig, build_world
from ui.edges import EdgeDraw, select_attention
from ui.scene_draw import DrawMode, SceneDraw
from ui.variants import VariantStore, make_hint

PAIR_OFFSET = np.array([3.6, 0.0, 0.0])
"""Where the second pair (variant B) stands, relative to the first: beside it on screen."""
PINNED_RGB = np.array([150, 150, 150], np.uint8)
"""The pinned (replayed) agent is drawn grey."""
BODY_PARTS = {"torso": (0, 1, 2), "arms": (3, 4, 5, 6, 7, 8), "legs": (9, 10, 11, 12, 13, 14)}
PLOT_SECONDS = 10.0

CAMERA_OFFSET = (0.45, 1.0, 0.38)  # camera direction: along the pair axis, to its side, up
CAMERA_FOV = np.deg2rad(50.0)


class ClipSource(Protocol):
    """What the studio needs from a motion library."""

    def clip_ids(self) -> list[str]: ...

    def get(self, clip_id: str) -> MotionClip: ...


@dataclass
class StudioGui:
    # run
    variant: viser.GuiDropdownHandle
    compare: viser.GuiCheckboxHandle
    variant_b: viser.GuiDropdownHandle
    prompt: viser.GuiTextHandle
    guidance: viser.GuiSliderHandle
    start_gap: viser.GuiSliderHandle
    run: viser.GuiButtonHandle
    examples: viser.GuiDropdownHandle
    recent: viser.GuiDropdownHandle
    status: viser.GuiMarkdownHandle
    loading: viser.GuiProgressBarHandle
    figures: viser.GuiMarkdownHandle
    # playback
    play: viser.GuiButtonHandle
    step: viser.GuiButtonHandle
    reset: viser.GuiButtonHandle
    frame: viser.GuiSliderHandle
    speed: viser.GuiSliderHandle
    push0: viser.GuiButtonHandle
    push1: viser.GuiButtonHandle
    save: viser.GuiButtonHandle
    episode_file: viser.GuiDropdownHandle
    load: viser.GuiButtonHandle
    # reactive
    pin_agent: viser.GuiDropdownHandle
    pin_clip: viser.GuiDropdownHandle
    pin_apply: viser.GuiButtonHandle
    # edges
    edges_shown: viser.GuiCheckboxHandle
    edges_top_k: viser.GuiSliderHandle
    edges_agent: viser.GuiDropdownHandle
    edges_layer: viser.GuiDropdownHandle
    edges_head: viser.GuiDropdownHandle
    mass_plot: viser.GuiUplotHandle
    # library
    kind: viser.GuiDropdownHandle
    clip: viser.GuiDropdownHandle
    info: viser.GuiMarkdownHandle
    texts: viser.GuiMarkdownHandle


def frame_points(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera position and look-at point that keep root positions xy (T, pairs * 2, 2) in
    view: a three-quarter view from the side of the first pair, its agent 0 on the left."""
    lo, hi = xy.reshape(-1, 2).min(axis=0), xy.reshape(-1, 2).max(axis=0)
    look_at = np.array([*(lo + hi) / 2, 0.8])
    axis = (xy[:, 1] - xy[:, 0]).mean(axis=0)  # from agent 0 to agent 1
    axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-3 else np.array([1.0, 0.0])
    side = np.array([axis[1], -axis[0]])  # the camera stands here, looking back across the pair
    along, across, up = CAMERA_OFFSET
    direction = np.array([*(along * axis + across * side), up])
    distance = 2.6 + 1.1 * float(np.linalg.norm(hi - lo))
    return look_at + distance * direction / np.linalg.norm(direction), look_at


def frame_camera(clip: MotionClip) -> tuple[np.ndarray, np.ndarray]:
    return frame_points(clip.root_pos[..., :2])


def _camera_ready(client: viser.ClientHandle) -> bool:
    try:  # viser asserts until the client's first camera message has arrived
        client.camera.update_timestamp
        return True
    except AssertionError:
        return False


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")[:40] or "episode"


class StudioApp:
    """A viser server, the MuJoCo world drawn in it, a clip player and the live session."""

    def __init__(self, server: viser.ViserServer, source: ClipSource, world: World, *, draw_mode: DrawMode,
                 variants: VariantStore | None = None, examples: list[str] | None = None,
                 episodes_dir: str | Path | None = None, seed: int = 0):  # fmt: skip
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
        self.playing, self.speed, self.frame, self._time = True, 1.0, 0, 0.0
        self.mode = "clip"  # or "live"
        self.session: LiveSession | None = None
        self._session_key: tuple | None = None
        self._loading = False
        self._live_acc = 0.0
        self._shown: tuple | None = None
        self._last_figures = 0.0
        self.recent: list[str] = []
        self.pinned_agent: int | None = None
        self._pin_clip: MotionClip | None = None
        self.clip: MotionClip = source.get(ids[0])
        self._qpos = self.clip.qpos()
        self.world_b = build_world()  # poses the second pair for drawing

        server.scene.set_up_direction("+z")
        server.scene.configure_environment_map("warehouse", environment_intensity=0.45)
        server.scene.add_grid(
            "/floor", width=16.0, height=16.0, plane="xy", cell_size=0.5, section_size=1.0,
            plane_color=(236, 236, 230), plane_opacity=1.0, shadow_opacity=0.25,
            cell_color=(205, 205, 200), section_color=(160, 160, 155), position=(0, 0, -0.001),
        )  # fmt: skip
        agent_geoms = np.concatenate([a.geom_ids for a in world.agents])
        self.draw = SceneDraw(server.scene, world.model, world.data, geom_ids=agent_geoms, mode=draw_mode)
        self.edges = EdgeDraw(server.scene)
        self._colors0 = self.draw.colors.copy()
        self.pair_b = server.scene.add_frame("/pair_b", position=PAIR_OFFSET, show_axes=False, visible=False)
        self.labels = [server.scene.add_label(f"{root}/label", "", position=(0.0, 0.0, 2.1), visible=False) for root in ("/pair_a", "/pair_b")]
        self.draw_b = SceneDraw(server.scene, self.world_b.model, self.world_b.data, geom_ids=agent_geoms, mode=draw_mode, root="/pair_b/mujoco")
        self.edges_b = EdgeDraw(server.scene, name="/pair_b/sig_edges")
        self._agent_rows = [np.isin(self.draw.geom_ids, a.geom_ids) for a in world.agents]
        self.edges_drawn = 0
        self._mass: list[np.ndarray] = []
        self.gui = self._build_gui(ids, examples or [])
        server.on_client_connect(self._on_connect)
        self.select_clip(ids[0])

    # -- GUI ---------------------------------------------------------------------------
    def _build_gui(self, ids: list[str], examples: list[str]) -> StudioGui:
        g = self.server.gui
        g.configure_theme(control_width="large", dark_mode=False)
        names = self.variants.names()
        none = "(no checkpoint)"
        kinds = ["all"] + sorted({self._kind_of(i) for i in ids})
        tabs = g.add_tab_group()
        with tabs.add_tab("Run", viser.Icon.PLAYER_PLAY):
            variant = g.add_dropdown("Variant", names or [none], initial_value=(names or [none])[0], hint="the Inter-DiT checkpoint that drives the pair")
            compare = g.add_checkbox("Side by side", initial_value=False, hint="run variant B next to A: same prompt, same seed, in sync")
            variant_b = g.add_dropdown("Variant B", names or [none], initial_value=(names[1] if len(names) > 1 else (names or [none])[0]))
            prompt = g.add_text("Prompt", initial_value="", hint="what the two people do, e.g. 'two people shake hands.'")
            own = self.variants.guidance(names[0]) if names else 7.0
            guidance = g.add_slider("Guidance", min=1.0, max=12.0, step=0.5, initial_value=own,
                                    hint="classifier-free guidance: higher acts the prompt out more and falls more often, lower stands steadier")  # fmt: skip
            start_gap = g.add_slider("Start gap (m)", min=GAP_RANGE[0], max=GAP_RANGE[1], step=0.05, initial_value=REST_GAP,
                                     hint="metres between the two at the start; the live episode starts again there. "
                                          "An approach walk's clips start 2.5-3.2 m apart, a pat on the shoulder 0.5 m")  # fmt: skip
            run = g.add_button("Run", icon=viser.Icon.PLAYER_PLAY, color="green")
            examples_dd = g.add_dropdown("Examples", ["(pick one)"] + examples[:200], initial_value="(pick one)")
            recent = g.add_dropdown("Recent", ["(none yet)"], initial_value="(none yet)")
            status = g.add_markdown("" if names else f"**No Inter-DiT checkpoint** in `{self.variants.folder}`: {make_hint('sig3')}.")
            loading = g.add_progress_bar(0.0, visible=False, animated=True)
            figures = g.add_markdown("")
        with tabs.add_tab("Playback", viser.Icon.PLAYER_TRACK_NEXT):
            play = g.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            step = g.add_button("Step", icon=viser.Icon.PLAYER_SKIP_FORWARD, hint="one control step (pauses)")
            reset = g.add_button("Reset", icon=viser.Icon.REFRESH, hint="start the episode again (same seed)")
            replay = g.add_button("Replay", icon=viser.Icon.PLAYER_TRACK_PREV, hint="play the recorded episode again from its start")
            frame = g.add_slider("Timeline", min=0, max=max(self.clip.num_frames - 1, 1), step=1, initial_value=0)
            speed = g.add_slider("Speed", min=0.1, max=3.0, step=0.05, initial_value=1.0)
            push0 = g.add_button("Push agent 0", icon=viser.Icon.ARROW_BIG_RIGHT, hint="a 1.2 m/s sideways shove")
            push1 = g.add_button("Push agent 1", icon=viser.Icon.ARROW_BIG_RIGHT)
            save = g.add_button("Save episode", icon=viser.Icon.DEVICE_FLOPPY)
            files = self._episode_files()
            episode_file = g.add_dropdown("Saved episodes", files or ["(none saved)"], initial_value=(files or ["(none saved)"])[0])
            load = g.add_button("Load episode", icon=viser.Icon.FOLDER_OPEN)
        with tabs.add_tab("Reactive", viser.Icon.LINK):
            g.add_markdown("Pin one agent to a clip: it replays the clip (drawn grey), the other reacts to the prompt.")
            pin_agent = g.add_dropdown("Pin", ("nobody", "agent 0", "agent 1"), initial_value="nobody")
            pin_clip = g.add_dropdown("Pinned clip", ["last episode"] + ids, initial_value=ids[0])
            pin_apply = g.add_button("Apply pin", icon=viser.Icon.PIN)
        with tabs.add_tab("SIG edges", viser.Icon.CHART_DOTS):
            edges_shown = g.add_checkbox("Show edges", initial_value=True, hint="kept interaction-graph edges, weighted by attention")
            edges_top_k = g.add_slider("Edges (top-k)", min=1, max=200, step=1, initial_value=40)
            edges_agent = g.add_dropdown("Edges of", ("both", "agent 0", "agent 1"), initial_value="both")
            edges_layer = g.add_dropdown("Layer", ("window", "history"), initial_value="window", hint="IG attention of the predicted window or of the history")
            edges_head = g.add_dropdown("Head", ("mean", "0", "1", "2", "3"), initial_value="mean")
            t = np.zeros(1)
            mass_plot = g.add_uplot(
                (t, t, t, t), (viser.uplot.Series(label="time (s)"), *(viser.uplot.Series(label=k, stroke=c, width=2) for k, c in
                 zip(BODY_PARTS, ("#7a5", "#37c", "#c53")))), title="share of kept weight on the partner's body parts",
                scales={"x": viser.uplot.Scale(time=False), "y": viser.uplot.Scale(range=(0.0, 1.0))}, aspect=1.6,
            )  # fmt: skip
        with tabs.add_tab("Library", viser.Icon.BOOKS):
            kind = g.add_dropdown("Kind", kinds, initial_value="all")
            clip = g.add_dropdown("Clip", ids, initial_value=ids[0])
            info = g.add_markdown("")
            texts = g.add_markdown("")
            g.add_button("Frame the pair", icon=viser.Icon.FOCUS_CENTERED).on_click(lambda _: self.frame_all_cameras())
        gui = StudioGui(variant, compare, variant_b, prompt, guidance, start_gap, run, examples_dd, recent, status, loading, figures,
                        play, step, reset, frame, speed, push0, push1, save, episode_file, load,
                        pin_agent, pin_clip, pin_apply, edges_shown, edges_top_k, edges_agent, edges_layer, edges_head, mass_plot,
                        kind, clip, info, texts)  # fmt: skip
        for handle in (gui.edges_shown, gui.edges_top_k, gui.edges_agent, gui.edges_layer, gui.edges_head):
            handle.on_update(lambda _: self.redraw())

        # viser also fires on_update for values the server itself assigns; the state is
        # updated before the widget, so comparing with it skips our own writes.
        def on_clip(event: viser.GuiEvent) -> None:
            if event.target.value != self.clip_id or self.mode != "clip":
                self.select_clip(event.target.value)

        def on_frame(event: viser.GuiEvent) -> None:
            if int(event.target.value) != self.frame:
                self.seek(int(event.target.value))

        def on_kind(event: viser.GuiEvent) -> None:
            chosen = [i for i in ids if event.target.value == "all" or self._kind_of(i) == event.target.value]
            gui.clip.options = chosen
            if self.clip_id not in chosen:
                self.select_clip(chosen[0])

        def on_pick(event: viser.GuiEvent) -> None:
            if not event.target.value.startswith("("):
                gui.prompt.value = event.target.value

        gui.kind.on_update(on_kind)
        gui.clip.on_update(on_clip)
        gui.frame.on_update(on_frame)
        gui.play.on_click(lambda _: self.set_playing(not self.playing))
        gui.speed.on_update(lambda e: self.set_speed(e.target.value))
        gui.guidance.on_update(lambda e: self.set_guidance(e.target.value))
        gui.start_gap.on_update(lambda e: self.set_start_gap(e.target.value))
        gui.run.on_click(lambda _: self.run_prompt(gui.prompt.value))
        gui.examples.on_update(on_pick)
        gui.recent.on_update(on_pick)
        gui.step.on_click(lambda _: self.step_once())
        gui.reset.on_click(lambda _: self.reset_live())
        replay.on_click(lambda _: (self.seek(0), self.set_playing(True)))
        gui.push0.on_click(lambda _: self.push(0))
        gui.push1.on_click(lambda _: self.push(1))
        gui.save.on_click(lambda _: self.save_episode())
        gui.load.on_click(lambda _: self.load_episode(gui.episode_file.value))
        gui.pin_apply.on_click(lambda _: self.apply_pin(gui.pin_agent.value, gui.pin_clip.value))
        return gui

    @staticmethod
    def _kind_of(clip_id: str) -> str:
        """Library ids are <kind>_<index>; anything else is its own kind."""
        head, _, tail = clip_id.rpartition("_")
        return head if head and tail.isdigit() else clip_id

    def _on_connect(self, client: viser.ClientHandle) -> None:
        """Per-client set-up: point this browser's camera at the pair."""
        deadline = time.monotonic() + 5.0
        while not _camera_ready(client) and time.monotonic() < deadline:
            time.sleep(0.02)
        if _camera_ready(client):
            self._frame_camera(client)

    def _framing(self) -> tuple[np.ndarray, np.ndarray]:
        if self.mode == "live" and self.session is not None:  # every pair's start, pair b at its offset
            xy = np.stack([self.session.frame(r, 0)[0][:, :2] + PAIR_OFFSET[:2] * r for r in range(len(self.session.runs))])
            return frame_points(xy)
        return frame_camera(self.clip)

    def _frame_camera(self, client: viser.ClientHandle) -> None:
        position, look_at = self._framing()
        with client.atomic():
            client.camera.fov = CAMERA_FOV
            client.camera.position = position
            client.camera.look_at = look_at

    def frame_all_cameras(self) -> None:
        position, look_at = self._framing()
        self.server.initial_camera.fov = CAMERA_FOV
        self.server.initial_camera.position = position
        self.server.initial_camera.look_at = look_at
        for client in self.server.get_clients().values():
            if _camera_ready(client):
                self._frame_camera(client)

    def say(self, text: str) -> None:
        """A message in the page (errors, saved files, loading)."""
        self.gui.status.content = text

    # -- clip playback -------------------------------------------------------------------
    @property
    def clip_id(self) -> str:
        return self.clip.clip_id

    def select_clip(self, clip_id: str) -> None:
        with self._lock:
            self._leave_live()
            if clip_id != self.clip.clip_id:
                self.clip = self.source.get(clip_id)
                self._qpos = self.clip.qpos()
            self._show_clip(self.clip)
        self.frame_all_cameras()

    def _show_clip(self, clip: MotionClip) -> None:
        self.clip, self._qpos = clip, clip.qpos()
        self._time, self.frame = 0.0, 0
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

    def seek(self, frame: int) -> None:
        with self._lock:
            if self.mode == "live" and self.session is not None:
                self.frame = self.session.seek(frame)
            else:
                self.frame = int(np.clip(frame, 0, self.clip.num_frames - 1))
                self._time = self.frame / self.clip.fps
            self._show()

    def set_playing(self, playing: bool) -> None:
        with self._lock:
            self.playing = bool(playing)
            if self.session is not None and self.mode == "live":
                self.session.set_running(self.playing)
            self.gui.play.label = "Pause" if self.playing else "Play"
            self.gui.play.icon = viser.Icon.PLAYER_PAUSE if self.playing else viser.Icon.PLAYER_PLAY

    def set_speed(self, speed: float) -> None:
        with self._lock:
            self.speed = float(speed)
            self.gui.speed.value = self.speed

    def _advance(self, dt: float) -> None:
        """Move the clip clock on by dt wall seconds (looping) and draw if the frame changed."""
        duration = self.clip.num_frames / self.clip.fps
        self._time = (self._time + dt * self.speed) % duration
        frame = min(int(self._time * self.clip.fps), self.clip.num_frames - 1)
        if frame != self.frame:
            self.frame = frame
            self._show()

    def redraw(self) -> None:
        with self._lock:
            self._show()

    def _edge_choice(self) -> dict:
        agents = {"both": (0, 1), "agent 0": (0,), "agent 1": (1,)}[self.gui.edges_agent.value]
        head = self.gui.edges_head.value
        return {"layer": 0 if self.gui.edges_layer.value == "window" else 1, "head": None if head == "mean" else int(head), "agents": agents}

    def _pose(self, world: World, qpos: np.ndarray) -> np.ndarray:
        world.set_qpos(qpos)
        mujoco.mj_kinematics(world.model, world.data)
        return np.stack([world.data.xpos[a.body_ids] for a in world.agents])

    def _show(self) -> None:
        """Pose the world(s) at the current frame and send all poses in one atomic batch."""
        choice = self._edge_choice()
        top_k, visible = int(self.gui.edges_top_k.value), bool(self.gui.edges_shown.value)
        if self.mode == "live" and self.session is not None:
            pairs = [self.session.frame(r, self.frame) for r in range(len(self.session.runs))]
        else:
            attention = getattr(self.clip, "attention", None)
            pairs = [(self._qpos[self.frame], None if attention is None else attention[min(self.frame, len(attention) - 1)])]
        colors = self._colors0.copy()
        if self.mode == "live" and self.pinned_agent is not None:
            colors[self._agent_rows[self.pinned_agent]] = PINNED_RGB
        with self.server.atomic():
            for k, (draw, edges, world) in enumerate(((self.draw, self.edges, self.world), (self.draw_b, self.edges_b, self.world_b))):
                if k >= len(pairs):
                    break
                qpos, att = pairs[k]
                bodies = self._pose(world, qpos)
                draw.set_colors(colors)
                draw.update(world.data)
                drawn = edges.update(bodies, select_attention(att, choice["layer"], choice["head"]), top_k=top_k, agents=choice["agents"], visible=visible)
                if k == 0:
                    self.edges_drawn = drawn
            self.pair_b.visible = len(pairs) > 1
            self.gui.frame.value = self.frame

    # -- live ------------------------------------------------------------------------------
    def _leave_live(self) -> None:
        if self.mode == "live" and self.session is not None:
            self.session.set_running(False)
        self.mode = "clip"
        for label in getattr(self, "labels", []):
            label.visible = False

    def _wanted_variants(self) -> list[str]:
        a = self.gui.variant.value
        return [a, self.gui.variant_b.value] if self.gui.compare.value else [a]

    def run_prompt(self, text) -> bool:
        """The Run button: check the prompt, load the variants if needed, and go live."""
        try:
            text = check_prompt(text)
        except (TypeError, ValueError) as err:
            self.say(f"**Cannot run:** {err}.")
            return False
        if not self.variants.names():
            self.say(f"**No Inter-DiT checkpoint** in `{self.variants.folder}`: {make_hint('sig3')}.")
            return False
        if self._loading:
            self.say("Still loading the model; one moment.")
            return False
        key = tuple(self._wanted_variants())
        if self.session is None or self._session_key != key:
            threading.Thread(target=self._load_and_run, args=(key, text), name="studio-load", daemon=True).start()
            return True
        self._go_live(text)
        return True

    def _load_and_run(self, key: tuple, text: str) -> None:
        self._loading = True
        bar = self.gui.loading
        bar.visible, bar.value = True, 5.0
        try:
            runs = []
            for i, name in enumerate(key):
                def progress(fraction, what, i=i):
                    bar.value = 100.0 * (i + fraction) / len(key)
                    self.say(f"Loading: {what}…")
                runs.append(LiveRun(name, self.variants.controller(name, seed=self.seed, progress=progress, start_gap=self.gui.start_gap.value)))
            old, self.session = self.session, LiveSession(runs)
            if old is not None:
                old.close()
            self._session_key = key
            if self.pinned_agent is not None:
                self.session.pin(self.pinned_agent, self._pin_clip)
            self.say("")
            self._go_live(text)
        except Exception as err:  # a missing or corrupt checkpoint: say so, keep the studio usable
            self.say(f"**Cannot load the model:** {err}")
        finally:
            bar.visible = False
            self._loading = False

    def set_guidance(self, value: float) -> None:
        """The guidance scale every live run samples with from its next sampling on."""
        if self.session is not None:
            for r in self.session.runs:
                r.controller.guidance = float(value)

    def set_start_gap(self, value: float) -> None:
        """Where the live pair starts, metres between the pelvises: the episode starts again
        there (with an agent pinned, both start where the clip has them instead)."""
        if self.session is None:
            return  # a new session takes the slider's value
        gap = checked_gap(float(value))
        if self.session.runs[0].controller.start_gap == gap:
            return
        with self.session.lock:
            for r in self.session.runs:
                r.controller.start_gap = gap
        if self.pinned_agent is not None:
            self.say(f"Start gap {gap:.2f} m: it applies once the pin is released (a pinned clip sets where both start).")
        elif self.mode == "live":
            self.reset_live()
            self.frame_all_cameras()  # the pair spans another width now

    def _go_live(self, text: str) -> None:
        self.set_guidance(self.gui.guidance.value)
        with self._lock:
            self.mode = "live"
            self.session.set_prompt(text)
            self.gui.prompt.value = text
            if text in self.recent:
                self.recent.remove(text)
            self.recent.insert(0, text)
            self.recent = self.recent[:10]
            self.gui.recent.options = self.recent
            self.gui.info.content = f"**Live:** {' vs '.join(r.name for r in self.session.runs)}"
            runs = self.session.runs
            for k, label in enumerate(self.labels):  # name the pairs when there are two
                label.visible = len(runs) > 1 and k < len(runs)
                if label.visible:
                    label.text = f"{'AB'[k]}: {runs[k].name}"
            self.set_playing(True)
            self._shown = None
        self.frame_all_cameras()

    def step_once(self) -> None:
        self.set_playing(False)
        if self.mode == "live" and self.session is not None:
            self.session.step_once()
            self.frame = self.session.cursor
        else:
            self.frame = (self.frame + 1) % self.clip.num_frames
        self.redraw()

    def reset_live(self) -> None:
        if self.mode == "live" and self.session is not None:
            self.session.reset()
            self.frame = 0
            self.set_playing(True)
        else:
            self.seek(0)

    def push(self, agent: int) -> None:
        if self.mode != "live" or self.session is None:
            self.say("A push acts on the live simulation: run a prompt first.")
            return
        if self.pinned_agent == agent:
            self.say(f"Agent {agent} is pinned to a clip; push the other one.")
            return
        self.session.push(agent)
        self.say(f"Pushed agent {agent}.")

    def apply_pin(self, who: str, clip_name: str) -> None:
        agent = {"nobody": None, "agent 0": 0, "agent 1": 1}[who]
        clip = None
        if agent is not None:
            if clip_name == "last episode":
                if self.session is None or not self.session.runs[0].controller.episode.qpos:
                    self.say("There is no episode yet to pin to: run a prompt first, or pick a library clip.")
                    return
                clip = self.session.runs[0].controller.episode.to_clip("last episode")
            else:
                clip = self.source.get(clip_name)
        self.pinned_agent, self._pin_clip = agent, clip
        with self.server.atomic():  # the widgets show the pin however it was set
            self.gui.pin_agent.value = who
            if clip_name in self.gui.pin_clip.options:
                self.gui.pin_clip.value = clip_name
        if self.session is not None:
            self.session.pin(agent, clip)
            self.frame = 0
        self.say("Released the pin." if agent is None else f"Agent {agent} replays `{clip.clip_id}`; the other reacts. Press Run.")
        self.redraw()

    def _episode_files(self) -> list[str]:
        return sorted((p.name for p in self.episodes_dir.glob("*.npz")), reverse=True) if self.episodes_dir.is_dir() else []

    def save_episode(self) -> list[Path]:
        if self.session is None or self.session.head == 0:
            self.say("Nothing to save yet: run a prompt first.")
            return []
        self.episodes_dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = []
        with self.session.lock:
            for r in self.session.runs:
                ep = r.controller.episode
                ep.meta.update(variant=r.name, figures=r.figures(), seed=self.seed)
                path = self.episodes_dir / f"{stamp}-{_slug(self.session.prompt or '')}-{r.name}.npz"
                ep.save(path)
                out.append(path)
        files = self._episode_files()
        self.gui.episode_file.options = files
        self.gui.episode_file.value = out[0].name
        self.say("Saved " + ", ".join(f"`{p}`" for p in out))
        return out

    def load_episode(self, name: str) -> bool:
        path = self.episodes_dir / name if not Path(name).is_absolute() else Path(name)
        try:
            ep = Episode.load(path)
        except (FileNotFoundError, ValueError) as err:
            self.say(f"**Cannot load the episode:** {err}")
            return False
        clip = ep.to_clip(f"episode:{path.stem}")
        clip.attention = np.asarray(ep.attention, dtype=np.float32)
        with self._lock:
            self._leave_live()
            self._show_clip(clip)
        self.say(f"Loaded `{path.name}` ({len(ep.qpos)} frames); play or scrub it on the timeline.")
        self.frame_all_cameras()
        return True

    def _update_live_panel(self) -> None:
        s = self.session
        rows = ["| | " + " | ".join(r.name for r in s.runs) + " |", "|---|" + "---|" * len(s.runs)]
        figs = [r.figures() for r in s.runs]

        def fell(f):
            return ", ".join(f"agent {a} at {t} s" for a, t in enumerate(f["fell_at_s"]) if t is not None) or "no"

        for label, fn in (("fallen", fell), ("real-time factor", lambda f: f["rtf"]), ("floating (mm)", lambda f: f["floating_mm"]),
                          ("skating (mm/frame)", lambda f: f["skating_mm"]), ("jerk (m/s³)", lambda f: f["jerk"]),
                          ("simulated (s)", lambda f: f["seconds"])):  # fmt: skip
            rows.append(f"| {label} | " + " | ".join(str(fn(f)) for f in figs) + " |")
        self.gui.figures.content = "\n".join(rows)
        if s.message:
            self.say(s.message)
        self.gui.frame.max = max(s.head - 1, 1)
        # the partner-body-part share of the kept weight over the last seconds
        ep = s.runs[0].controller.episode
        n = min(len(ep.attention), int(PLOT_SECONDS * C.CONTROL_HZ))
        if n >= 2:
            choice = self._edge_choice()
            att = np.stack([select_attention(a, choice["layer"], choice["head"]) for a in ep.attention[-n:]]).astype(np.float32)
            att = att[:, list(choice["agents"])].sum(1)  # (n, own j, other i)
            per_part = np.stack([att[:, :, list(idx)].sum((1, 2)) for idx in BODY_PARTS.values()], 1)
            share = per_part / np.maximum(per_part.sum(1, keepdims=True), 1e-9)
            t = (np.arange(len(ep.attention) - n, len(ep.attention)) / C.CONTROL_HZ).astype(np.float64)
            self.gui.mass_plot.data = (t, *share.T.astype(np.float64))

    # -- lifecycle -----------------------------------------------------------------------
    def _tick(self, dt: float) -> None:
        if self.mode == "live" and self.session is not None:
            s = self.session
            if self.playing:
                self._live_acc += dt * self.speed * C.CONTROL_HZ
                n = int(self._live_acc)
                before = s.cursor
                s.advance_cursor(n)
                self._live_acc = self._live_acc - n if s.cursor - before == n else 0.0
            self.frame = s.cursor
            shown = (self.frame, s.head if self.frame >= s.head - 1 else -1)
            if shown != self._shown:
                self._shown = shown
                self._show()
            if time.monotonic() - self._last_figures > 0.5:
                self._last_figures = time.monotonic()
                self._update_live_panel()
        elif self.playing:
            self._advance(dt)

    def _loop(self) -> None:
        last = time.perf_counter()
        period = 1.0 / C.CONTROL_HZ
        while not self._stop.is_set():
            now = time.perf_counter()
            with self._lock:
                try:
                    self._tick(min(now - last, 0.25))
                except Exception as err:  # never let one bad frame stop the display
                    self.say(f"**Display error:** {type(err).__name__}: {err}")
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
) -> StudioApp:
    """Build the studio (server listening, display thread not yet started)."""
    server = viser.ViserServer(host=host, port=port, label="InterAgent Studio", verbose=verbose)
    try:
        return StudioApp(server, source, build_world(world_config), draw_mode=draw_mode, variants=variants,
                         examples=examples, episodes_dir=episodes_dir)  # fmt: skip
    except Exception:
        server.stop()
        raise
