"""Sparse attention over embedded interaction-graph edges inside every Inter-DiT block: the
layout of the authors' released code (config `sig_layout="block"`), after the paper's Eqs.
(logits), (logits mask) and (sparse attn).

Queries come from a block's stream features f (B, Lq, d), so what an agent attends to changes
with what it is doing (the paper's Eq. (logits) takes Q from the feature sequence). Keys and
values come from the history's FIG edges: each 3-D edge is embedded by a small MLP (3 -> 36 ->
36, Mish) plus a learned embedding of its slot (frame, own joint j, other joint i). The
l_e * J * J edges are split evenly, in that order, among the heads (30: each owns a share of
the frames' edges), and each head keeps `ratio` of its share per query:

    A = softmax(Q K^T / sqrt(d_h) + G)      G: Gumbel noise, in training only
    M = 1 on the top-k entries of each row of A
    masked:            f' = (M o A) V                          (the paper's Eq. (sparse attn))
    straight-through:  f' = (A_kept) V in the forward pass, A_kept the softmax over the kept
                       logits alone (renormalised); the gradient flows through the full A,
                       so dropped edges learn too (the released code)

`last_attention` holds the kept weights of the last call as (B, Lq, l_e, J, J) for the studio.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from interagent.model.sig_attention import checked_ratio, gumbel_like, torch_top_k_mask

EDGE_DIM = 36


class EdgeEmbedding(nn.Module):
    """Edges (B, slots, 3) -> (B, slots, 36): an MLP of each edge plus its slot's embedding."""

    def __init__(self, slots: int, dim: int = EDGE_DIM):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(3, dim), nn.Mish(), nn.Linear(dim, dim))
        self.slot = nn.Parameter(torch.randn(slots, dim) * 0.02)

    def forward(self, edges: torch.Tensor) -> torch.Tensor:
        return self.mlp(edges) + self.slot


class GraphAttention(nn.Module):
    def __init__(self, width: int, frames: int, joints: int = 15, heads: int = 30, ratio: float = 0.5, topk: str = "straight_through", noise: float = 1.0):
        super().__init__()
        slots = frames * joints * joints
        if slots % heads:
            raise ValueError(f"{slots} edges cannot be split evenly among {heads} heads")
        checked_ratio(ratio)
        if topk not in ("straight_through", "masked"):
            raise ValueError(f"top-k must be 'straight_through' or 'masked', got {topk!r}")
        self.frames, self.joints, self.heads, self.ratio, self.topk, self.noise = frames, joints, heads, ratio, topk, noise
        self.per = slots // heads
        self.keep = max(1, int(round(ratio * self.per)))
        self.embed = EdgeEmbedding(slots)
        self.q = nn.Linear(width, heads * EDGE_DIM)
        self.kv = nn.Parameter(torch.randn(2, heads, EDGE_DIM, EDGE_DIM) / math.sqrt(EDGE_DIM))  # per head: its edges' K and V maps
        self.out = nn.Linear(heads * EDGE_DIM, width)
        self.record = False
        self.last_attention: torch.Tensor | None = None
        self.captured = None  # a sig_attention.Selectivity gathering the noiseless logits of each call

    def keys_values(self, edges: torch.Tensor) -> torch.Tensor:
        """FIG edges (B, l_e, J, J, 3) -> per head the keys and values of its edges,
        (2, B, H, per, 36); the same for every denoising step of a sampling."""
        b = edges.shape[0]
        x = self.embed(edges.reshape(b, -1, 3)).view(b, self.heads, self.per, EDGE_DIM)
        return torch.einsum("bhpc,khcd->kbhpd", x, self.kv)

    def forward(self, f: torch.Tensor, kv: torch.Tensor) -> torch.Tensor:
        """f (B, Lq, d) queries, kv from `keys_values` -> (B, Lq, d)."""
        b, lq, _ = f.shape
        k, v = kv
        q = self.q(f).view(b, lq, self.heads, EDGE_DIM).transpose(1, 2)  # (B, H, Lq, 36)
        logits = q @ k.transpose(-1, -2) / math.sqrt(EDGE_DIM)  # (B, H, Lq, per)
        if self.captured is not None:
            self.captured(logits)
        if self.training and self.ratio < 1 and self.noise > 0:
            logits = logits + gumbel_like(logits, self.noise)
        soft = logits.softmax(-1)
        if self.ratio >= 1:
            weights = kept = soft
        else:
            with torch.no_grad():
                mask = torch_top_k_mask(logits, self.keep).bool()
            if self.topk == "masked":
                weights = kept = soft * mask
            else:
                kept = logits.masked_fill(~mask, float("-inf")).softmax(-1)
                weights = soft + (kept - soft).detach() if soft.requires_grad else kept
        if self.record:
            self.last_attention = kept.detach().permute(0, 2, 1, 3).reshape(b, lq, self.frames, self.joints, self.joints)
        out = weights @ v  # (B, H, Lq, 36)
        return self.out(out.transpose(1, 2).reshape(b, lq, -1))
