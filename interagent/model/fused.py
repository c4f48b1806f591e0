"""Inter-DiT for sampling with its linear maps folded together and its streams stacked: the
same function as `InterDiT.forward` to float tolerance, in a fraction of the operations.

On two CPU cores a denoising step of the CPU-sized model is a few million multiply-adds per
agent, so its time goes to the per-operation overhead of some thousand small PyTorch calls.
This wrapper spends it on fewer, larger ones, with no compiler:

- the streams live in one tensor (S, B, 2, m, d), so every per-stream linear map is one
  `baddbmm` over the S streams, and norms and adaLN modulations are one call for all streams;
- linear maps that follow one another are multiplied out once: a stream's fusion input
  projection into the joint query/key/value projection, the fusion output into its
  per-stream projection, a LayerNorm's affine into the key/value projection after it, the
  attention's 1/sqrt(d_h) into its queries, adaLN's "1 + scale" into the modulation's bias,
  and SIG's affine edge keys and values into its query and output projections
  (sig_attention.py's factoring, taken one step further);
- everything that depends only on the timestep, the text and the prompt's clock (the condition
  c, every block's and final layer's modulation, SIG's query condition) is one matrix product
  per denoising step, computed for both agents of a sample once rather than for each; for one
  sample whose clock is a whole control frame (the closed loop's), the modulations come from
  one product per timestep for a chunk of 32 clock frames, kept for the samplings after: the
  product's weights cost more to read than one row's arithmetic.

Use: `diffusion.sample(FusedInterDiT(model), ...)`, as with the model itself. The condition's
cache lives for one sampling: it is cleared by `history_cues`, which the sampler calls once
at its start, and is keyed by the timestep and the batch of texts of that sampling. The
weights are folded at construction and folded again when a parameter of the model changes
(an optimiser step, a load). The block layout of the released code (`sig_layout="block"`) is
not folded: `fused_or_model` gives the model itself there.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from interagent.model.inter_dit import HistoryCues, InterDiT
from interagent.sim import constants as C

CLOCK_CHUNK = 32
"""Clock frames whose condition products `FusedInterDiT` computes in one product."""
MAX_CHUNKS = 48
"""Chunks it keeps, the least recently read dropped first: every (text, timestep) of a sampling
reads one, so a guided onset of 10 DDIM steps reads 20 per sampling (a 1.5 MB product each for
the main model). With fewer kept than a sampling reads, each sampling computed them all again:
the onset's steps took 3.4 times a plain step's time."""


def fused_or_model(model: InterDiT):
    """The fused wrapper of `model`, or the model itself where its layout is not folded."""
    return FusedInterDiT(model) if FusedInterDiT.supports(model.cfg) else model


def _t(w: torch.Tensor) -> torch.Tensor:
    """A folded weight back in float32, laid out (in, out) for `baddbmm` / `addmm`."""
    return w.t().contiguous().float()


class FusedInterDiT:
    @staticmethod
    def supports(cfg) -> bool:
        return cfg.sig_layout == "input" or cfg.extero == "rs"

    def __init__(self, model: InterDiT):
        if not self.supports(model.cfg):
            raise ValueError("the fused Inter-DiT folds the input layout of IG attention only (sig_layout 'input')")
        self.model, self.cfg = model, model.cfg
        self._params = list(model.parameters())  # changed in place (an optimiser step, load_state_dict): folded again
        self._versions = None
        self._t_embed: dict[int, torch.Tensor] = {}
        self._cond: dict = {}
        self._chunks: dict = {}  # (text, timestep, first clock frame) -> the chunk's (c, modulations), least recently read first
        self._last_frame = int(round(self.cfg.clock_s * C.CONTROL_HZ))
        self.fold()

    def __getattr__(self, name):  # sig_modules, explicit_attention, ...: the model's own
        return getattr(self.model, name)

    # ---- folding -----------------------------------------------------------------------
    def _params_version(self) -> tuple:
        return tuple((p.data_ptr(), p._version) for p in self._params)

    @torch.no_grad()
    def fold(self) -> None:
        """Multiply out the model's linear maps (in float64, stored in float32)."""
        m, cfg = self.model, self.cfg
        d, heads = cfg.width, cfg.heads
        scale = (d // heads) ** -0.5
        S = len(m.groups)
        dbl = lambda lin: (lin.weight.double(), lin.bias.double())  # noqa: E731
        self.blocks = []
        for block in m.blocks:
            f = {}
            wq, bq = dbl(block.fuse.q)
            wkv, bkv = dbl(block.fuse.kv)
            w_att = torch.cat([wq * scale, wkv])  # (3d, d): queries already scaled
            b_att = torch.cat([bq * scale, bkv])
            ws, bs = zip(*(dbl(lin) for lin in block.fuse_in))
            f["qkv_w"] = torch.stack([_t(w_att @ w) for w in ws])  # (S, d, 3d)
            f["qkv_b"] = torch.stack([(w_att @ b + b_att).float() for b in bs])[:, None]  # (S, 1, 3d)
            wo, bo = dbl(block.fuse.out)
            ws, bs = zip(*(dbl(lin) for lin in block.fuse_out))
            f["fo_w"] = torch.stack([_t(w @ wo) for w in ws])
            f["fo_b"] = torch.stack([(w @ bo + b).float() for w, b in zip(ws, bs)])[:, None]
            n_hist = len(block.hist_kinds)
            f["cues"] = []
            for cue in block.cues:
                wq, bq = dbl(cue.q)
                wo, bo = dbl(cue.out)
                f["cues"].append((_t(wq * scale), (bq * scale).float(), _t(wo), bo.float()))
            other = block.cues[n_hist:]
            if other:  # the other agent's streams: LayerNorm's affine folded into each cue's key/value projection
                ws, bs = [], []
                for cue, norm in zip(other, block.cue_norm[n_hist:]):
                    w, b = dbl(cue.kv)
                    g, beta = norm.weight.double(), norm.bias.double()
                    ws.append(_t(w * g))
                    bs.append((w @ beta + b).float())
                f["okv_w"], f["okv_b"] = torch.stack(ws), torch.stack(bs)[:, None]
                f["other_eps"] = block.cue_norm[n_hist].eps
            f["co_w"] = torch.stack([_t(lin.weight.double()) for lin in block.ctx_out])
            f["co_b"] = torch.stack([lin.bias.float() for lin in block.ctx_out])[:, None]
            f["f1_w"] = torch.stack([_t(ffn[0].weight.double()) for ffn in block.ffn])
            f["f1_b"] = torch.stack([ffn[0].bias.float() for ffn in block.ffn])[:, None]
            f["f2_w"] = torch.stack([_t(ffn[2].weight.double()) for ffn in block.ffn])
            f["f2_b"] = torch.stack([ffn[2].bias.float() for ffn in block.ffn])[:, None]
            self.blocks.append(f)
        # Every modulation of the blocks and final layers: one (d, total) product of silu(c).
        ws, bs = [], []
        for block in m.blocks:
            w, b = dbl(block.modulation[-1])
            b = b.view(S, 9, d).clone()
            b[:, (1, 4, 7)] += 1.0  # adaLN's x * (1 + scale): the 1 in the bias
            ws.append(w)
            bs.append(b.reshape(-1))
        for final in m.final:
            w, b = dbl(final.modulation[-1])
            b = b.view(2, d).clone()
            b[1] += 1.0
            ws.append(w)
            bs.append(b.reshape(-1))
        self.mod_w, self.mod_b = _t(torch.cat(ws)), torch.cat(bs).float()
        self.final = [(_t(f.linear.weight.double()), f.linear.bias.float()) for f in m.final]
        sig = m.window_extero.sig
        self.sig = None
        if sig is not None:  # SIG over the window's edges, its keys and values folded (sig_attention.py)
            h, dh = sig.heads, sig.dim // sig.heads
            wk, wv = sig._edge_weights()  # (H, dh, 4) each, keys scaled by 1/sqrt(dh)
            wq, bq = dbl(sig.q)
            wq, bq = wq.view(h, dh, d), bq.view(h, dh)
            qk_w = torch.einsum("hed,hef->dhf", wq, wk.double()).reshape(d, h * 4)  # c or a query -> its 4 edge coefficients per head
            qk_b = torch.einsum("he,hef->hf", bq, wk.double()).reshape(h * 4)
            queries = m.window_extero.queries.double()
            wo, bo = dbl(sig.out)
            vo = torch.einsum("hef,dhe->hfd", wv.double(), wo.view(d, h, dh)).reshape(h * 4, d)  # per head: [edge, 1] -> output
            self.sig = {"module": sig, "qk_w": qk_w.float(), "qk_q": (queries @ qk_w + qk_b).float(), "vo_w": vo.float(), "vo_b": bo.float()}
        self._versions = self._params_version()
        self._t_embed.clear()
        self._chunks.clear()

    # ---- sampling ----------------------------------------------------------------------
    def history_cues(self, hist: dict) -> HistoryCues:
        """The model's own history cues (once per sampling), with the prompt's clock in whole
        frames where it is one (`_frames`); a new sampling's condition cache."""
        if self._params_version() != self._versions:
            self.fold()
        self._cond = {}
        cues = self.model.history_cues(hist)
        cues.frames = self._frames(hist)
        return cues

    def _frames(self, hist: dict) -> torch.Tensor | None:
        """The prompt's clock of each history row in whole control frames (clamped at clock_s),
        or None where the model has no clock or a row's clock falls between frames."""
        if self.model.clock_embed is None or "clock" not in hist:
            return None
        frames = hist["clock"].double() * C.CONTROL_HZ
        whole = frames.round()
        if (frames - whole).abs().max() > 1e-3:
            return None
        return whole.long().clamp(0, self._last_frame)

    def _condition(self, t: torch.Tensor, text: torch.Tensor, cues: HistoryCues) -> dict:
        """Everything of one denoising step that the noisy window does not change, per sample."""
        step = int(t[0])
        key = (step, text.shape[0], text.data_ptr())
        got = self._cond.get(key)
        if got is not None:
            return got
        m, S, d = self.model, len(self.model.groups), self.cfg.width
        if step not in self._t_embed:
            self._t_embed[step] = m.t_embed(t[:1])
        text_key = (text.shape[0], text.data_ptr())
        if text_key not in self._cond:
            self._cond[text_key] = m.text_embed(text)
        text_e, t_e = self._cond[text_key], self._t_embed[step]
        role = cues.role  # (B, 2, d) or None: then both agents share one condition (A = 1 below)
        if cues.frames is not None and text.shape[0] <= 2:  # one sample (its guided pair): the products of its clock's chunk
            rows = [self._chunk_row(text[i], text_e[i], step, t_e[0], int(f), None if role is None else role[i]) for i, f in enumerate(cues.frames)]
            c, mods = (torch.stack(x) for x in zip(*rows))  # (B, A, d), (B, A, total)
        else:
            c = text_e + t_e  # (B, d)
            if cues.clock is not None:
                c = c + cues.clock
            c = c[:, None] if role is None else c[:, None] + role  # (B, A, d)
            mods = torch.addmm(self.mod_b, F.silu(c).flatten(0, 1), self.mod_w).view(*c.shape[:2], -1)  # (B, A, total)
        b, agents = c.shape[:2]
        per_block = S * 9 * d
        got = {"blocks": [], "c": c}
        for i in range(len(self.blocks)):
            # (9, S, B, A, 1, d): shift, 1 + scale, gate of fusion, context and feed-forward
            x = mods[..., i * per_block : (i + 1) * per_block].view(b, agents, S, 9, d).permute(3, 2, 0, 1, 4)
            got["blocks"].append(x.contiguous().view(9, S, b, agents, 1, d))
        x = mods[..., len(self.blocks) * per_block :].view(b, agents, S, 2, d).permute(3, 2, 0, 1, 4)
        got["final"] = x.contiguous().view(2, S, b, agents, 1, d)
        if self.sig is not None:  # (B, A, H, Lq, 4)
            q = self.sig["qk_q"][None, None] + (c @ self.sig["qk_w"])[:, :, None]
            got["sig_q"] = q.view(b, agents, -1, self.sig["module"].heads, 4).transpose(2, 3)
        self._cond[key] = got
        return got

    def _chunk_row(self, text: torch.Tensor, text_e: torch.Tensor, step: int, t_e: torch.Tensor, frame: int,
                   role: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
        """(c (A, d), its modulations (A, total)) of one text at one timestep and clock frame,
        for both agents' roles (2, d) where the model has them (A = 2), else shared (A = 1). The
        modulations are one (d, total) product whose weights, several megabytes, cost more to
        read than the arithmetic of one row: so they come in chunks of CLOCK_CHUNK frames of the
        prompt's clock, one product per chunk, kept for the samplings of the frames after."""
        lo = frame - frame % CLOCK_CHUNK
        key = (text.numpy().tobytes(), step, lo, None if role is None else role.numpy().tobytes())
        got = self._chunks.pop(key, None)
        if got is not None:
            self._chunks[key] = got  # read now: the last to go
        else:
            seconds = (torch.arange(lo, lo + CLOCK_CHUNK, dtype=torch.float64) / C.CONTROL_HZ).float()  # as a history's clock holds them
            c = (text_e + t_e + self.model.clock_condition({"clock": seconds}))[:, None]  # (chunk, 1, d)
            if role is not None:
                c = c + role  # (chunk, 2, d)
            got = (c, torch.addmm(self.mod_b, F.silu(c).flatten(0, 1), self.mod_w).view(*c.shape[:2], -1))
            self._chunks[key] = got
            while len(self._chunks) > MAX_CHUNKS:
                self._chunks.pop(next(iter(self._chunks)))
        return got[0][frame - lo], got[1][frame - lo]

    def _window_edges(self, e: torch.Tensor, cond: dict) -> torch.Tensor:
        """The window's exteroception (B, 2, m, E) -> its stream's tokens (B, 2, m, d)."""
        m = self.model
        if self.sig is None:
            return m.window_extero.proj(e)
        sig, b, lq = self.sig["module"], e.shape[0], e.shape[2]
        x1 = F.pad(e.reshape(b, 2, sig.heads, -1, 3), (0, 1), value=1.0)  # (B, 2, H, per, 4): [edge, 1]
        logits = torch.matmul(cond["sig_q"], x1.transpose(-1, -2))  # (B, 2, H, Lq, per)
        if sig.captured is not None:
            sig.captured(logits.view(2 * b, *logits.shape[2:]))
        attn = logits.softmax(-1)
        kept = attn if sig.ratio >= 1 else sig._keep(attn, C.N_BODIES)
        if sig.record:
            flat = kept.view(2 * b, *kept.shape[2:])
            sig.last_attention = flat.permute(0, 2, 1, 3).reshape(2 * b, lq, -1, C.N_BODIES, C.N_BODIES)
        y = torch.matmul(kept, x1).permute(0, 1, 3, 2, 4).reshape(-1, sig.heads * 4)  # (B 2 Lq, H 4)
        return torch.addmm(self.sig["vo_b"], y, self.sig["vo_w"]).view(b, 2, lq, -1)

    @staticmethod
    def _attend(q: torch.Tensor, kv: torch.Tensor, weights: tuple, heads: int) -> torch.Tensor:
        """q (N, Lq, d) + one cue's attention over keys and values kv (2, N, H, L, d_h)."""
        wq, bq, wo, bo = weights
        n, lq, d = q.shape
        qh = torch.addmm(bq, q.view(-1, d), wq).view(n, lq, heads, -1).transpose(1, 2)
        y = torch.matmul(torch.matmul(qh, kv[0].transpose(-1, -2)).softmax(-1), kv[1])
        return torch.addmm(bo, y.transpose(1, 2).reshape(-1, d), wo).view(n, lq, d).add_(q)

    def _block(self, f: dict, h: torch.Tensor, mod: torch.Tensor, hist_kv: list) -> torch.Tensor:
        """h (S, B, 2, m, d) through one block (`MultiStreamBlock.forward`)."""
        S, b, _, m, d = h.shape
        heads = self.cfg.heads
        h_in = h
        # Inter-stream fusion attention: the streams of an agent attend jointly.
        x = torch.addcmul(mod[0], F.layer_norm(h, (d,), eps=1e-6), mod[1])
        qkv = torch.baddbmm(f["qkv_b"], x.view(S, -1, d), f["qkv_w"])  # (S, B 2 m, 3d)
        qkv = qkv.view(S, b, 2, m, 3, heads, -1).permute(4, 1, 2, 5, 0, 3, 6).reshape(3, 2 * b, heads, S * m, -1)
        y = torch.matmul(torch.matmul(qkv[0], qkv[1].transpose(-1, -2)).softmax(-1), qkv[2])  # (2B, H, S m, dh)
        y = y.view(b, 2, heads, S, m, -1).permute(3, 0, 1, 4, 2, 5).reshape(S, -1, d)
        h = torch.addcmul(h, mod[2], torch.baddbmm(f["fo_b"], y, f["fo_w"]).view_as(h))
        # Context-aware conditioning: the streams together as queries, each cue in turn.
        x = torch.addcmul(mod[3], F.layer_norm(h, (d,), eps=1e-6), mod[4])
        q = x.permute(1, 2, 0, 3, 4).reshape(2 * b, S * m, d)
        for k, kv in enumerate(hist_kv):
            q = self._attend(q, kv, f["cues"][k], heads)
        if "okv_w" in f:
            other = F.layer_norm(h_in, (d,), eps=f["other_eps"]).flip(2)  # the other agent's streams
            okv = torch.baddbmm(f["okv_b"], other.reshape(S, -1, d), f["okv_w"])  # (S, B 2 m, 2d)
            okv = okv.view(S, 2 * b, m, 2, heads, -1).permute(0, 3, 1, 4, 2, 5)  # (S, 2, 2B, H, m, dh)
            for s in range(S):
                q = self._attend(q, okv[s], f["cues"][len(hist_kv) + s], heads)
        y = q.view(b, 2, S, m, d).permute(2, 0, 1, 3, 4).reshape(S, -1, d)
        h = torch.addcmul(h, mod[5], torch.baddbmm(f["co_b"], y, f["co_w"]).view_as(h))
        # Per-stream feed-forward.
        x = torch.addcmul(mod[6], F.layer_norm(h, (d,), eps=1e-6), mod[7])
        z = F.gelu(torch.baddbmm(f["f1_b"], x.view(S, -1, d), f["f1_w"]), approximate="tanh")
        return torch.addcmul(h, mod[8], torch.baddbmm(f["f2_b"], z, f["f2_w"]).view_as(h))

    def __call__(self, x_t: dict, t: torch.Tensor, text: torch.Tensor, hist: dict | HistoryCues) -> dict:
        """`InterDiT.forward` for a batch that shares one timestep (the sampler's)."""
        m, cfg = self.model, self.cfg
        cues = hist if isinstance(hist, HistoryCues) else self.history_cues(hist)
        cond = self._condition(t, text, cues)
        tokens = {"p": m.window_proj["p"](x_t["p"]), "a": m.window_proj["a"](x_t["a"]), "e": self._window_edges(x_t["e"], cond)}
        h = torch.stack([sum(tokens[k] for k in g) for g in m.groups])  # (S, B, 2, m, d)
        h = h + m.window_pos[:, None, None]
        for f, mod, kv in zip(self.blocks, cond["blocks"], cues.per_block):
            h = self._block(f, h, mod, kv)
        d = cfg.width
        x = torch.addcmul(cond["final"][0], F.layer_norm(h, (d,), eps=1e-6), cond["final"][1])
        out = {}
        b = t.shape[0]
        for i, g in enumerate(m.groups):
            w, bias = self.final[i]
            y = torch.addmm(bias, x[i].view(-1, d), w).view(b, 2, cfg.horizon, -1)
            for k, part in zip(g, y.split([m.dims[k] for k in g], dim=-1)):
                out[k] = part
        return out
