"""Inter-DiT: the multi-stream diffusion transformer (paper Method, Figs. overview and block).

Order of this file (after DiT's models.py): embedders, block, final layer, model.

Shapes (B samples, 2 agents, m = horizon, L = history tokens):
    noisy window  x_t["p"] (B, 2, m, 223), x_t["e"] (B, 2, m, E), x_t["a"] (B, 2, m, 28)
    history       hist["p"] (B, 2, L, 223), hist["e"] (B, 2, L, E)
    text          (B, text_dim), timestep t (B,)
    output        the predicted clean window, same keys and shapes as x_t
with E = 226 (RS) or 675 (FIG / SIG: 15 x 15 edges x 3). Both agents run through the same
weights as one batch of 2B; at every block each agent attends to the other's hidden features
from the block's input (unless `mutual` is off: the PDP baseline), so swapping the agents swaps
the outputs.

Streams: 3 = proprio | extero | action, 2 = state (proprio + extero) | action, 1 = everything.
A block = adaLN -> inter-stream fusion attention (per-stream projections into a shared space,
joint self-attention, split, per-stream projections) -> adaLN -> context-aware conditioning
attention (all streams as queries, one dedicated cross-attention layer per cue in turn:
history proprioception, history exteroception, then the other agent's hidden features of each
stream: 2 + streams layers) -> per-stream projections -> adaLN -> per-stream feed-forward.
With FIG / SIG the exteroception edges enter through IG attention (sig_attention.py), dense
for FIG and sparse for SIG, for the noisy window and for the history alike; RS is projected.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from interagent.model.config import InterDiTConfig
from interagent.model.graph_attention import GraphAttention
from interagent.model.sig_attention import SparseIGAttention
from interagent.sim import constants as C

MODALITIES = ("p", "e", "a")
STREAM_GROUPS = {3: (("p",), ("e",), ("a",)), 2: (("p", "e"), ("a",)), 1: (("p", "e", "a"),)}


# ---- embedders ---------------------------------------------------------------------------


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10_000.0) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class TimestepEmbedder(nn.Module):
    """A scalar per sample (the diffusion timestep; the prompt's clock in frames) -> (B, d):
    sinusoidal features, then Linear-SiLU-Linear (DiT)."""

    def __init__(self, width: int):
        super().__init__()
        self.width = width
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.mlp(timestep_embedding(t, self.width))


class TextEmbedder(nn.Module):
    """Text embedding (B, text_dim), unit norm or zero (the dropped text of classifier-free
    guidance) -> (B, d), config.text_embed "mlp": scaled by sqrt(text_dim) to unit-variance
    entries, the scale of the timestep's sinusoidal features it joins, then Linear-SiLU-Linear.
    ("linear", before, is one nn.Linear on the embedding as it comes.)"""

    def __init__(self, text_dim: int, width: int):
        super().__init__()
        self.scale = math.sqrt(text_dim)
        self.mlp = nn.Sequential(nn.Linear(text_dim, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, text: torch.Tensor) -> torch.Tensor:
        return self.mlp(text * self.scale)


class ExteroEmbedder(nn.Module):
    """Exteroception (B, L, E) -> tokens (B, L, d). RS: a linear projection. FIG and SIG: IG
    attention from per-frame queries over the edges, dense for FIG (ratio 1, plain softmax: the
    paper's "non-sparse" row, which matches its FIG result) and sparse for SIG."""

    def __init__(self, cfg: InterDiTConfig, length: int):
        super().__init__()
        d = cfg.width
        graph = cfg.extero in ("fig", "sig") and cfg.sig_layout == "input"
        ratio = cfg.sparsity if cfg.extero == "sig" else 1.0
        self.sig = SparseIGAttention(d, cfg.sig_heads, ratio, cfg.sig_mode, noise=cfg.sig_noise) if graph else None
        self.proj = None if graph else nn.Linear(cfg.extero_dim, d)  # RS, and the window's edges in the block layout
        self.queries = nn.Parameter(torch.randn(length, d) * 0.02) if graph else None

    def forward(self, e: torch.Tensor, cond: torch.Tensor | None = None) -> torch.Tensor:
        if self.sig is None:
            return self.proj(e)
        b, length, _ = e.shape
        q = self.queries[None, :length].expand(b, -1, -1)
        if cond is not None:
            q = q + cond[:, None]
        edges = e.reshape(b, length, C.N_BODIES, C.N_BODIES, 3)
        return self.sig(q, edges)


def modulate(x, shift, scale):
    return x * (1 + scale[:, None]) + shift[:, None]


class Attention(nn.Module):
    """Multi-head attention (scaled dot product) with separate query and key/value sources."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(width, 2 * width)
        self.out = nn.Linear(width, width)
        self.explicit = True
        """Inference on the CPU writes the attention product out rather than calling SDPA."""

    def keys_values(self, ctx: torch.Tensor) -> torch.Tensor:
        """(B, Lk, d) context -> its keys and values, (2, B, heads, Lk, d_head)."""
        return self.kv(ctx).view(ctx.shape[0], ctx.shape[1], 2, self.heads, -1).permute(2, 0, 3, 1, 4)

    def forward(self, x: torch.Tensor, ctx: torch.Tensor | None = None, kv: torch.Tensor | None = None) -> torch.Tensor:
        """Queries from x; keys and values from ctx (x itself when None), or `kv` given."""
        b, lq, d = x.shape
        q = self.q(x).view(b, lq, self.heads, -1).transpose(1, 2)
        k, v = self.keys_values(x if ctx is None else ctx) if kv is None else kv
        if q.requires_grad or q.device.type != "cpu" or not self.explicit:
            y = nn.functional.scaled_dot_product_attention(q, k, v)
        else:  # the same product written out: on the CPU's short sequences SDPA's kernel costs ~10x more
            y = ((q @ k.transpose(-1, -2)) * q.shape[-1] ** -0.5).softmax(-1) @ v
        return self.out(y.transpose(1, 2).reshape(b, lq, d))


# ---- block --------------------------------------------------------------------------------


class MultiStreamBlock(nn.Module):
    """One multi-stream DiT block for one agent (the other agent's features come in as cues)."""

    def __init__(self, cfg: InterDiTConfig, n_streams: int):
        super().__init__()
        d, s = cfg.width, n_streams
        self.n = s
        self.norm = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        # adaLN: per stream, (shift, scale, gate) for fusion, context and feed-forward.
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(d, s * 9 * d))
        self.fuse_in = nn.ModuleList(nn.Linear(d, d) for _ in range(s))
        self.fuse = Attention(d, cfg.heads)
        self.fuse_out = nn.ModuleList(nn.Linear(d, d) for _ in range(s))
        if cfg.sig_layout == "block" and cfg.extero in ("fig", "sig"):
            # history cues: recent proprioception, far proprioception, recent edges, far edges
            ratio = cfg.sparsity if cfg.extero == "sig" else 1.0
            graph = lambda frames: GraphAttention(d, frames, C.N_BODIES, cfg.graph_heads, ratio, cfg.sig_topk, cfg.sig_noise)  # noqa: E731
            self.hist_kinds = ("recent", "far", "recent_edges", "far_edges")
            hist_cues = [Attention(d, cfg.heads), Attention(d, cfg.heads), graph(cfg.history_keep), graph(cfg.history_samples)]
        else:  # history proprioception, history exteroception tokens
            self.hist_kinds = ("tokens_p", "tokens_e")
            hist_cues = [Attention(d, cfg.heads), Attention(d, cfg.heads)]
        other = s if cfg.mutual else 0  # one cue per stream of the other agent
        self.cue_norm = nn.ModuleList(nn.LayerNorm(d) for _ in range(len(hist_cues) + other))
        self.cues = nn.ModuleList([*hist_cues, *(Attention(d, cfg.heads) for _ in range(other))])
        self.ctx_out = nn.ModuleList(nn.Linear(d, d) for _ in range(s))
        hidden = int(d * cfg.mlp_ratio)
        self.ffn = nn.ModuleList(nn.Sequential(nn.Linear(d, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, d)) for _ in range(s))

    def history_keys_values(self, contexts: dict[str, torch.Tensor]) -> list[torch.Tensor]:
        """Keys and values of the history cues, in `hist_kinds` order (2, 2B, heads, L, d_h)
        each: the same for every denoising step of one sampling. `contexts` holds tokens
        (2B, L, d) for attention cues, raw edges (2B, l_e, J, J, 3) for edge cues."""
        out = []
        for k, kind in enumerate(self.hist_kinds):
            cue = self.cues[k]
            out.append(cue.keys_values(contexts[kind] if isinstance(cue, GraphAttention) else self.cue_norm[k](contexts[kind])))
        return out

    def forward(self, h: list[torch.Tensor], c: torch.Tensor, hist_kv: list[torch.Tensor], other: list[torch.Tensor]) -> list[torch.Tensor]:
        """h: per stream (2B, m, d); c (2B, d); hist_kv: `history_keys_values`; other: per stream
        (2B, m, d), or empty for a model whose agents do not attend to each other."""
        mods = self.modulation(c).chunk(self.n * 9, dim=-1)
        mod = [mods[9 * i : 9 * (i + 1)] for i in range(self.n)]  # per stream: 9 x (2B, d)
        m = h[0].shape[1]
        # Inter-stream fusion attention.
        x = torch.cat([self.fuse_in[i](modulate(self.norm(h[i]), mod[i][0], mod[i][1])) for i in range(self.n)], dim=1)
        y = self.fuse(x).split(m, dim=1)
        h = [h[i] + mod[i][2][:, None] * self.fuse_out[i](y[i]) for i in range(self.n)]
        # Context-aware conditioning attention: the streams together as queries, each cue in turn.
        q = torch.cat([modulate(self.norm(h[i]), mod[i][3], mod[i][4]) for i in range(self.n)], dim=1)
        for k, kv in enumerate(hist_kv):
            q = q + self.cues[k](q, kv=kv)
        for k, cue in enumerate(other, start=len(hist_kv)):
            q = q + self.cues[k](q, self.cue_norm[k](cue))
        y = q.split(m, dim=1)
        h = [h[i] + mod[i][5][:, None] * self.ctx_out[i](y[i]) for i in range(self.n)]
        # Per-stream feed-forward.
        return [h[i] + mod[i][8][:, None] * self.ffn[i](modulate(self.norm(h[i]), mod[i][6], mod[i][7])) for i in range(self.n)]


# ---- final layer ---------------------------------------------------------------------------


class FinalLayer(nn.Module):
    def __init__(self, width: int, out_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))
        self.linear = nn.Linear(width, out_dim)

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        shift, scale = self.modulation(c).chunk(2, dim=-1)
        return self.linear(modulate(self.norm(x), shift, scale))


# ---- model --------------------------------------------------------------------------------


class HistoryCues:
    """Per block, the keys and values of the history cues, [[(2, 2B, heads, L, d_h)] x 2], and
    the prompt clock's part of the condition, (B, d) or None (config.clock_s 0), and each agent's
    role embedding, (B, 2, d) or None (config.agent_roles off). `frames` (B,),
    where the fast path sets it, is the prompt's clock in whole control frames (clamped at
    clock_s), by which it looks up the condition's products (model/fused.py)."""

    def __init__(self, per_block: list[list[torch.Tensor]], clock: torch.Tensor | None = None, frames: torch.Tensor | None = None,
                 role: torch.Tensor | None = None):  # fmt: skip
        self.per_block, self.clock, self.frames, self.role = per_block, clock, frames, role

    def repeat(self, n: int) -> HistoryCues:
        """The same cues for n copies of the batch, copy-major (the sampler's guided batch)."""
        cat = lambda x: None if x is None else torch.cat([x] * n)  # noqa: E731
        return HistoryCues([[torch.cat([kv] * n, dim=1) for kv in block] for block in self.per_block], cat(self.clock), cat(self.frames),
                           cat(self.role))  # fmt: skip


ROLE_NORM = 8.0
"""Norm of each role's initial embedding (about a sixth of the condition c's, whose text part
is near 27 in the shipped model). Started at zero, the embedding stayed under 2 % of c through
a thousand fine-tuning steps even at twenty times the learning rate: past a clip's first
frames the history already shows who acts, so the two roles' gradients mostly cancel."""


def initial_roles(d: int) -> torch.Tensor:
    """The two roles' starting embeddings (2, d): one direction, opposite signs, ROLE_NORM long
    (a fixed direction: the same for every run of this width)."""
    u = torch.randn(d, generator=torch.Generator().manual_seed(d))
    u = ROLE_NORM * u / u.norm()
    return torch.stack([u, -u])


class InterDiT(nn.Module):
    def __init__(self, cfg: InterDiTConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.width
        dims = {"p": C.PROPRIO_DIM, "e": cfg.extero_dim, "a": C.ACTION_DIM}
        self.dims = dims
        self.groups = STREAM_GROUPS[cfg.streams]
        self.t_embed = TimestepEmbedder(d)
        self.text_embed = TextEmbedder(cfg.text_dim, d) if cfg.text_embed == "mlp" else nn.Linear(cfg.text_dim, d)
        self.clock_embed = TimestepEmbedder(d) if cfg.clock_s > 0 else None
        # Window embedders: every modality of a stream is projected and summed into its tokens.
        self.window_proj = nn.ModuleDict({k: nn.Linear(dims[k], d) for k in ("p", "a")})
        self.window_extero = ExteroEmbedder(cfg, cfg.horizon)
        self.hist_proj = nn.Linear(dims["p"], d)
        block_graph = cfg.sig_layout == "block" and cfg.extero in ("fig", "sig")
        self.hist_extero = None if block_graph else ExteroEmbedder(cfg, cfg.history_tokens)
        self.window_pos = nn.Parameter(torch.zeros(len(self.groups), cfg.horizon, d))
        self.role_pos = nn.Parameter(initial_roles(d)) if cfg.agent_roles else None  # added to each agent's c
        self.hist_pos = nn.Parameter(torch.zeros(2, cfg.history_tokens, d))
        self.blocks = nn.ModuleList(MultiStreamBlock(cfg, len(self.groups)) for _ in range(cfg.depth))
        self.final = nn.ModuleList(FinalLayer(d, sum(dims[k] for k in g)) for g in self.groups)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """Xavier linears, small positional embeddings, and zero-initialised adaLN outputs and
        output layers: every block starts as the identity, the model predicts zeros (DiT)."""
        for mod in self.modules():
            if isinstance(mod, nn.Linear):
                nn.init.xavier_uniform_(mod.weight)
                nn.init.zeros_(mod.bias)
        nn.init.normal_(self.window_pos, std=0.02)
        nn.init.normal_(self.hist_pos, std=0.02)
        for block in self.blocks:
            nn.init.zeros_(block.modulation[-1].weight)
            nn.init.zeros_(block.modulation[-1].bias)
        for final in self.final:
            for layer in (final.modulation[-1], final.linear):
                nn.init.zeros_(layer.weight)
                nn.init.zeros_(layer.bias)

    @torch.no_grad()
    def text_share(self, texts: torch.Tensor) -> float:
        """How loud the text is in the condition c = t_embed(t) + text_embed(text): for the
        embeddings (K, text_dim) of K different texts, the mean norm of c's text-dependent part
        (each text's embedding less their mean) over the mean norm of c, across 20 timesteps.
        The shipped models of the linear embedder read 0.02: their text barely reaches the blocks."""
        emb = self.text_embed(texts.float())
        t = torch.linspace(0, self.cfg.train_timesteps - 1, 20).round().long()
        c = self.t_embed(t)[:, None] + emb[None]  # (20, K, d)
        return float((emb - emb.mean(0)).norm(dim=-1).mean() / c.norm(dim=-1).mean())

    def explicit_attention(self, on: bool) -> None:
        """Write attention out at inference on the CPU (`Attention.explicit`; on by default)."""
        for mod in self.modules():
            if isinstance(mod, Attention):
                mod.explicit = on

    def sig_modules(self) -> list[SparseIGAttention | GraphAttention]:
        """The IG attention layers the studio draws: (window, history) at the input, or in the
        block layout the last block's (recent edges, far edges)."""
        if self.hist_extero is None:
            return [c for c in self.blocks[-1].cues if isinstance(c, GraphAttention)]
        return [e.sig for e in (self.window_extero, self.hist_extero) if e.sig is not None]

    def history_cues(self, hist: dict) -> HistoryCues:
        """The history's keys and values in every block: they depend on neither the noisy
        window nor the timestep, so a sampler computes them once for all its denoising steps."""
        flat = lambda x: x.reshape(-1, *x.shape[2:])  # noqa: E731  (B, 2, L, ·) -> (2B, L, ·)
        hist_p = self.hist_proj(flat(hist["p"])) + self.hist_pos[0]
        if self.hist_extero is None:  # block layout: the blocks attend to the edges themselves
            far = self.cfg.history_samples  # history tokens: the far frames first, then the recent ones
            edges = flat(hist["e"]).reshape(hist_p.shape[0], hist_p.shape[1], C.N_BODIES, C.N_BODIES, 3)
            ctx = {"recent": hist_p[:, far:], "far": hist_p[:, :far], "recent_edges": edges[:, far:], "far_edges": edges[:, :far]}
        else:
            ctx = {"tokens_p": hist_p, "tokens_e": self.hist_extero(flat(hist["e"])) + self.hist_pos[1]}
        return HistoryCues([block.history_keys_values(ctx) for block in self.blocks], self.clock_condition(hist), role=self.role_condition(hist))

    def role_condition(self, hist: dict) -> torch.Tensor | None:
        """Each agent's role embedding (B, 2, d), added to its condition c: role 0 for the slot
        `hist["actor"]` (B,) names (default 0: agent 0 acts), role 1 for the other."""
        if self.role_pos is None:
            return None
        b = hist["p"].shape[0]
        actor = hist.get("actor")
        actor = torch.zeros(b, dtype=torch.long) if actor is None else torch.as_tensor(actor).long().view(b)
        return self.role_pos[(torch.arange(2)[None] != actor[:, None]).long()]  # role 0 for the actor

    def clock_condition(self, hist: dict) -> torch.Tensor | None:
        """The prompt clock's part of c: `hist["clock"]` (B,), the seconds since the prompt
        began, clamped at cfg.clock_s and embedded in frames like a timestep. A model with a
        clock refuses a history without one."""
        if self.clock_embed is None:
            return None
        if "clock" not in hist:
            raise ValueError("this Inter-DiT reads the prompt's clock: the history needs a 'clock' entry (seconds, (B,))")
        seconds = hist["clock"].float().clamp(0.0, self.cfg.clock_s)
        return self.clock_embed(seconds * C.CONTROL_HZ)

    def forward(self, x_t: dict, t: torch.Tensor, text: torch.Tensor, hist: dict | HistoryCues) -> dict:
        """`hist` is the history dict, or its `history_cues`."""
        b = t.shape[0]
        flat = lambda x: x.reshape(2 * b, *x.shape[2:])  # noqa: E731  (B, 2, ...) -> (2B, ...)
        cues = hist if isinstance(hist, HistoryCues) else self.history_cues(hist)
        c = self.t_embed(t) + self.text_embed(text)  # (B, d)
        if cues.clock is not None:
            c = c + cues.clock
        c = c.repeat_interleave(2, dim=0)  # (2B, d), agent-major inside each sample
        if cues.role is not None:
            c = c + cues.role.reshape(2 * b, -1)
        tokens = {"p": self.window_proj["p"](flat(x_t["p"])), "a": self.window_proj["a"](flat(x_t["a"])),
                  "e": self.window_extero(flat(x_t["e"]), c)}  # fmt: skip
        h = [sum(tokens[k] for k in g) + self.window_pos[i] for i, g in enumerate(self.groups)]
        for block, kv in zip(self.blocks, cues.per_block):
            other = [x.view(b, 2, *x.shape[1:]).flip(1).reshape(x.shape) for x in h] if self.cfg.mutual else []
            h = block(h, c, kv, other)
        out = {}
        for i, g in enumerate(self.groups):
            y = self.final[i](h[i], c).view(b, 2, self.cfg.horizon, -1)
            for k, part in zip(g, y.split([self.dims[k] for k in g], dim=-1)):
                out[k] = part
        return out
