"""What the studio draws in the 3D scene: the floor, the pair (MuJoCo geoms), the second pair
beside it when two variants run side by side, the kept SIG edges of each, and name labels."""

from __future__ import annotations

import mujoco
import numpy as np
import viser

from interagent.sig_edges import select_attention
from interagent.sim.scene import World, build_world
from ui.edges import EdgeDraw
from ui.scene_draw import DrawMode, SceneDraw

PAIR_OFFSET = np.array([3.6, 0.0, 0.0])
"""Where the second pair (variant B) stands, relative to the first: beside it on screen."""
PINNED_RGB = np.array([150, 150, 150], np.uint8)
"""The pinned (replayed) agent is drawn grey."""


def pose(world: World, qpos: np.ndarray) -> np.ndarray:
    """Set the world to qpos (2, 35); the bodies' positions (2, 15, 3)."""
    world.set_qpos(qpos)
    mujoco.mj_kinematics(world.model, world.data)
    return np.stack([world.data.xpos[a.body_ids] for a in world.agents])


class Stage:
    """The scene handles, created once and posed in place."""

    def __init__(self, server: viser.ViserServer, world: World, draw_mode: DrawMode):
        scene = server.scene
        self.world, self.world_b = world, build_world()  # world_b poses the second pair for drawing
        scene.set_up_direction("+z")
        scene.configure_environment_map("warehouse", environment_intensity=0.45)
        scene.add_grid(
            "/floor", width=16.0, height=16.0, plane="xy", cell_size=0.5, section_size=1.0,
            plane_color=(236, 236, 230), plane_opacity=1.0, shadow_opacity=0.25,
            cell_color=(205, 205, 200), section_color=(160, 160, 155), position=(0, 0, -0.001),
        )  # fmt: skip
        agent_geoms = np.concatenate([a.geom_ids for a in world.agents])
        self.draw = SceneDraw(scene, world.model, world.data, geom_ids=agent_geoms, mode=draw_mode)
        self.edges = EdgeDraw(scene)
        self.colors0 = self.draw.colors.copy()
        self.pair_b = scene.add_frame("/pair_b", position=PAIR_OFFSET, show_axes=False, visible=False)
        self.labels = [scene.add_label(f"{root}/label", "", position=(0.0, 0.0, 2.1), visible=False) for root in ("/pair_a", "/pair_b")]
        self.draw_b = SceneDraw(scene, self.world_b.model, self.world_b.data, geom_ids=agent_geoms, mode=draw_mode, root="/pair_b/mujoco")
        self.edges_b = EdgeDraw(scene, name="/pair_b/sig_edges")
        self.agent_rows = [np.isin(self.draw.geom_ids, a.geom_ids) for a in world.agents]
        self.edges_drawn = 0

    def show(self, pairs: list[tuple[np.ndarray, np.ndarray | None]], grey_agent: int | None, choice: dict, top_k: int, visible: bool) -> None:
        """Pose every pair at (qpos (2, 35), attention or None) and draw its kept edges (`choice`
        as gui.edge_choice gives it); `grey_agent` is drawn grey. Call inside server.atomic()."""
        colors = self.colors0.copy()
        if grey_agent is not None:
            colors[self.agent_rows[grey_agent]] = PINNED_RGB
        for k, (draw, edges, world) in enumerate(((self.draw, self.edges, self.world), (self.draw_b, self.edges_b, self.world_b))):
            if k >= len(pairs):
                break
            qpos, att = pairs[k]
            bodies = pose(world, qpos)
            draw.set_colors(colors)
            draw.update(world.data)
            drawn = edges.update(bodies, select_attention(att, choice["layer"], choice["head"]), top_k=top_k, agents=choice["agents"], visible=visible)
            if k == 0:
                self.edges_drawn = drawn
        self.pair_b.visible = len(pairs) > 1

    def name_pairs(self, names: list[str]) -> None:
        """Label the pairs "A: <variant>", "B: <variant>" when there are two; hide the labels otherwise."""
        for k, label in enumerate(self.labels):
            label.visible = len(names) > 1 and k < len(names)
            if label.visible:
                label.text = f"{'AB'[k]}: {names[k]}"

    def hide_labels(self) -> None:
        for label in self.labels:
            label.visible = False
