"""Sparse interaction-graph edges between the two agents, drawn as line segments whose colour
and width follow their attention weight (three width classes: viser gives one thickness per
handle). Handles are created once and updated in place."""

from __future__ import annotations

import numpy as np

from interagent.sig_edges import edge_colours, spread, top_edges

WIDTHS = (1.5, 3.0, 5.5)  # screen pixels, for the lower, middle and upper third of the shown weights
# (world-unit widths of a few millimetres shrink below a pixel at studio distances and wash out)


class EdgeDraw:
    """One line-segment node per width class. A class is re-added with its points and colours
    together on every update: in-place colour updates of line segments did not reach the
    page in the studio scene (the lines stayed white), fresh nodes do."""

    def __init__(self, scene, name: str = "/sig_edges"):
        self.scene, self.name = scene, name
        empty = np.zeros((1, 2, 3), np.float32)
        self.handles = [self._add(k, empty, np.zeros((1, 2, 3), np.uint8), visible=False) for k in range(len(WIDTHS))]

    def _add(self, k: int, points: np.ndarray, colors: np.ndarray, visible: bool = True):
        return self.scene.add_line_segments(f"{self.name}/w{k}", points, colors, thickness=WIDTHS[k], thickness_units="screen", visible=visible)

    def update(self, body_pos: np.ndarray, attention: np.ndarray | None, top_k: int = 40, agents=(0, 1), visible: bool = True) -> int:
        """Redraw; returns how many edges are shown."""
        if attention is None or not visible or not np.any(attention > 0):
            for h in self.handles:
                h.visible = False
            return 0
        segs, w = top_edges(body_pos, attention, top_k, agents)
        colours = edge_colours(w)
        cls = np.minimum((spread(w) * 3).astype(int), 2)  # the spread weights' thirds: thin, middle, thick
        for k, h in enumerate(self.handles):
            sel = cls == k
            if not sel.any():
                h.visible = False
                continue
            self.handles[k] = self._add(k, segs[sel].astype(np.float32), np.repeat(colours[sel][:, None], 2, axis=1))
        return len(w)
