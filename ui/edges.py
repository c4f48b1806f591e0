"""Sparse interaction-graph edges between the two agents, drawn as line segments whose colour
and width follow their attention weight (three width classes: viser gives one thickness per
handle). Handles are created once and updated in place."""

from __future__ import annotations

import numpy as np

WIDTHS = (1.5, 3.0, 5.5)  # screen pixels, for the lower, middle and upper third of the shown weights
# (world-unit widths of a few millimetres shrink below a pixel at studio distances and wash out)
LOW, HIGH = np.array([70, 130, 230], float), np.array([235, 60, 40], float)  # weak blue -> strong red


def select_attention(attention: np.ndarray | None, layer: int = 0, head: int | None = None) -> np.ndarray | None:
    """One frame's kept-edge weights as (2, 15, 15) [agent, own j, other i]: from an episode's
    (layers, 2, heads, 15, 15) pick the layer and the head (None: the mean over heads); a
    (2, 15, 15) array is already that."""
    if attention is None:
        return None
    att = np.asarray(attention, dtype=np.float32)
    if att.ndim == 3:
        return att
    if att.ndim != 5:
        raise ValueError(f"attention must be (2, 15, 15) or (layers, 2, heads, 15, 15), got {att.shape}")
    per_layer = att[min(layer, att.shape[0] - 1)]
    return per_layer.mean(1) if head is None else per_layer[:, min(head, per_layer.shape[1] - 1)]


def top_edges(body_pos: np.ndarray, attention: np.ndarray, top_k: int, agents=(0, 1)) -> tuple[np.ndarray, np.ndarray]:
    """The `top_k` heaviest edges. body_pos (2, 15, 3), attention (2, 15, 15) as [agent, own j, other i].
    Returns segments (n, 2, 3) from own body j to the other's body i, and weights (n,) in (0, 1]."""
    segs, weights = [], []
    for a in agents:
        w = attention[a]
        j, i = np.nonzero(w > 0)
        segs.append(np.stack([body_pos[a, j], body_pos[1 - a, i]], 1))
        weights.append(w[j, i])
    if not segs:
        return np.zeros((0, 2, 3)), np.zeros(0)
    segs, weights = np.concatenate(segs), np.concatenate(weights)
    order = np.argsort(-weights)[: max(int(top_k), 0)]
    return segs[order], weights[order] / weights[order].max() if len(order) else weights[order]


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
        # Spread the shown weights over the colour and width scale (weakest shown -> 0, strongest -> 1).
        span = w.max() - w.min()
        w = (w - w.min()) / span if span > 1e-9 else np.ones_like(w)
        cls = np.minimum((w * 3).astype(int), 2)
        for k, h in enumerate(self.handles):
            sel = cls == k
            if not sel.any():
                h.visible = False
                continue
            colour = (LOW + (HIGH - LOW) * w[sel, None]).astype(np.uint8)
            self.handles[k] = self._add(k, segs[sel].astype(np.float32), np.repeat(colour[:, None], 2, axis=1))
        return len(w)
