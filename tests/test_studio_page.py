"""The studio page: geom drawing, playback state, and the real page in headless Chromium."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import socket
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
import viser

from interagent.control import Episode
from interagent.motion.clip import MotionClip
from interagent.sim import constants as C
from interagent.sim.scene import build_world
from ui.scene_draw import SceneDraw
from ui.studio import create_studio, frame_camera

ROOT = Path(__file__).resolve().parents[1]

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--enable-unsafe-swiftshader",
]  # fmt: skip
PROMPT_INPUT = "xpath=//label[text()='Prompt']/following::input[1]"  # viser's text input is not tied to its label: the one after it


def hand_clip(clip_id: str, text: str, wave: bool, frames: int = 60) -> MotionClip:
    """Both agents standing face to face; with `wave`, agent 0 swings its right arm."""
    root_pos = np.tile([[-0.5, 0.0, 0.93], [0.5, 0.0, 0.93]], (frames, 1, 1))
    root_quat = np.tile([[1.0, 0, 0, 0], [0.0, 0, 0, 1]], (frames, 1, 1))
    dof = np.zeros((frames, 2, C.N_DOF))
    if wave:
        s = np.sin(np.linspace(0, 4 * np.pi, frames))
        dof[:, 0, C.DOF_INDEX["right_shoulder_y"]] = -1.4
        dof[:, 0, C.DOF_INDEX["right_shoulder_z"]] = 0.5 * s
        dof[:, 0, C.DOF_INDEX["right_elbow"]] = 1.7 + 0.2 * s
    return MotionClip(clip_id, "test", [text], root_pos, root_quat, dof)


class HandClips:
    def __init__(self) -> None:
        clips = [
            hand_clip("tiny_wave", "A waves at B.", True),
            hand_clip("tiny_stand", "They stand still.", False, frames=40),
        ]
        self._clips = {c.clip_id: c for c in clips}

    def clip_ids(self) -> list[str]:
        return list(self._clips)

    def get(self, clip_id: str) -> MotionClip:
        return self._clips[clip_id]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float = 10.0, interval: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    out = np.zeros((len(q), 9))
    for i, qi in enumerate(q):
        mujoco.mju_quat2Mat(out[i], qi / np.linalg.norm(qi))
    return out


# -- (a) scene_draw ------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["batched", "per_geom"])
def test_scene_draw_follows_mujoco_geom_poses(mode):
    world = build_world()
    model, data = world.model, world.data
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        draw = SceneDraw(server.scene, model, data, mode=mode)
        solid = [g for g in range(model.ngeom) if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE]
        assert draw.geom_ids.tolist() == solid  # one mesh (or instance) per geom, floor excluded
        assert len(solid) == sum(len(a.geom_ids) for a in world.agents)
        if mode == "per_geom":
            assert draw.num_handles == len(solid)
        else:  # identical geoms (left/right limbs of one agent) share a handle
            assert draw.num_handles < len(solid)

        rng = np.random.default_rng(3)
        qpos = world.get_qpos()
        qpos[:, 7:] += rng.uniform(-0.4, 0.4, size=(2, C.N_DOF))
        qpos[0, :3] += [0.2, -0.3, 0.05]
        qpos[1, 3:7] = [np.cos(0.4), 0.0, 0.0, np.sin(0.4)]
        world.set_qpos(qpos)
        mujoco.mj_kinematics(model, data)
        draw.update(data)

        pos, quat = draw.drawn_poses()
        np.testing.assert_allclose(pos, data.geom_xpos[draw.geom_ids], atol=1e-5)
        np.testing.assert_allclose(quat_to_mat(quat), data.geom_xmat[draw.geom_ids], atol=1e-5)
    finally:
        server.stop()


# -- playback state, no browser ------------------------------------------------------------
def test_studio_playback_state():
    app = create_studio(HandClips(), port=free_port(), verbose=False)
    try:
        assert app.clip_id == "tiny_wave" and app.frame == 0
        app.seek(10)
        assert app.frame == 10 and app.gui.frame.value == 10
        drawn, _ = app.stage.draw.drawn_poses()
        np.testing.assert_allclose(drawn, app.world.data.geom_xpos[app.stage.draw.geom_ids], atol=1e-5)

        app.start()
        assert wait_for(lambda: app.frame not in (10, 11), timeout=5.0), "frame does not advance"
        app.set_playing(False)
        paused_at = app.frame
        time.sleep(0.3)
        assert app.frame == paused_at and app.gui.play.label == "Play"

        app.gui.clip.value = "tiny_stand"  # as if picked in the dropdown
        assert app.clip_id == "tiny_stand" and app.frame == 0 and app.gui.frame.max == 39
        assert "They stand still." in app.gui.texts.content
    finally:
        app.close()


@pytest.mark.parametrize("yaw", [0.0, 0.7, 2.4, -2.0])
def test_camera_sees_the_pair_side_on_with_agent0_left(yaw):
    clip = hand_clip("turned", "x", False)
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    clip.root_pos[..., :2] = clip.root_pos[..., :2] @ rot.T + [2.0, -1.0]
    position, look_at = frame_camera(clip)
    forward = (look_at - position)[:2] / np.linalg.norm((look_at - position)[:2])
    right = np.array([forward[1], -forward[0]])  # forward x up, in the floor plane
    axis = clip.root_pos[0, 1, :2] - clip.root_pos[0, 0, :2]
    np.testing.assert_allclose(look_at[:2], [2.0, -1.0], atol=1e-6)
    assert right @ axis > 0.8 * np.linalg.norm(axis)  # agent 0 left, agent 1 right, no occlusion
    assert position[2] > look_at[2]


def test_app_opens_a_library_or_a_preview(tmp_path, monkeypatch):
    """Without a built library the studio shows one generated clip per kind, not an error."""
    spec = importlib.util.spec_from_file_location("studio_app_main", ROOT / "app.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setenv("INTERAGENT_DATA", str(tmp_path))
    from interagent.motion.generator import KINDS

    preview = module.open_clips(None)
    assert {cid.rsplit("_", 1)[0] for cid in preview.clip_ids()} == set(KINDS)
    clip = preview.get(preview.clip_ids()[0])
    assert clip.texts and clip.num_frames > 30
    clip.save(tmp_path / "one.npz")
    assert module.open_clips(str(tmp_path / "one.npz")).clip_ids() == [clip.clip_id]


# -- (b) the page in headless Chromium -----------------------------------------------------
@contextlib.contextmanager
def studio_in_chromium(app, viewport=(800, 560)):
    """(browser, page) on the started `app`, the page loaded and its client connected."""
    sync_api = pytest.importorskip("playwright.sync_api")
    pytest.importorskip("PIL")
    port = app.server.get_port()
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
            page.goto(f"http://127.0.0.1:{port}")
            page.wait_for_selector("canvas", timeout=30_000)
            assert wait_for(lambda: len(app.server.get_clients()) == 1, timeout=15.0)
            yield browser, page
        finally:
            browser.close()


# viser's page holds two canvases: an empty overlay and the WebGL one (the largest buffer).
TAG_SCENE_CANVAS = """() => { const cs = Array.from(document.querySelectorAll('canvas'));
  const c = cs.reduce((a, b) => (b.width * b.height > a.width * a.height ? b : a));
  c.dataset.scene = '1'; return [c.width, c.height, !!c.getContext('webgl2')]; }"""
HIDE_OVERLAYS = """(hide) => { const c = document.querySelector('canvas[data-scene]');
  for (const el of document.body.querySelectorAll('*'))
    if (!el.contains(c)) el.style.visibility = hide ? 'hidden' : ''; }"""


def scene_pixels(page) -> np.ndarray:
    """The WebGL canvas as RGB, captured with the panel and notifications hidden."""
    from PIL import Image

    page.evaluate(HIDE_OVERLAYS, True)
    try:
        box = page.locator("canvas[data-scene]").bounding_box()
        png = page.screenshot(clip=box)  # much faster than an element screenshot here
    finally:
        page.evaluate(HIDE_OVERLAYS, False)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def looks_drawn(rgb: np.ndarray) -> tuple[float, int, int]:
    """Pixel spread, and counts of agent-0 blue and agent-1 orange pixels."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    blue = np.count_nonzero((b - r > 35) & (g - r > 15) & (b > g))
    orange = np.count_nonzero((r - b > 60) & (g - b > 20) & (r > 120))
    return float(rgb.reshape(-1, 3).std(axis=0).max()), blue, orange


@pytest.mark.browser
@pytest.mark.slow
@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed (apt-get install chromium)")
def test_studio_page_in_chromium():
    app = create_studio(HandClips(), port=free_port(), verbose=False).start()
    try:
        with studio_in_chromium(app) as (_browser, page):
            page.get_by_role("tab", name="Library").click()
            page.get_by_text("A waves at B.").wait_for(timeout=30_000)
            width, height, webgl2 = page.evaluate(TAG_SCENE_CANVAS)
            assert width > 0 and height > 0 and webgl2

            # The canvas is drawn: not one flat colour, and both agents' colours show.
            state = {}

            def drawn() -> bool:
                state["v"] = spread, blue, orange = looks_drawn(scene_pixels(page))
                return spread > 10 and blue > 2000 and orange > 2000

            assert wait_for(drawn, timeout=30.0, interval=0.5), f"canvas not drawn: {state.get('v')}"

            # The frame advances while playing (server state).
            start = app.frame
            assert wait_for(lambda: app.frame != start, timeout=5.0)

            # Choosing another clip in the dropdown changes the server's clip.
            page.get_by_label("Clip", exact=True).click()
            page.get_by_role("option", name="tiny_stand").click()
            assert wait_for(lambda: app.clip_id == "tiny_stand", timeout=10.0)
            page.get_by_text("They stand still.").wait_for(timeout=10_000)
            assert wait_for(lambda: app.frame > 3, timeout=5.0), "new clip does not play"
    finally:
        app.close()


def test_top_edges_pick_the_heaviest_kept_edges():
    from interagent.sig_edges import top_edges

    rng = np.random.default_rng(0)
    bodies = rng.normal(size=(2, 15, 3))
    att = np.zeros((2, 15, 15))
    att[0, 5, 5], att[0, 2, 8], att[1, 14, 0] = 0.5, 0.2, 0.9  # own j -> other i
    segs, w = top_edges(bodies, att, top_k=2)
    np.testing.assert_allclose(w, [1.0, 0.5 / 0.9])
    np.testing.assert_allclose(segs[0], [bodies[1, 14], bodies[0, 0]])  # agent 1's body 14 to agent 0's body 0
    np.testing.assert_allclose(segs[1], [bodies[0, 5], bodies[1, 5]])
    segs, w = top_edges(bodies, att, top_k=10, agents=(0,))
    assert len(w) == 2


def test_episode_playback_draws_the_sig_edges(tmp_path):
    """An episode written by the controller plays in the studio with its kept edges."""
    spec = importlib.util.spec_from_file_location("studio_app_main", ROOT / "app.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    from interagent.control import Episode

    clip = hand_clip("e", "x", True, frames=20)
    att = np.zeros((20, 2, 15, 15), np.float32)
    att[:, 0, 5, 5] = np.linspace(0.1, 1.0, 20)
    att[:, 1, 8, 2] = 0.3
    ep = Episode(list(clip.qpos()), list(np.zeros((20, 2, 34))), list(np.zeros((20, 2, 28))), list(att), [(0, "two people wave.")], {})
    ep.save(tmp_path / "ep.npz")
    source = module.open_clips(str(tmp_path / "ep.npz"))
    app = create_studio(source, port=free_port(), verbose=False)
    try:
        app.seek(10)
        assert app.stage.edges_drawn == 2
        app.gui.edges_agent.value = "agent 1"
        assert app.stage.edges_drawn == 1
        app.gui.edges_shown.value = False
        assert app.stage.edges_drawn == 0
    finally:
        app.close()


def test_kind_filter_narrows_the_clip_picker():
    class Lib(HandClips):
        def __init__(self):
            clips = [hand_clip(f"{k}_{i:04d}", k, k == "wave") for k in ("hug", "wave") for i in range(2)]
            self._clips = {c.clip_id: c for c in clips}

    app = create_studio(Lib(), port=free_port(), verbose=False)
    try:
        assert list(app.gui.kind.options) == ["all", "hug", "wave"]
        app.gui.kind.value = "wave"
        assert list(app.gui.clip.options) == ["wave_0000", "wave_0001"] and app.clip_id == "wave_0000"
        app.gui.kind.value = "all"
        assert len(app.gui.clip.options) == 4 and app.clip_id == "wave_0000"
    finally:
        app.close()


# -- the live studio -------------------------------------------------------------------------
def test_live_studio_without_a_browser(tiny_variants, tmp_path):
    """Run, compare, pin, push, save and load through the app's own calls."""
    app = create_studio(HandClips(), port=free_port(), verbose=False, variants=tiny_variants, episodes_dir=tmp_path / "eps").start()
    try:
        assert not app.run_prompt("  ") and "empty" in app.gui.status.content
        assert not app.run_prompt("x" * 400) and "at most" in app.gui.status.content
        assert app.run_prompt("two people shake hands.")
        assert wait_for(lambda: app.mode == "live" and app.session.head > 10, timeout=60.0)
        assert wait_for(lambda: app.frame > 5, timeout=10.0)  # the display follows the simulation
        assert app.gui.recent.options[1] == "two people shake hands."
        assert app.gui.status.content == ""  # the earlier error went once a run succeeded
        assert not app.run_prompt("   ") and "empty" in app.gui.status.content
        assert app.run_prompt("两个人握手") and "English only" in app.gui.status.content and app.session.prompt == "两个人握手"
        assert app.gui.recent.value == "(pick one)" and list(app.gui.recent.options) == ["(pick one)", "两个人握手", "two people shake hands."]
        app.gui.recent.value = "two people shake hands."  # a pick puts it back in the prompt field
        assert app.gui.prompt.value == "two people shake hands."
        assert app.run_prompt("two people shake hands.") and app.gui.status.content == ""
        app.gui.guidance.value = 4.5  # applies to the live run from its next sampling on
        assert wait_for(lambda: app.session.runs[0].controller.guidance == 4.5, timeout=5.0)
        app.gui.temperature.value = 0.5  # so does the starting noise's scale
        assert wait_for(lambda: app.session.runs[0].controller.temperature == 0.5, timeout=5.0)
        app.gui.onset_s.value, app.gui.onset_guidance.value = 0.8, 3.5  # and the onset sampler's length and guidance
        assert wait_for(lambda: app.session.runs[0].controller.onset[::2] == (0.8, 3.5), timeout=5.0)
        app.gui.start_gap.value = 2.8  # the live episode starts again, 2.8 m apart
        assert wait_for(lambda: app.session.runs[0].controller.start_gap == 2.8 and app.session.head > 10, timeout=60.0)
        qpos0 = app.session.runs[0].controller.episode.qpos[0]
        assert np.linalg.norm(qpos0[0, :2] - qpos0[1, :2]) == pytest.approx(2.8, abs=0.05)
        app.gui.push_mps.value = 0.6  # the push's strength
        app.push(0)
        assert any(e == "push agent 0 (0.0, 0.6, 0.0) m/s" for _, e in app.session.runs[0].controller.episode.events)
        saved = app.save_episode()
        assert len(saved) == 1 and saved[0].is_file()

        app.gui.compare.value = True
        app.gui.variant_b.value = "fig3"
        old = app.session
        assert app.run_prompt("two people hug.")
        assert wait_for(lambda: app.session is not old and app.session.head > 5, timeout=60.0)
        assert [r.name for r in app.session.runs] == ["sig3", "fig3"]
        assert [r.controller.guidance for r in app.session.runs] == [4.5, 3.5]  # the slider's for the first, its own for the second
        assert [r.controller.start_gap for r in app.session.runs] == [2.8, 2.8]
        assert wait_for(lambda: app.stage.pair_b.visible, timeout=10.0)  # drawn by the display thread

        app.apply_pin("agent 1", "tiny_wave")
        assert app.pinned_agent == 1 and app.run_prompt("one person waves back.")
        assert wait_for(lambda: app.session.head > 5, timeout=30.0)
        assert wait_for(lambda: (app.stage.draw.colors[app.stage.agent_rows[1]] == [150, 150, 150]).all(), timeout=10.0)  # drawn grey

        assert app.load_episode(saved[0].name) and app.mode == "clip" and app.clip.num_frames >= 10
        assert not app.load_episode("missing.npz") and "Cannot load" in app.gui.status.content
    finally:
        app.close()


def test_picking_a_variant_shows_its_own_guidance_and_side_by_side_keeps_each_ones(tiny_variants, tmp_path):
    import json

    meta_path = tiny_variants.path("fig3").with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    meta["model_config"]["guidance"] = 1.0  # as `dit export --guidance 1` writes it
    meta["model_config"].update(onset_s=0.5, onset_guidance=3.0)  # and `--onset-s 0.5 --onset-guidance 3`
    meta_path.write_text(json.dumps(meta))
    app = create_studio(HandClips(), port=free_port(), verbose=False, variants=tiny_variants, episodes_dir=tmp_path / "eps").start()
    try:
        own = tiny_variants.guidance("sig3")
        assert app.gui.guidance.value == own != 1.0
        assert (app.gui.onset_s.value, app.gui.onset_guidance.value) == tiny_variants.onset("sig3") == (0.0, 1.0)  # no onset of its own
        app.gui.variant.value = "fig3"
        assert wait_for(lambda: app.gui.guidance.value == 1.0 and (app.gui.onset_s.value, app.gui.onset_guidance.value) == (0.5, 3.0), timeout=5.0)
        app.gui.variant.value = "sig3"
        assert wait_for(lambda: app.gui.guidance.value == own and app.gui.onset_s.value == 0.0, timeout=5.0)
        app.gui.variant_b.value, app.gui.compare.value = "fig3", True
        assert app.run_prompt("two people shake hands.")
        assert wait_for(lambda: app.mode == "live" and app.session.head > 3, timeout=60.0)
        assert [r.controller.guidance for r in app.session.runs] == [own, 1.0]  # the slider is the first one's
    finally:
        app.close()


def test_live_studio_starts_an_unstable_episode_over_and_says_so(tiny_variants):
    import functools

    from test_session import nan_once_controller

    class Diverging(type(tiny_variants)):  # its live runs' first plan sampled from step 6 on is NaN
        def live_factory(self, variant, seed, start_gap, guard=False, lead_in=None, lead_in_before_act=None):
            return functools.partial(nan_once_controller, super().live_factory(variant, seed, start_gap, guard, lead_in, lead_in_before_act), 6)

    app = create_studio(HandClips(), port=free_port(), verbose=False, variants=Diverging(tiny_variants.folder)).start()
    name_pairs = app.stage.name_pairs

    def slow_name_pairs(names):  # the session's first steps (and the reset) run before the studio is done going live
        time.sleep(1.0)
        name_pairs(names)

    app.stage.name_pairs = slow_name_pairs
    try:
        assert app.run_prompt("two people shake hands.")
        assert wait_for(lambda: "unstable" in app.gui.status.content, timeout=60.0)
        assert "started again" in app.gui.status.content
        s = app.session
        assert wait_for(lambda: not app.playing and app.gui.play.label == "Play", timeout=60.0), (  # the button offers Play
            f"playing {app.playing}, label {app.gui.play.label!r}, player {type(app.player).__name__}, session running {s.running}, "
            f"head {s.head}, cursor {s.cursor}, prompt {s.prompt!r}, status {app.gui.status.content!r}")
        assert app.session.head == 0 and app.frame == 0 and app.session.prompt == "two people shake hands."
        app.toggle_play()  # the model's own plans again
        assert app.gui.status.content == "" and wait_for(lambda: app.session.head > 3 and app.frame > 0, timeout=30.0)
    finally:
        app.close()


def test_a_prompt_run_while_the_model_loads_is_the_one_acted_out_and_the_typed_text_stays(tiny_variants):
    import threading

    loaded, entered, release = threading.Event(), threading.Event(), threading.Event()

    class Slow(type(tiny_variants)):  # its live runs load once the test lets them
        def live_run(self, variant, seed=0, start_gap=None, guard=False, lead_in=None, lead_in_before_act=None):
            loaded.wait(30.0)
            return super().live_run(variant, seed=seed, start_gap=start_gap, guard=guard, lead_in=lead_in, lead_in_before_act=lead_in_before_act)

    app = create_studio(HandClips(), port=free_port(), verbose=False, variants=Slow(tiny_variants.folder)).start()
    go_live = app._go_live

    def slow_go_live(text):  # going live with the first prompt waits for the test too
        if not entered.is_set():
            entered.set()
            release.wait(30.0)
        go_live(text)

    app._go_live = slow_go_live
    try:
        app.gui.prompt.value = "two people shake hands."
        assert app.run_prompt(app.gui.prompt.value) and app.live.loading
        app.gui.prompt.value = "one person waves at the other."  # typed and run while it loads
        assert app.run_prompt(app.gui.prompt.value) and "once loaded" in app.gui.status.content
        loaded.set()
        assert entered.wait(30.0)  # loaded, and going live with the last prompt run
        app.gui.prompt.value = "two people bow."  # run while it goes live: it follows
        assert app.run_prompt(app.gui.prompt.value) and "once loaded" in app.gui.status.content
        app.gui.prompt.value = "two people clap."  # typed, not run
        release.set()
        assert wait_for(lambda: app.session is not None and app.session.prompt == "two people bow." and not app.live.loading, timeout=60.0)
        assert wait_for(lambda: app.session.head > 3, timeout=60.0)
        assert app.gui.prompt.value == "two people clap."  # what the user typed is not overwritten
        assert list(app.gui.recent.options)[1:3] == ["two people bow.", "one person waves at the other."]
        assert app.run_prompt("two people clap.") and wait_for(lambda: app.session.prompt == "two people clap.", timeout=10.0)
    finally:
        loaded.set()
        release.set()
        app.close()


def test_live_studio_says_which_command_makes_a_missing_checkpoint(tmp_path):
    from ui.variants import VariantStore

    app = create_studio(HandClips(), port=free_port(), verbose=False, variants=VariantStore(tmp_path))
    try:
        assert "interagent dit train" in app.gui.status.content
        assert not app.run_prompt("two people hug.") and "interagent dit export" in app.gui.status.content
    finally:
        app.close()


@pytest.mark.browser
@pytest.mark.slow
@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed (apt-get install chromium)")
def test_live_studio_in_chromium(tiny_variants, tmp_path):
    """Typing a prompt and pressing Run simulates; an empty prompt shows the message; pinning and
    switching the variant work, all through the real page."""
    app = create_studio(HandClips(), port=free_port(), verbose=False, variants=tiny_variants, episodes_dir=tmp_path / "eps").start()
    port = app.server.get_port()
    shots = Path(tmp_path)
    try:
        with studio_in_chromium(app, (1000, 640)) as (browser, page):
            page.evaluate(TAG_SCENE_CANVAS)
            page.get_by_role("button", name="Run").wait_for(timeout=15_000)

            page.get_by_role("button", name="Run").click()  # empty prompt
            page.get_by_text("the prompt is empty").wait_for(timeout=10_000)
            assert app.mode == "clip"

            app.set_playing(False)
            before = scene_pixels(page)
            page.locator(PROMPT_INPUT).fill("two people shake hands.")
            page.get_by_role("button", name="Run").click()
            assert wait_for(lambda: app.mode == "live" and app.session is not None and app.session.head > 30, timeout=60.0)
            assert wait_for(lambda: app.frame > 20, timeout=20.0)
            after = scene_pixels(page)
            page.screenshot(path=str(shots / "live.png"))
            assert np.abs(after - before).max(axis=-1).mean() > 0.5, "the picture did not change"

            page.get_by_label("Variant", exact=True).click()
            page.get_by_role("option", name="fig3").click()
            assert wait_for(lambda: app.gui.variant.value == "fig3", timeout=10.0)
            page.get_by_role("button", name="Run").click()
            assert wait_for(lambda: app.session is not None and app.session.runs[0].name == "fig3" and app.session.head > 5, timeout=60.0)

            # A second tab joins and leaves; the session goes on in the first (shared state).
            other = browser.new_page(viewport={"width": 800, "height": 500})
            other.goto(f"http://127.0.0.1:{port}")
            other.get_by_role("button", name="Run").wait_for(timeout=30_000)
            assert wait_for(lambda: len(app.server.get_clients()) == 2, timeout=15.0)
            other.close()
            assert wait_for(lambda: len(app.server.get_clients()) == 1, timeout=15.0)
            shown = app.frame
            assert wait_for(lambda: app.frame > shown, timeout=20.0)

            page.get_by_role("tab", name="Reactive").click()
            page.get_by_label("Pin", exact=True).click()
            page.get_by_role("option", name="agent 0").click()
            page.get_by_role("button", name="Apply pin").click()
            assert wait_for(lambda: app.pinned_agent == 0, timeout=10.0)
            assert wait_for(lambda: app.session.head > 5 and app.frame > 2, timeout=30.0)
            page.screenshot(path=str(shots / "pinned.png"))
    finally:
        app.close()


@pytest.mark.browser
@pytest.mark.slow
@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed (apt-get install chromium)")
def test_messages_in_chromium_clear_on_a_later_run_and_flag_a_prompt_the_encoder_cannot_read(tiny_variants):
    """An error goes once a later Run succeeds; a Chinese prompt runs with the English-only notice, which an English one drops."""
    app = create_studio(HandClips(), port=free_port(), verbose=False, variants=tiny_variants).start()

    def run(prompt: str) -> None:
        page.locator(PROMPT_INPUT).fill(prompt)
        page.get_by_role("button", name="Run").click()

    try:
        with studio_in_chromium(app, (1000, 640)) as (_browser, page):
            page.get_by_role("button", name="Run").wait_for(timeout=15_000)
            run("two people shake hands.")
            assert wait_for(lambda: app.mode == "live" and app.session is not None and app.session.head > 5, timeout=60.0)
            run("")
            page.get_by_text("the prompt is empty").wait_for(timeout=10_000)
            run("两个人握手")  # the loaded session goes on with it
            page.get_by_text("the prompt is empty").wait_for(state="hidden", timeout=10_000)
            page.get_by_text("The text encoder reads English only").wait_for(timeout=10_000)
            assert wait_for(lambda: app.session.prompt == "两个人握手" and app.mode == "live", timeout=10.0)
            shown = app.frame
            assert wait_for(lambda: app.frame > shown, timeout=20.0)  # and it runs
            run("two people hug.")
            page.get_by_text("The text encoder reads English only").wait_for(state="hidden", timeout=10_000)
            assert wait_for(lambda: app.session.prompt == "two people hug.", timeout=10.0)
    finally:
        app.close()


def test_variants_offer_inference_time_sig_ratios(tiny_variants):
    names = tiny_variants.names()
    assert names[:2] == ["sig3", "fig3"] and "sig3@1/4" in names
    quarter = tiny_variants.controller("sig3@1/4")
    half = tiny_variants.controller("sig3")
    assert [s.ratio for s in quarter.model.sig_modules()] == [0.25, 0.25]
    assert [s.ratio for s in half.model.sig_modules()] == [0.5, 0.5]  # the shared weights keep their ratio
    with pytest.raises(FileNotFoundError, match="interagent dit train --variant rs3"):
        tiny_variants.controller("rs3")
    with pytest.raises(ValueError, match="keep ratio"):
        tiny_variants.controller("sig3@2/3")


def test_the_studio_store_warms_a_compiled_controller_up_as_it_loads(tiny_variants, monkeypatch):
    from ui.variants import VariantStore

    warmed, said = [], []
    monkeypatch.setattr("interagent.control.Controller.warm_up", lambda self: warmed.append(self.path))
    compiled = VariantStore(tiny_variants.folder, inference="compiled")
    c = compiled.controller("sig3", progress=lambda f, text: said.append(text))
    assert c.path == "compiled" and warmed == ["compiled"] and any("compiling" in t for t in said)
    assert tiny_variants.controller("sig3").path == "fast" and warmed == ["compiled"]  # the tests' store: eager, nothing to warm
    with pytest.raises(ValueError, match="unknown inference path 'turbo'; paths: reference, fast, compiled"):
        VariantStore(tiny_variants.folder, inference="turbo")


@pytest.mark.slow
def test_record_saves_the_live_episode_and_writes_its_video(tiny_variants, tmp_path):
    import imageio.v3 as iio

    app = create_studio(HandClips(), port=free_port(), verbose=False, variants=tiny_variants, episodes_dir=tmp_path / "eps").start()
    try:
        assert app.record_video() is None and "Nothing to save" in app.gui.status.content
        assert app.run_prompt("two people shake hands.")
        assert wait_for(lambda: app.mode == "live" and app.session.head > 6, timeout=60.0)
        app.set_playing(False)
        out = app.record_video()
        assert out == tmp_path / "videos" / out.name and "rendering" in app.gui.status.content
        assert app.recorder.wait(timeout=120) == 0
        assert wait_for(lambda: "Video written" in app.gui.status.content, timeout=10.0)
        frames = iio.imread(out)
        assert len(frames) == len(Episode.load(tmp_path / "eps" / f"{out.stem}.npz").qpos) and frames.shape[-1] == 3
    finally:
        app.close()


def test_an_episodes_first_prompt_starts_the_pair_where_its_kinds_clips_start(tiny_variants, tmp_path, monkeypatch):
    from interagent.evaluation.closed_loop import data_reference
    from interagent.motion import generator as G
    from interagent.motion.library import MotionLibrary, build_dataset

    monkeypatch.setenv("INTERAGENT_DATA", str(tmp_path / "data"))  # a small library of its own: the suite builds none
    build_dataset(tmp_path / "data" / "motions" / "v3", n_clips=4 * len(G.KINDS), seed=0, workers=1, progress=False)
    gaps = data_reference(MotionLibrary.open_default(), ["approach", "wave"])[1]
    approach, wave = gaps["approach"]["start_m"], gaps["wave"]["start_m"]
    assert approach > wave + 0.1 > 1.1  # the two prompts below move the slider to two different places
    app = create_studio(HandClips(), port=free_port(), verbose=False, variants=tiny_variants, gap_from_prompt=True).start()
    try:
        assert app.gui.gap_from_prompt.value and app.gui.start_gap.value == pytest.approx(1.0)
        assert app.run_prompt("two people walk towards each other.")
        assert app.gui.start_gap.value == pytest.approx(approach, abs=0.01)  # the approach clips' median start
        assert app.live.loading and app.run_prompt("one person waves at the other.")  # run while it loads: this one goes live
        assert app.gui.start_gap.value == pytest.approx(wave, abs=0.01)  # the wave clips' median start
        assert wait_for(lambda: app.session is not None and app.session.head > 3, timeout=60.0)
        qpos0 = app.session.runs[0].controller.episode.qpos[0]
        assert np.linalg.norm(qpos0[0, :2] - qpos0[1, :2]) == pytest.approx(wave, abs=0.05)  # where the slider was when it went live
        assert "Read as wave" in app.gui.status.content
        assert app.run_prompt("two people shake hands.")  # mid-episode: the pair stays where it is
        assert app.gui.start_gap.value == pytest.approx(wave, abs=0.01) and "Read as" not in app.gui.status.content
    finally:
        app.close()
    app = create_studio(HandClips(), port=free_port(), verbose=False, variants=tiny_variants).start()  # the switch off
    try:
        assert not app.gui.gap_from_prompt.value and app.run_prompt("two people walk towards each other.")
        assert wait_for(lambda: app.session is not None and app.session.head > 3, timeout=60.0)
        assert app.gui.start_gap.value == pytest.approx(1.0) and app.session.start_gap == pytest.approx(1.0)
    finally:
        app.close()
