"""Diffusion for Inter-DiT: cosine noise schedule, the clean-sample loss, a DDIM sampler with
classifier-free guidance and an inpainting hook (reactive control).

The model predicts the clean window X (paper: L = E ||X - Phi(X^(t), t, c, S)||, taken here as
the mean squared error of each modality, averaged over the modalities). Windows are dicts of
tensors keyed "p", "e", "a" with shape (B, 2, m, dim), in normalised units.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch


class CosineSchedule:
    """alpha_bar(t) = cos^2(((t / T) + s) / (1 + s) * pi / 2) (Nichol & Dhariwal), t = 0 .. T-1."""

    def __init__(self, timesteps: int = 1000, s: float = 0.008):
        self.timesteps = timesteps
        steps = torch.arange(timesteps + 1, dtype=torch.float64) / timesteps
        f = torch.cos((steps + s) / (1 + s) * torch.pi / 2) ** 2
        alpha_bar = (f / f[0])[1:].clamp(1e-5, 1.0)
        self.alpha_bar = alpha_bar.float()

    def ab(self, t: torch.Tensor) -> torch.Tensor:
        return self.alpha_bar[t]


def _bcast(v: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return v.view(-1, *([1] * (x.dim() - 1)))


def q_sample(sched: CosineSchedule, x0: dict, t: torch.Tensor, noise: dict | None = None) -> dict:
    """Noisy windows x_t = sqrt(ab) x0 + sqrt(1 - ab) eps."""
    ab = sched.ab(t)
    noise = noise or {k: torch.randn_like(v) for k, v in x0.items()}
    return {k: _bcast(ab.sqrt(), v) * v + _bcast((1 - ab).sqrt(), v) * noise[k] for k, v in x0.items()}


def diffusion_loss(model, sched: CosineSchedule, x0: dict, text: torch.Tensor, hist: dict, cfg_dropout: float = 0.1) -> tuple[torch.Tensor, dict]:
    """Clean-sample loss with random timesteps; a `cfg_dropout` share of text embeddings is zeroed."""
    b = text.shape[0]
    t = torch.randint(0, sched.timesteps, (b,))
    keep = (torch.rand(b) >= cfg_dropout).float()[:, None]
    pred = model(q_sample(sched, x0, t), t, text * keep, hist)
    per = {k: (pred[k] - x0[k]).pow(2).mean() for k in x0}
    loss = sum(per.values()) / len(per)
    return loss, {f"loss/{k}": v.item() for k, v in per.items()}


def guidance_rescale(guided: torch.Tensor, cond: torch.Tensor, phi: float) -> torch.Tensor:
    """Guidance rescale (Lin et al. 2024, "Common diffusion noise schedules and sample steps
    are flawed", Eqs. 15-16), on each sample's clean window of one stream: a large guidance
    scale inflates the guided prediction's spread past the data's, which here is an
    over-acting pair. x_rescaled = x_cfg * std(x_cond) / std(x_cfg), and the result is
    phi * x_rescaled + (1 - phi) * x_cfg."""
    dims = tuple(range(1, guided.ndim))
    ratio = cond.std(dim=dims, keepdim=True) / guided.std(dim=dims, keepdim=True).clamp_min(1e-8)
    return phi * guided * ratio + (1 - phi) * guided


def sampling_timesteps(timesteps: int, steps: int, last_level: float = 0.0) -> torch.Tensor:
    """The timesteps of `steps` DDIM steps: evenly spaced from T - 1 down to last_level (T - 1),
    rounded (last level 0: the usual grid ending at t = 0)."""
    return torch.linspace(timesteps - 1, last_level * (timesteps - 1), steps).round().long()


@torch.no_grad()
def sample(model, sched: CosineSchedule, text: torch.Tensor, hist: dict, shapes: dict[str, tuple], steps: int = 5,
           guidance: float = 3.5, inpaint: Callable[[dict], dict] | None = None, generator: torch.Generator | None = None,
           rescale: float = 0.0, guidance_interval: tuple[float, float] = (0.0, 1.0), noise: dict | None = None,
           cache_history: bool = True, last_level: float = 0.0) -> dict:
    """DDIM (eta = 0) from pure noise in `steps` steps.

    Classifier-free guidance: x0 = x0(empty text) + guidance * (x0(text) - x0(empty text));
    guidance 1 is the conditional model alone (one forward pass). `rescale` (phi) blends in the
    guided window rescaled to the conditional one's spread (`guidance_rescale`). `inpaint(x0)
    -> x0` runs on every predicted clean window before the next step (reactive mode overwrites
    the pinned agent's proprioception there). `guidance_interval` (lo, hi) limits guidance to
    the steps whose noise level t / (T - 1) lies in [lo, hi] (Kynkaanniemi et al. 2024,
    "Applying guidance in a limited interval"); the other steps take the conditional model
    alone, in one forward pass of half the batch. `noise` is the starting noise x_T (a dict
    like `shapes`, batch first); without it x_T is drawn from `generator`. With
    `cache_history` the history's keys and values are computed once for all steps (the same
    numbers; False recomputes them in every step, the reference path of `bench control`).
    `last_level` is the noise level t/T the last step predicts from (`sampling_timesteps`)."""
    b = text.shape[0]
    x = noise if noise is not None else {k: torch.randn((b, *s), generator=generator) for k, s in shapes.items()}
    ts = sampling_timesteps(sched.timesteps, steps, last_level)
    if cache_history and hasattr(model, "history_cues"):  # the same history for every step: encode it once
        hist = model.history_cues(hist)
        hist2 = hist.repeat(2)
    else:
        hist2 = {k: torch.cat([v, v]) for k, v in hist.items()}
    text2 = torch.cat([text, torch.zeros_like(text)])  # the guided batch: with the text, then without
    for i, t in enumerate(ts):
        tt = t.repeat(b)
        level = float(t) / max(sched.timesteps - 1, 1)
        if guidance == 1.0 or not guidance_interval[0] <= level <= guidance_interval[1]:
            x0 = model(x, tt, text, hist)
        else:
            both = model({k: torch.cat([v, v]) for k, v in x.items()}, tt.repeat(2), text2, hist2)
            x0 = {k: v[b:] + guidance * (v[:b] - v[b:]) for k, v in both.items()}
            if rescale:
                x0 = {k: guidance_rescale(x0[k], both[k][:b], rescale) for k in x0}
        if inpaint is not None:
            x0 = inpaint(x0)
        if i == len(ts) - 1:
            return x0
        # DDIM (eta 0): x_next = sqrt(ab') x0 + sqrt(1 - ab') eps, eps = (x - sqrt(ab) x0) / sqrt(1 - ab)
        ab, ab_next = float(sched.ab(t)), float(sched.ab(ts[i + 1]))
        keep = math.sqrt((1 - ab_next) / (1 - ab))
        x = {k: torch.add(x[k] * keep, x0[k], alpha=math.sqrt(ab_next) - keep * math.sqrt(ab)) for k in x}
    return x0
