"""Which interaction-graph edges to show, and in what colour: the selection the studio draws
live and `interagent render --edges` draws into videos.

An episode keeps, per control step, the kept-edge weights (layers, 2, heads, 15, 15) as
[layer, agent, head, own body j, other body i] (`control.Episode`).
"""

from __future__ import annotations

import numpy as np

LOW, HIGH = np.array([70, 130, 230], float), np.array([235, 60, 40], float)  # weak blue -> strong red
BODY_PARTS = {"torso": (0, 1, 2), "arms": (3, 4, 5, 6, 7, 8), "legs": (9, 10, 11, 12, 13, 14)}
"""The partner's bodies by part (indices into BODY_NAMES: pelvis, torso, head; the arms; the legs)."""
UNIFORM_SHARES = {part: len(bodies) / sum(map(len, BODY_PARTS.values())) for part, bodies in BODY_PARTS.items()}
"""Each part's share of the kept weight if attention did not select (0.2 / 0.4 / 0.4)."""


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


def part_shares(attention, layer: int = 0, head: int | None = None, agents=(0, 1)) -> np.ndarray:
    """Per frame, the share of the kept weight on the partner's torso, arms and legs (the
    studio's plot): `attention` a sequence of frames as `select_attention` takes them ->
    (frames, 3), rows summing to 1 (a frame without attention: zeros)."""
    att = np.stack([select_attention(a, layer, head) for a in attention]).astype(np.float32)
    att = att[:, list(agents)].sum(1)  # (frames, own j, other i)
    per_part = np.stack([att[:, :, list(idx)].sum((1, 2)) for idx in BODY_PARTS.values()], 1)
    return per_part / np.maximum(per_part.sum(1, keepdims=True), 1e-9)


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


def spread(weights: np.ndarray) -> np.ndarray:
    """The shown weights spread over [0, 1] (weakest shown -> 0, strongest -> 1; all equal -> 1)."""
    w = np.asarray(weights, float)
    if not len(w):
        return w
    span = w.max() - w.min()
    return (w - w.min()) / span if span > 1e-9 else np.ones_like(w)


def edge_colours(weights: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 RGB per edge, weak blue to strong red over the spread weights."""
    return (LOW + (HIGH - LOW) * spread(weights)[:, None]).astype(np.uint8)
