"""Episodes as videos: MuJoCo's own renderer, offscreen and headless, into an MP4.

The OpenGL context comes from EGL (Mesa's software EGL on a machine without a GPU: Debian's
`libegl1 libgl1-mesa-dri`) or OSMesa (`libosmesa6`; `MUJOCO_GL=osmesa` picks it). No window
or display is needed. Frames are streamed to ffmpeg (the `imageio-ffmpeg` wheel carries its
own binary), so a long episode never sits in memory as pictures.

With `edges=True` the kept interaction-graph edges of every frame are drawn between the two
bodies as thin capsules, coloured weak blue to strong red by attention weight, the same
selection the studio shows (`interagent.sig_edges`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from interagent.control import Episode
from interagent.sig_edges import edge_colours, select_attention, top_edges
from interagent.sim import constants as C
from interagent.sim.scene import build_world

CAMERAS = {"side": (90.0, -12.0, 4.2), "front": (0.0, -12.0, 4.2), "top": (90.0, -75.0, 5.0), "close": (60.0, -10.0, 2.6)}
"""Named views as (azimuth deg, elevation deg, distance m); each follows the pair's midpoint."""
BACKENDS = ("egl", "osmesa")


class RenderError(RuntimeError):
    """Offscreen rendering is not available here; the message says what to install."""


@dataclass(frozen=True)
class RenderOptions:
    camera: str = "side"
    width: int = 640
    height: int = 368
    edges: bool = False
    top_k: int = 12
    layer: int = 0
    """SIG layer of the drawn edges: 0 the predicted window, 1 the history."""
    every: int = 1
    """Render every n-th control step (the video then plays at 30 / n frames per second)."""
    captions: bool = True
    """The active prompt and the time in the top-left corner."""

    def __post_init__(self):
        if self.camera not in CAMERAS:
            raise ValueError(f"unknown camera {self.camera!r}; choose one of {', '.join(CAMERAS)}")
        if not (16 <= self.width <= 3840 and 16 <= self.height <= 2160):
            raise ValueError(f"the video size must be 16-3840 x 16-2160 pixels, got {self.width} x {self.height}")
        if self.width % 8 or self.height % 8:
            raise ValueError(f"the video width and height must be multiples of 8 (the encoder's blocks), got {self.width} x {self.height}")
        if not 1 <= self.every <= C.CONTROL_HZ:
            raise ValueError(f"every must be 1-{C.CONTROL_HZ} control steps, got {self.every}")


def gl_context(width: int, height: int):
    """An offscreen OpenGL context of MUJOCO_GL's backend (egl unless it says osmesa), made current."""
    backend = os.environ.get("MUJOCO_GL", "egl").lower()
    backend = backend if backend in BACKENDS else "egl"
    try:
        if backend == "osmesa":
            from mujoco.osmesa import GLContext
        else:
            from mujoco.egl import GLContext
        ctx = GLContext(width, height)
        ctx.make_current()
    except Exception as err:  # a missing library shows up as ImportError, OSError or a GL error
        raise RenderError(f"offscreen rendering with {backend} failed ({type(err).__name__}: {err}); install Debian's "
                          "libegl1 libgl1-mesa-dri (EGL) or libosmesa6 (then set MUJOCO_GL=osmesa)") from err  # fmt: skip
    return ctx, backend


class FrameRenderer:
    """Renders world states to RGB arrays (height, width, 3) uint8."""

    def __init__(self, options: RenderOptions = RenderOptions()):
        self.options = options
        self.world = build_world()
        m = self.world.model
        m.vis.global_.offwidth, m.vis.global_.offheight = options.width, options.height
        self.ctx, self.backend = gl_context(options.width, options.height)
        self.con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        self.scene = mujoco.MjvScene(m, maxgeom=m.ngeom + 8 * options.top_k + 64)
        self.opt, self.cam = mujoco.MjvOption(), mujoco.MjvCamera()
        self.cam.azimuth, self.cam.elevation, self.cam.distance = CAMERAS[options.camera]
        self.viewport = mujoco.MjrRect(0, 0, options.width, options.height)
        self.lookat: np.ndarray | None = None

    def close(self) -> None:
        self.con.free()
        self.ctx.free()

    def body_positions(self) -> np.ndarray:
        """(2, 15, 3) world positions of both agents' bodies in the current state."""
        return np.stack([self.world.data.xpos[a.body_ids] for a in self.world.agents])

    def frame(self, qpos: np.ndarray, attention: np.ndarray | None = None, caption: str = "") -> np.ndarray:
        """One picture of the state `qpos` (2, 35), with the edges of `attention` (as saved per
        step in an episode) when the options ask for them."""
        self.world.set_qpos(qpos)
        mujoco.mj_forward(self.world.model, self.world.data)
        pos = self.body_positions()
        mid = np.array([*pos[:, 0, :2].mean(0), 0.9])
        self.lookat = mid if self.lookat is None else 0.9 * self.lookat + 0.1 * mid  # a steady camera, not a shaking one
        self.cam.lookat[:] = self.lookat
        mujoco.mjv_updateScene(self.world.model, self.world.data, self.opt, None, self.cam, mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        if self.options.edges and attention is not None:
            self._add_edges(pos, select_attention(attention, self.options.layer))
        mujoco.mjr_render(self.viewport, self.scene, self.con)
        if caption:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPLEFT, self.viewport, caption, "", self.con)
        rgb = np.empty((self.options.height, self.options.width, 3), np.uint8)
        mujoco.mjr_readPixels(rgb, None, self.viewport, self.con)
        return np.flipud(rgb)

    def _add_edges(self, pos: np.ndarray, att: np.ndarray) -> None:
        if att is None or not np.any(att > 0):
            return
        segs, weights = top_edges(pos, att, self.options.top_k)
        for (a, b), w, rgb in zip(segs, weights, edge_colours(weights)):
            if self.scene.ngeom >= self.scene.maxgeom:
                break
            g = self.scene.geoms[self.scene.ngeom]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), np.r_[rgb / 255.0, 0.9])
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, 0.004 + 0.012 * float(w), a, b)
            self.scene.ngeom += 1


def captions(ep: Episode) -> list[str]:
    """Per control step: the prompt active then and the simulated time."""
    prompts = sorted(ep.prompts, key=lambda p: p[0])
    out, k, text = [], 0, ""
    for t in range(len(ep.qpos)):
        while k < len(prompts) and prompts[k][0] <= t:
            text = prompts[k][1]
            k += 1
        out.append(f"{t / C.CONTROL_HZ:5.1f} s  {text}".rstrip())
    return out


def render_episode(ep: Episode | str | Path, out: str | Path, options: RenderOptions = RenderOptions(), progress: bool = True) -> dict:
    """Write `ep` (an Episode or an episode file) as an H.264 MP4 at `out`; returns what was
    written: path, frames, fps, seconds of video, backend."""
    import imageio.v2 as imageio
    from tqdm import tqdm

    ep = Episode.load(ep) if isinstance(ep, (str, Path)) else ep
    if not ep.qpos:
        raise ValueError("the episode holds no states to render")
    out = Path(out)
    if out.suffix.lower() != ".mp4":
        raise ValueError(f"the video file must end in .mp4, got {out.name}")
    out.parent.mkdir(parents=True, exist_ok=True)
    steps = range(0, len(ep.qpos), options.every)
    fps = C.CONTROL_HZ / options.every
    texts = captions(ep) if options.captions else [""] * len(ep.qpos)
    renderer = FrameRenderer(options)
    part = out.with_name(out.name + ".part.mp4")  # the finished file appears whole or not at all
    try:
        with imageio.get_writer(part, fps=fps, codec="libx264", quality=7, macro_block_size=8, ffmpeg_log_level="error") as writer:
            for t in tqdm(steps, desc=f"render {out.name}", unit="frame", disable=not progress, leave=False):
                att = ep.attention[t] if options.edges and t < len(ep.attention) else None
                writer.append_data(renderer.frame(np.asarray(ep.qpos[t], np.float64), att, texts[t]))
        part.replace(out)
    finally:
        renderer.close()
        part.unlink(missing_ok=True)
    return {"path": str(out), "frames": len(steps), "fps": fps, "seconds": len(steps) / fps, "backend": renderer.backend,
            "camera": options.camera, "edges": options.edges, "size": [options.width, options.height]}  # fmt: skip
