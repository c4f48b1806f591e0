"""InterMask++: a VQ tokeniser of each person's motion and a masked generative transformer over
both persons' tokens conditioned on the text (after Javed et al. 2025, "InterMask: 3D human
interaction generation via collaborative masked modelling"), whose decoded motion the shipped
tracker then follows in simulation, as InterGen++'s is (`retrieval.TrackedClipController` with
this module's `TokenGenerator` as its clip source).

Motion: InterGen++'s (`kinematic.MotionCodec`: the pair's frame, 10 Hz, 88 frames, per person
and frame the pelvis position, its 6-D rotation and the 28 joint angles, normalised).

Tokeniser (`MotionVQ`): per person, a 1-D convolutional encoder over time (two stride-2
downsamplings: 88 frames -> 22 tokens), a codebook of `codes` vectors (nearest code,
straight-through gradient, codebook and commitment losses, unused codes restarted from the
batch's encodings), a mirrored decoder. Both persons share it.

Generator (`MaskedTransformer`): the 2 x 22 token sequence of the pair (a person embedding and a
position embedding per token) after one text token (the MiniLM embedding through the text
MLP), a transformer encoder predicting each masked token. Training masks a share cos(pi u / 2),
u ~ U(0, 1), of the tokens (MaskGIT's schedule), the text dropped in 10 % of samples, the
persons swapped in half. Sampling (MaskGIT): all tokens masked; in each of `sample_steps`
steps every masked token is drawn (classifier-free guidance on the logits, a temperature), the
least confident of them are masked again, fewer each step (cosine), until none is.

Deviations from InterMask, stated: a temporal token per 0.4 s of one person rather than its
2-D spatio-temporal tokens; one transformer with joint self-attention over both persons' tokens
rather than its alternating self and cross blocks; no residual quantisation layers; a CPU size.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from interagent import checkpoint
from interagent.baselines import kinematic
from interagent.baselines.kinematic import FEATURES, MotionCodec, normalizer_of, optimizer_step, start_run
from interagent.model.inter_dit import TextEmbedder
from interagent.model.train import lr_at
from interagent.motion.clip import MotionClip

KIND = "intermask"
"""The `kind` in an InterMask++ checkpoint's metadata."""


@dataclass(frozen=True)
class MaskedConfig:
    frames: int = 88
    stride: int = 3
    down: int = 4
    """Motion frames per token (two stride-2 convolutions)."""
    codes: int = 256
    code_dim: int = 64
    vq_width: int = 128
    width: int = 128
    depth: int = 4
    heads: int = 4
    text_dim: int = 384
    text_encoder: str = "minilm"
    cfg_dropout: float = 0.1
    sample_steps: int = 10
    guidance: float = 2.0
    temperature: float = 1.0
    smooth_s: float = 0.2
    """As InterGen++'s (`kinematic.KinematicConfig.smooth_s`): the decoded motion smoothed in time."""

    @property
    def tokens(self) -> int:
        """Tokens per person."""
        return self.frames // self.down


# ---- the tokeniser ----------------------------------------------------------------------------


class MotionVQ(nn.Module):
    """One person's normalised motion (B, frames, 37) <-> tokens (B, frames / 4)."""

    def __init__(self, cfg: MaskedConfig):
        super().__init__()
        w, d = cfg.vq_width, cfg.code_dim
        self.encoder = nn.Sequential(nn.Conv1d(FEATURES, w, 3, padding=1), nn.ReLU(), nn.Conv1d(w, w, 4, 2, 1), nn.ReLU(),
                                     nn.Conv1d(w, w, 4, 2, 1), nn.ReLU(), nn.Conv1d(w, d, 3, padding=1))  # fmt: skip
        self.decoder = nn.Sequential(nn.Conv1d(d, w, 3, padding=1), nn.ReLU(), nn.ConvTranspose1d(w, w, 4, 2, 1), nn.ReLU(),
                                     nn.ConvTranspose1d(w, w, 4, 2, 1), nn.ReLU(), nn.Conv1d(w, FEATURES, 3, padding=1))  # fmt: skip
        self.codebook = nn.Parameter(torch.randn(cfg.codes, d) * 0.1)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """(B, frames, 37) -> continuous latents (B, tokens, d)."""
        return self.encoder(x.transpose(1, 2)).transpose(1, 2)

    def nearest(self, z: torch.Tensor) -> torch.Tensor:
        """Latents (..., d) -> their nearest codes' indices (...)."""
        flat = z.reshape(-1, z.shape[-1])
        dist = flat.pow(2).sum(-1, keepdim=True) - 2 * flat @ self.codebook.T + self.codebook.pow(2).sum(-1)
        return dist.argmin(-1).view(z.shape[:-1])

    def tokens(self, x: torch.Tensor) -> torch.Tensor:
        return self.nearest(self.encode(x))

    def decode(self, idx: torch.Tensor) -> torch.Tensor:
        """Tokens (B, tokens) -> normalised motion (B, frames, 37)."""
        return self.decoder(self.codebook[idx].transpose(1, 2)).transpose(1, 2)

    def loss(self, x: torch.Tensor, beta: float = 0.25) -> tuple[torch.Tensor, dict]:
        """Reconstruction + codebook + commitment (VQ-VAE), straight-through; with the indices."""
        z = self.encode(x)
        idx = self.nearest(z.detach())
        q = self.codebook[idx]
        recon = self.decoder((z + (q - z).detach()).transpose(1, 2)).transpose(1, 2)
        rec = F.mse_loss(recon, x)
        vq = F.mse_loss(q, z.detach()) + beta * F.mse_loss(z, q.detach())
        return rec + vq, {"recon": rec.item(), "vq": vq.item(), "idx": idx, "z": z.detach()}


# ---- the generator ----------------------------------------------------------------------------


class MaskedTransformer(nn.Module):
    """The pair's tokens (B, 2, T) with masks (id `codes`) and a text -> logits (B, 2, T, codes)."""

    def __init__(self, cfg: MaskedConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.width
        self.token = nn.Embedding(cfg.codes + 1, d)  # the last id is the mask
        self.pos = nn.Parameter(torch.randn(cfg.tokens, d) * 0.02)
        self.person = nn.Parameter(torch.randn(2, d) * 0.02)
        self.text = TextEmbedder(cfg.text_dim, d)
        layer = nn.TransformerEncoderLayer(d, cfg.heads, 4 * d, dropout=0.1, activation="gelu", batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(layer, cfg.depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, cfg.codes)

    @property
    def mask_id(self) -> int:
        return self.cfg.codes

    def forward(self, tokens: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        b, _, t = tokens.shape
        h = self.token(tokens) + self.pos[None, None, :t] + self.person[None, :, None]
        seq = torch.cat([self.text(text)[:, None], h.reshape(b, 2 * t, -1)], 1)
        out = self.head(self.norm(self.blocks(seq)[:, 1:]))
        return out.view(b, 2, t, -1)


def mask_share(u: torch.Tensor) -> torch.Tensor:
    """MaskGIT's cosine schedule: the share of tokens masked at progress u in [0, 1]."""
    return torch.cos(u * math.pi / 2)


@torch.no_grad()
def maskgit_sample(model: MaskedTransformer, text: torch.Tensor, steps: int, guidance: float, temperature: float,
                   generator: torch.Generator) -> torch.Tensor:  # fmt: skip
    """Tokens (B, 2, T) for `text` (B, D) by iterative unmasking (see the module's docstring)."""
    b, t, k = text.shape[0], model.cfg.tokens, model.cfg.codes
    n = 2 * t
    tokens = torch.full((b, 2, t), model.mask_id, dtype=torch.long)
    for s in range(steps):
        masked = tokens == model.mask_id
        if guidance == 1.0:
            logits = model(tokens, text)
        else:
            both = model(torch.cat([tokens, tokens]), torch.cat([text, torch.zeros_like(text)]))
            logits = both[b:] + guidance * (both[:b] - both[b:])
        probs = F.softmax(logits / max(temperature, 1e-4), -1).view(-1, k)
        drawn = torch.multinomial(probs, 1, generator=generator).view(b, 2, t)
        conf = probs.gather(-1, drawn.view(-1, 1)).view(b, 2, t)
        conf = torch.where(masked, conf, torch.full_like(conf, math.inf))  # tokens fixed earlier stay
        tokens = torch.where(masked, drawn, tokens)
        left = int(math.floor(n * float(mask_share(torch.tensor((s + 1) / steps)))))
        if left > 0:  # mask the least confident of this step's tokens again
            low = conf.view(b, n).argsort(-1)[:, :left]
            tokens.view(b, n).scatter_(1, low, model.mask_id)
    return tokens


# ---- training ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class MaskedTrainConfig:
    vq_iterations: int = 3000
    iterations: int = 4000
    """Steps of the transformer, after the tokeniser's."""
    batch: int = 32
    lr: float = 2e-4
    warmup: int = 300
    weight_decay: float = 1e-4
    seed: int = 0
    save_every: int = 500


def train(lib, encoder, run_dir: str | Path, model_cfg: MaskedConfig | None = None, cfg: MaskedTrainConfig | None = None,
          hours: float | None = None, log=print) -> Path:  # fmt: skip
    """Train (or resume, from `run_dir`/last.safetensors) the tokeniser, then the transformer, on
    the library's train clips; returns the last checkpoint."""
    from tqdm import tqdm

    cfg = cfg or MaskedTrainConfig()
    run = start_run(lib, encoder, run_dir, KIND, model_cfg or MaskedConfig())
    last, step, state, model_cfg, codec = run.last, run.step, run.state, run.model_cfg, run.codec
    torch.manual_seed(cfg.seed)
    vq, gen = MotionVQ(model_cfg), MaskedTransformer(model_cfg)
    opt_vq = torch.optim.AdamW(vq.parameters(), lr=cfg.lr, weight_decay=0.0)
    opt = torch.optim.AdamW(gen.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    if state is not None:
        vq.load_state_dict(checkpoint.unprefixed("vq.", state))
        gen.load_state_dict(checkpoint.unprefixed(checkpoint.MODEL, state))
        checkpoint.load_optimizer(opt_vq, state, prefix="opt_vq.")
        checkpoint.load_optimizer(opt, state)
    total = cfg.vq_iterations + cfg.iterations
    deadline = time.time() + hours * 3600 if hours else None
    bar = tqdm(total=total, initial=step, desc="intermask train", unit="step")
    usage = torch.zeros(model_cfg.codes)
    tokens_all = None
    while step < total:
        rng = np.random.default_rng([cfg.seed, step])
        idx, x0, swap, text = run.batch(rng, cfg.batch)  # the persons swapped in about half
        if step < cfg.vq_iterations:
            loss, parts = vq.loss(x0.reshape(-1, model_cfg.frames, FEATURES))
            optimizer_step(opt_vq, vq, loss, lr_at(step, replace(cfg, iterations=cfg.vq_iterations)))
            usage.index_add_(0, parts["idx"].flatten(), torch.ones(parts["idx"].numel()))
            if (step + 1) % 100 == 0:  # restart the codes no latent chose lately
                with torch.no_grad():
                    dead = torch.nonzero(usage == 0).flatten()
                    z = parts["z"].reshape(-1, model_cfg.code_dim)
                    if len(dead):
                        vq.codebook[dead] = z[torch.from_numpy(rng.integers(0, len(z), len(dead)))]
                usage.zero_()
            shown = {"recon": f"{parts['recon']:.4f}"}
        else:
            if tokens_all is None:
                with torch.no_grad():
                    tokens_all = vq.eval().tokens(run.x.reshape(-1, model_cfg.frames, FEATURES)).view(len(run.x), 2, -1)
            tok = tokens_all[idx].clone()
            tok[swap] = tok[swap].flip(1)
            g = torch.Generator().manual_seed(int(rng.integers(2**31)))
            keep_text = (torch.rand(cfg.batch, generator=g) >= model_cfg.cfg_dropout).float()[:, None]
            share = mask_share(torch.rand(cfg.batch, generator=g))[:, None, None]
            masked = torch.rand(tok.shape, generator=g) < share
            masked |= ~masked.flatten(1).any(-1)[:, None, None] & (torch.rand(tok.shape, generator=g) < 0.5)  # at least some tokens to learn
            logits = gen(torch.where(masked, torch.full_like(tok, gen.mask_id), tok), text * keep_text)
            loss = F.cross_entropy(logits[masked], tok[masked]) if masked.any() else logits.sum() * 0
            optimizer_step(opt, gen, loss, lr_at(step - cfg.vq_iterations, cfg))
            shown = {"ce": f"{loss.item():.3f}"}
        step += 1
        bar.update(1)
        bar.set_postfix(shown)
        done = step >= total or (deadline is not None and time.time() > deadline)
        if step % cfg.save_every == 0 or done or step == cfg.vq_iterations:
            _save(last, vq, gen, codec.norm, model_cfg, step, cfg, run.info, opt_vq, opt)
        if done:
            break
    bar.close()
    log(f"intermask: step {step} of {total}")
    return last


def _save(path, vq, gen, norm, model_cfg, step, cfg, info, opt_vq=None, opt=None) -> None:
    tensors = {**checkpoint.prefixed(checkpoint.MODEL, gen.state_dict()), **checkpoint.prefixed("vq.", vq.state_dict()),
               f"{checkpoint.NORM}mean": torch.from_numpy(norm.mean), f"{checkpoint.NORM}std": torch.from_numpy(norm.std)}  # fmt: skip
    if opt is not None:
        tensors |= checkpoint.optimizer_tensors(opt) | checkpoint.optimizer_tensors(opt_vq, prefix="opt_vq.")
    checkpoint.save(path, tensors, {"kind": KIND, "model_config": asdict(model_cfg), "step": step, "train_config": asdict(cfg), "data": info})


# ---- generating -------------------------------------------------------------------------------


class TokenGenerator:
    """A trained InterMask++ as the clip source of a `TrackedClipController`: `clip_for(prompt,
    seed)` samples the pair's tokens for the prompt and decodes them (the same seed, the same motion)."""

    name = KIND

    def __init__(self, vq: MotionVQ, gen: MaskedTransformer, norm, encoder, trained_steps: int | None = None):
        self.vq, self.gen, self.encoder, self.step = vq.eval(), gen.eval(), encoder, trained_steps
        self.cfg = gen.cfg
        self.codec = MotionCodec(self.cfg.frames, self.cfg.stride, norm, self.cfg.smooth_s)
        self.guidance = self.cfg.guidance

    @classmethod
    def from_checkpoint(cls, path, encoder=None) -> TokenGenerator:
        from interagent.model.text import make_text_encoder

        tensors, meta = checkpoint.load(path, KIND, hint="interagent baseline train intermask")
        cfg = MaskedConfig(**meta["model_config"])
        vq, gen = MotionVQ(cfg), MaskedTransformer(cfg)
        vq.load_state_dict(checkpoint.unprefixed("vq.", tensors, as_float=True))
        gen.load_state_dict(checkpoint.unprefixed(checkpoint.MODEL, tensors, as_float=True))
        return cls(vq, gen, normalizer_of(tensors), encoder or make_text_encoder(cfg.text_encoder), trained_steps=meta.get("step"))

    @torch.inference_mode()
    def sample(self, texts: list[str], seed: int = 0) -> torch.Tensor:
        """Normalised motions (len(texts), 2, frames, 37)."""
        text = self.encoder.encode(list(texts)).float()
        tokens = maskgit_sample(self.gen, text, self.cfg.sample_steps, self.guidance, self.cfg.temperature, torch.Generator().manual_seed(int(seed)))
        b, _, t = tokens.shape
        return self.vq.decode(tokens.view(b * 2, t)).view(b, 2, self.cfg.frames, FEATURES)

    def clip_for(self, prompt: str, seed: int = 0) -> tuple[MotionClip, dict]:
        """(the generated 30-Hz clip, what to record of it)."""
        x = self.sample([prompt], seed)[0]
        return self.codec.decode(x, texts=[prompt]), {"generated": KIND, "seed": int(seed), "guidance": self.guidance}


def export(run_last: str | Path, out: str | Path, quality: dict | None = None, guidance: float | None = None, smooth_s: float | None = None) -> None:
    """The shipped file: the tokeniser and the transformer (half precision) and the normaliser,
    with the sampling settings it uses by default (else the run's)."""
    kinematic.export(run_last, out, quality, guidance, smooth_s, kind=KIND, models=(checkpoint.MODEL, "vq."))
