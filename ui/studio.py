"""Studio page: pick a two-person library clip and play it back in the MuJoCo world."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Protocol

import mujoco
import numpy as np
import viser

from interagent.motion.clip import MotionClip
from interagent.sim.scene import World, WorldConfig, build_world
from ui.edges import EdgeDraw
from ui.scene_draw import DrawMode, SceneDraw

CAMERA_OFFSET = (0.45, 1.0, 0.38)  # camera direction: along the pair axis, to its side, up
CAMERA_FOV = np.deg2rad(50.0)


class ClipSource(Protocol):
    """What the studio needs from a motion library."""

    def clip_ids(self) -> list[str]: ...

    def get(self, clip_id: str) -> MotionClip: ...


@dataclass
class StudioGui:
    kind: viser.GuiDropdownHandle
    clip: viser.GuiDropdownHandle
    play: viser.GuiButtonHandle
    frame: viser.GuiSliderHandle
    speed: viser.GuiSliderHandle
    info: viser.GuiMarkdownHandle
    texts: viser.GuiMarkdownHandle
    edges_shown: viser.GuiCheckboxHandle
    edges_top_k: viser.GuiSliderHandle
    edges_agent: viser.GuiDropdownHandle


def frame_camera(clip: MotionClip) -> tuple[np.ndarray, np.ndarray]:
    """Camera position and look-at point that keep both agents of the clip in view: a
    three-quarter view from the side of the pair, agent 0 on the left of the screen."""
    xy = clip.root_pos[..., :2]
    lo, hi = xy.reshape(-1, 2).min(axis=0), xy.reshape(-1, 2).max(axis=0)
    look_at = np.array([*(lo + hi) / 2, 0.8])
    axis = (xy[:, 1] - xy[:, 0]).mean(axis=0)  # from agent 0 to agent 1
    axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-3 else np.array([1.0, 0.0])
    side = np.array([axis[1], -axis[0]])  # the camera stands here, looking back across the pair
    along, across, up = CAMERA_OFFSET
    direction = np.array([*(along * axis + across * side), up])
    distance = 2.6 + 1.1 * float(np.linalg.norm(hi - lo))
    return look_at + distance * direction / np.linalg.norm(direction), look_at


def _camera_ready(client: viser.ClientHandle) -> bool:
    try:  # viser asserts until the client's first camera message has arrived
        client.camera.update_timestamp
        return True
    except AssertionError:
        return False


class StudioApp:
    """A viser server, the MuJoCo world drawn in it, and a clip player (thread-safe)."""

    def __init__(self, server: viser.ViserServer, source: ClipSource, world: World, *, draw_mode: DrawMode):
        self.server, self.source, self.world = server, source, world
        ids = list(source.clip_ids())
        if not ids:
            raise ValueError("the clip source holds no clips")
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.playing, self.speed, self.frame, self._time = True, 1.0, 0, 0.0
        self.clip: MotionClip = source.get(ids[0])
        self._qpos = self.clip.qpos()

        server.scene.set_up_direction("+z")
        server.scene.configure_environment_map("warehouse", environment_intensity=0.45)
        server.scene.add_grid(
            "/floor", width=12.0, height=12.0, plane="xy", cell_size=0.5, section_size=1.0,
            plane_color=(236, 236, 230), plane_opacity=1.0, shadow_opacity=0.25,
            cell_color=(205, 205, 200), section_color=(160, 160, 155), position=(0, 0, -0.001),
        )  # fmt: skip
        agent_geoms = np.concatenate([a.geom_ids for a in world.agents])
        self.draw = SceneDraw(server.scene, world.model, world.data, geom_ids=agent_geoms, mode=draw_mode)
        self.edges = EdgeDraw(server.scene)
        self.edges_drawn = 0
        self.gui = self._build_gui(ids)
        server.on_client_connect(self._on_connect)
        self.select_clip(ids[0])

    # -- GUI ---------------------------------------------------------------------------
    def _build_gui(self, ids: list[str]) -> StudioGui:
        g = self.server.gui
        g.configure_theme(control_width="large", dark_mode=False)
        g.add_markdown("**Library clip playback** in the MuJoCo world")
        kinds = ["all"] + sorted({self._kind_of(i) for i in ids})
        gui = StudioGui(
            kind=g.add_dropdown("Kind", kinds, initial_value="all"),
            clip=g.add_dropdown("Clip", ids, initial_value=ids[0]),
            play=g.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE),
            frame=g.add_slider("Frame", min=0, max=self.clip.num_frames - 1, step=1, initial_value=0),
            speed=g.add_slider("Speed", min=0.1, max=3.0, step=0.05, initial_value=1.0),
            info=g.add_markdown(""),
            texts=g.add_markdown(""),
            edges_shown=g.add_checkbox("SIG edges", initial_value=True, hint="kept interaction-graph edges of episodes"),
            edges_top_k=g.add_slider("Edges (top-k)", min=1, max=200, step=1, initial_value=40),
            edges_agent=g.add_dropdown("Edges of", ("both", "agent 0", "agent 1"), initial_value="both"),
        )
        for handle in (gui.edges_shown, gui.edges_top_k, gui.edges_agent):
            handle.on_update(lambda _: self.redraw())
        # viser also fires on_update for values the server itself assigns; the state is
        # updated before the widget, so comparing with it skips our own writes.
        def on_clip(event: viser.GuiEvent) -> None:
            if event.target.value != self.clip_id:
                self.select_clip(event.target.value)

        def on_frame(event: viser.GuiEvent) -> None:
            if int(event.target.value) != self.frame:
                self.seek(int(event.target.value))

        def on_kind(event: viser.GuiEvent) -> None:
            chosen = [i for i in ids if event.target.value == "all" or self._kind_of(i) == event.target.value]
            gui.clip.options = chosen
            if self.clip_id not in chosen:
                self.select_clip(chosen[0])

        gui.kind.on_update(on_kind)
        gui.clip.on_update(on_clip)
        gui.frame.on_update(on_frame)
        gui.play.on_click(lambda _: self.set_playing(not self.playing))
        gui.speed.on_update(lambda e: self.set_speed(e.target.value))
        g.add_button("Frame the pair", icon=viser.Icon.FOCUS_CENTERED).on_click(lambda _: self.frame_all_cameras())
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

    def _frame_camera(self, client: viser.ClientHandle) -> None:
        position, look_at = frame_camera(self.clip)
        with client.atomic():
            client.camera.fov = CAMERA_FOV
            client.camera.position = position
            client.camera.look_at = look_at

    def frame_all_cameras(self) -> None:
        position, look_at = frame_camera(self.clip)
        self.server.initial_camera.fov = CAMERA_FOV
        self.server.initial_camera.position = position
        self.server.initial_camera.look_at = look_at
        for client in self.server.get_clients().values():
            if _camera_ready(client):
                self._frame_camera(client)

    # -- playback state (called from GUI callbacks, tests and the playback thread) -------
    @property
    def clip_id(self) -> str:
        return self.clip.clip_id

    def select_clip(self, clip_id: str) -> None:
        with self._lock:
            if clip_id != self.clip.clip_id:
                self.clip = self.source.get(clip_id)
                self._qpos = self.clip.qpos()
            self._time, self.frame = 0.0, 0
            texts = "\n".join(f"- {t}" for t in self.clip.texts) or "_(no texts)_"
            with self.server.atomic():
                self.gui.clip.value = clip_id
                self.gui.frame.value = 0
                self.gui.frame.max = self.clip.num_frames - 1
                self.gui.info.content = (
                    f"`{self.clip.clip_id}` · kind **{self.clip.kind}** · "
                    f"{self.clip.num_frames} frames · {self.clip.seconds:.1f} s at {self.clip.fps:g} fps"
                )
                self.gui.texts.content = f"**Texts**\n\n{texts}"
            self._show()
        self.frame_all_cameras()

    def seek(self, frame: int) -> None:
        with self._lock:
            self.frame = int(np.clip(frame, 0, self.clip.num_frames - 1))
            self._time = self.frame / self.clip.fps
            self._show()

    def set_playing(self, playing: bool) -> None:
        with self._lock:
            self.playing = bool(playing)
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

    def _show(self) -> None:
        """Pose the world at the current frame and send all poses in one atomic batch."""
        self.world.set_qpos(self._qpos[self.frame])
        mujoco.mj_kinematics(self.world.model, self.world.data)
        attention = getattr(self.clip, "attention", None)
        with self.server.atomic():
            self.draw.update(self.world.data)
            bodies = np.stack([self.world.data.xpos[a.body_ids] for a in self.world.agents])
            agents = {"both": (0, 1), "agent 0": (0,), "agent 1": (1,)}[self.gui.edges_agent.value]
            self.edges_drawn = self.edges.update(
                bodies, None if attention is None else attention[min(self.frame, len(attention) - 1)],
                top_k=int(self.gui.edges_top_k.value), agents=agents, visible=bool(self.gui.edges_shown.value),
            )  # fmt: skip
            self.gui.frame.value = self.frame

    # -- lifecycle -----------------------------------------------------------------------
    def _loop(self) -> None:
        last = time.perf_counter()
        while not self._stop.is_set():
            with self._lock:
                period = 1.0 / self.clip.fps
                now = time.perf_counter()
                if self.playing:
                    self._advance(min(now - last, 0.25))
                last = now
            self._stop.wait(max(0.0, period - (time.perf_counter() - now)))

    def start(self) -> StudioApp:
        """Start the playback thread (idempotent)."""
        if self._thread is None or not self._thread.is_alive():
            self._stop.clear()
            self._thread = threading.Thread(target=self._loop, name="studio-playback", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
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
) -> StudioApp:
    """Build the studio (server listening, playback thread not yet started)."""
    server = viser.ViserServer(host=host, port=port, label="InterAgent Studio", verbose=verbose)
    try:
        return StudioApp(server, source, build_world(world_config), draw_mode=draw_mode)
    except Exception:
        server.stop()
        raise
