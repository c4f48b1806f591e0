"""Sparse interaction-graph (SIG) attention: paper Eqs. (logits), (logits mask), (sparse attn).

Queries come from a feature sequence f (B, Lq, d). Keys and values are projected from the 3-D
edge vectors of an FIG sequence, l_e * J * J edges, flattened in (frame, own joint j, other
joint i) order and split evenly, in that order, among the heads: head h attends over edges
[h E/H, (h + 1) E/H) only (with l_e = heads every head sees one frame's graph). Per head:

    A = Gumbel-Softmax(Q K^T / sqrt(d_h))       over the head's edges (noise of scale `noise` while training;
                                                 with ratio 1, dense FIG attention, a plain softmax)
    M = 1 on the top-k entries of each row of A  (k = ratio * edges per head), else 0
    f' = (M o A) V

The kept weights are not renormalised (as in the paper), so the values of dropped edges get
no gradient and do not reach the output. `mode="joint"` keeps or drops all edges of one own
joint j together (within a head), ranked by their summed weight. `last_attention` holds the
masked weights of the last call as (B, Lq, l_e, J, J) for the studio.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn


class SparseIGAttention(nn.Module):
    def __init__(self, dim: int, heads: int = 4, ratio: float = 0.5, mode: str = "edge", tau: float = 1.0, noise: float = 1.0):
        super().__init__()
        if dim % heads:
            raise ValueError(f"SIG width {dim} is not divisible by {heads} heads")
        checked_ratio(ratio)
        if mode not in ("edge", "joint"):
            raise ValueError(f"SIG mode must be 'edge' or 'joint', got {mode!r}")
        self.dim, self.heads, self.ratio, self.mode, self.tau, self.noise = dim, heads, ratio, mode, tau, noise
        self.q = nn.Linear(dim, dim)
        self.k = nn.Linear(3, dim)
        self.v = nn.Linear(3, dim)
        self.out = nn.Linear(dim, dim)
        self.record = False
        self.last_attention: torch.Tensor | None = None
        self.captured = None  # a `Selectivity` gathering the noiseless logits of each call

    def forward(self, f: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
        """f (B, Lq, d) queries, edges (B, l_e, J, J, 3) -> (B, Lq, d)."""
        b, lq, _ = f.shape
        _, le, j, j2, _ = edges.shape
        n_edges = le * j * j2
        if n_edges % self.heads:
            raise ValueError(f"{n_edges} edges cannot be split evenly among {self.heads} heads")
        per = n_edges // self.heads
        dh = self.dim // self.heads
        x = edges.reshape(b, self.heads, per, 3)  # head h's chunk of edges
        q = self.q(f).view(b, lq, self.heads, dh).transpose(1, 2)  # (B, H, Lq, dh)
        # K = x W^K + b^K and V = x W^V + b^V per head. Both are affine in the 3-D edges, so with
        # x~ = [x, 1] and W~ = [W, b]: Q K^T = (Q W~^K) x~^T and (M o A) V = ((M o A) x~) W~^V^T.
        # Exact, never materialises the (B, H, edges, dh) keys and values, and takes three
        # matrix products per call.
        wk, wv = self._edge_weights()
        x1 = torch.cat([x, x.new_ones(b, self.heads, per, 1)], -1)  # (B, H, per, 4)
        logits = (q @ wk) @ x1.transpose(-1, -2)  # (B, H, Lq, per)
        if self.captured is not None:
            self.captured(logits)
        if self.training and self.ratio < 1 and self.noise > 0:  # dense IG attention is a plain softmax
            logits = logits.add_(gumbel_like(logits, self.noise))  # in place: the products' backward needs only their inputs
            if self.tau != 1:
                logits = logits / self.tau
        attn = logits.softmax(-1)
        kept = attn if self.ratio >= 1 else self._keep(attn, j2)
        out = (kept @ x1) @ wv.transpose(-1, -2)  # (B, H, Lq, dh)
        if self.record:
            self.last_attention = kept.detach().permute(0, 2, 1, 3).reshape(b, lq, le, j, j2)
        return self.out(out.transpose(1, 2).reshape(b, lq, self.dim))

    def _edge_weights(self) -> tuple[torch.Tensor, torch.Tensor]:
        """W~^K / sqrt(d_h) and W~^V, (H, d_h, 4) each. Without autograd (sampling) they are
        kept until a parameter changes (in place, or replaced): building them is a tenth of
        the layer's time on the CPU."""
        params = (self.k.weight, self.k.bias, self.v.weight, self.v.bias)
        key = tuple((p, p.data_ptr(), p._version) for p in params)
        cached = getattr(self, "_weights_cache", None)
        if cached is not None and not torch.is_grad_enabled() and all(a[0] is b[0] and a[1:] == b[1:] for a, b in zip(cached[0], key)):
            return cached[1]
        h, dh = self.heads, self.dim // self.heads
        wk = torch.cat([self.k.weight.view(h, dh, 3), self.k.bias.view(h, dh, 1)], -1) / math.sqrt(dh)
        wv = torch.cat([self.v.weight.view(h, dh, 3), self.v.bias.view(h, dh, 1)], -1)
        if not torch.is_grad_enabled():
            self._weights_cache = (key, (wk, wv))
        return wk, wv

    def keep_count(self, per_head: int, group: int = 1) -> int:
        return max(1, int(round(self.ratio * per_head / group)))

    def _keep(self, attn: torch.Tensor, j_other: int) -> torch.Tensor:
        """M o A. Sampling (no autograd, CPU, edge mode) takes numpy's threshold and masks in
        one numpy product, without the 0/1 mask as a tensor: the mask is what SIG adds to FIG's
        step, and numpy's per-call overhead is a fraction of torch's on these small arrays."""
        if torch.compiler.is_compiling():  # traced: torch ops only
            return attn * torch_top_k_mask(attn, self.keep_count(attn.shape[-1])) if self.mode == "edge" else attn * self._mask(attn, j_other)
        if attn.requires_grad or attn.device.type != "cpu" or self.mode != "edge" or attn.dtype != torch.float32:
            return attn * self._mask(attn, j_other)
        a = attn.numpy()  # attn is this call's own softmax: masked in place
        np.multiply(a, a >= kth_largest(a, self.keep_count(a.shape[-1])), out=a)
        return attn

    def _mask(self, attn: torch.Tensor, j_other: int) -> torch.Tensor:
        """Top-k mask per query row (Eq. logits mask), 0/1 in attn's dtype, without gradient
        (multiplying by it is cheaper on the CPU than torch.where)."""
        with torch.no_grad():
            if self.mode == "edge":
                return top_k_mask(attn, self.keep_count(attn.shape[-1]))
            grouped = attn.unflatten(-1, (-1, j_other))  # (B, H, Lq, joints in chunk, J)
            keep = top_k_mask(grouped.sum(-1), self.keep_count(grouped.shape[-2]))
            return keep[..., None].expand_as(grouped).flatten(-2)


def checked_ratio(ratio: float) -> float:
    """A sparsity ratio (the share of edges kept), refused outside (0, 1]."""
    if not 0 < ratio <= 1:
        raise ValueError(f"sparsity ratio must be in (0, 1], got {ratio}")
    return ratio


# Standard Gumbel noise -log(-log(u)) at the 2^16 uniform levels u = (c + 1/2) / 2^16.
_GUMBEL_LEVELS = (-np.log(-np.log((np.arange(2**16) + 0.5) / 2**16))).astype(np.float32)


def gumbel_like(x: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """Gumbel noise of the given scale (1: standard) shaped like x, with u quantised to 16 bits:
    random 16-bit codes from PCG64's raw output (seeded from torch's generator, so torch.manual_seed fixes it too)
    looked up in a table. On the history's millions of logits in training this takes half the
    time of torch.rand and two logarithms. The noise lies in [-2.47, 11.1]; a true Gumbel goes
    beyond 11.1 with probability 1.5e-5."""
    n = x.numel()
    seed = int(torch.randint(0, 2**62, (1,)).item())
    codes = np.random.PCG64(seed).random_raw((n + 3) // 4).view(np.uint16)[:n]
    noise = torch.from_numpy(_GUMBEL_LEVELS[codes]).view(x.shape).to(device=x.device, dtype=x.dtype)
    return noise if scale == 1 else noise.mul_(scale)


def torch_top_k_mask(x: torch.Tensor, k: int) -> torch.Tensor:
    """`top_k_mask` in torch ops alone (on accelerators, and inside torch.compile)."""
    return (x >= x.topk(k, dim=-1, sorted=False).values.amin(-1, keepdim=True)).to(x.dtype)


def top_k_mask(x: torch.Tensor, k: int) -> torch.Tensor:
    """1 on the k largest values of each row of x (..., n), else 0, in x's dtype (ties at the
    threshold, of probability zero with continuous scores, keep all tied). On the CPU the k-th
    largest value comes from numpy's introselect (np.partition), several times faster than
    torch.topk or torch.kthvalue on these small rows."""
    if x.device.type != "cpu" or torch.compiler.is_compiling():
        return torch_top_k_mask(x, k)
    a = x.detach().float().numpy()
    return torch.from_numpy((a >= kth_largest(a, k)).astype(np.float32)).to(x.dtype)


def kth_largest(a: np.ndarray, k: int) -> np.ndarray:
    """The k-th largest value of each row of a (..., n), as (..., 1)."""
    n = a.shape[-1]
    return np.partition(a, n - k, axis=-1)[..., n - k : n - k + 1]


GUMBEL_STD = math.pi / math.sqrt(6)
"""The standard deviation of standard Gumbel noise, the training noise on every logit."""


class Selectivity:
    """How much the IG attention selects (the act-out issue's diagnosis), gathered over every
    call of the IG attention `modules` (SparseIGAttention or GraphAttention) inside `with`:
    per query row, the spread (std) of its noiseless logits against the std of the Gumbel noise
    training adds (`gumbel_std`: 1.28 times the modules' `noise` scale); the share of the edges
    that training's noisy top-k keeps that are in the noiseless top-k (`overlap`; a random choice gives `chance` = ratio); and the share of
    the noiseless softmax's weight on its top-k (`kept_mass`; a uniform softmax gives the
    ratio). `ratio` is the keep share judged (a dense FIG's: what keeping that share would do)."""

    def __init__(self, modules, ratio: float, seed: int = 0):
        self.modules, self.ratio = list(modules), checked_ratio(ratio)
        noises = {m.noise for m in self.modules}
        if len(noises) > 1:
            raise ValueError(f"the IG attention modules train with different noise scales {sorted(noises)}")
        self.noise = noises.pop() if noises else 1.0
        self.gen = torch.Generator().manual_seed(seed)
        self.sums, self.rows = np.zeros(3), 0

    def __enter__(self) -> Selectivity:
        for m in self.modules:
            m.captured = self
        return self

    def __exit__(self, *exc) -> None:
        for m in self.modules:
            m.captured = None

    def __call__(self, logits: torch.Tensor) -> None:
        x = logits.detach().float().flatten(0, -2)  # rows: one query of one head over its edges
        k = max(1, int(round(self.ratio * x.shape[-1])))
        u = torch.rand(x.shape, generator=self.gen).clamp_(1e-6, 1 - 1e-6)
        top = lambda v: torch.zeros_like(v, dtype=torch.bool).scatter_(-1, v.topk(k, -1).indices, True)  # noqa: E731
        clean, noisy = top(x), top(x - self.noise * torch.log(-torch.log(u)))
        per_row = (x.std(-1), (clean & noisy).sum(-1).float() / k, (x.softmax(-1) * clean).sum(-1))
        self.sums += [float(v.sum()) for v in per_row]
        self.rows += x.shape[0]

    def figures(self) -> dict:
        mean = self.sums / max(self.rows, 1)
        return {"logit_spread": round(float(mean[0]), 4), "gumbel_std": round(GUMBEL_STD * self.noise, 4), "overlap": round(float(mean[1]), 4),
                "chance": round(self.ratio, 4), "kept_mass": round(float(mean[2]), 4), "rows": self.rows}  # fmt: skip
