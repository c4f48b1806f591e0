"""InterGen++: a kinematic two-person text-to-motion diffusion model after InterGen (Liang et
al. 2024, "InterGen: Diffusion-based multi-human motion generation under complex
interactions"), whose generated motion the shipped tracker then follows in simulation
(`retrieval.TrackedClipController` with this module's `ClipGenerator` as its clip source).

Motion (`MotionCodec`): a clip turned and shifted so that its first frame's pelvis midpoint
lies at the origin and agent 0 faces agent 1 along +x, taken at 10 Hz for `frames` frames
(88: 8.7 s; past the clip's end its last frame holds, as the rollouts' reference does); per
agent and frame 37 numbers: the pelvis position, its rotation (6-D, Zhou et al. 2019) and the
28 joint angles, normalised with the train clips' statistics.

Denoiser (`InterGenDenoiser`): two cooperative denoisers with shared weights, one per agent
(InterGen); in every block an agent's frames attend to each other, then to the other agent's
frames (mutual attention), then a feed-forward, each residual and modulated by the timestep and
the text (adaLN-zero, DiT); x0-prediction on the cosine schedule, classifier-free guidance
(text dropped in 10 % of training samples), DDIM sampling through `diffusion.sample`.

Deviations from InterGen, stated: joint angles and a pelvis pose instead of joint positions and
velocities; none of its geometric losses (bone length, foot contact, distance map, relative
orientation), which the tracker's physics stands in for; a CPU size (3 blocks of width 96, 10 Hz);
the agents are swapped in half of the training samples (InterGen's augmentation).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from interagent import checkpoint, paths
from interagent.diffusion import CosineSchedule, q_sample, sample
from interagent.features import Normalizer
from interagent.model.inter_dit import TextEmbedder, TimestepEmbedder, modulate
from interagent.model.train import lr_at
from interagent.motion.clip import MotionClip
from interagent.rotations import matrix_to_6d, matrix_to_quat, quat_to_matrix, sixd_to_matrix
from interagent.sim import constants as C

KIND = "intergen"
"""The `kind` in an InterGen++ checkpoint's metadata."""
FEATURES = 3 + 6 + C.N_DOF
"""Per agent and frame: pelvis position, pelvis rotation (6-D), joint angles."""


@dataclass(frozen=True)
class KinematicConfig:
    frames: int = 88
    """Model frames per motion: 8.7 s at 10 Hz, longer than every library clip (at most 8.1 s)."""
    stride: int = 3
    """Frames of the 30-Hz clips per model frame (10 Hz: a step costs a fifth of 15 Hz's at
    128 frames on two cores; the decoded clip is linear in time between model frames)."""
    depth: int = 3
    width: int = 96
    heads: int = 4
    mlp_ratio: float = 2.0
    text_dim: int = 384
    text_encoder: str = "minilm"
    cfg_dropout: float = 0.1
    train_timesteps: int = 1000
    sample_steps: int = 25
    guidance: float = 2.5
    smooth_s: float = 0.0
    """Std (seconds) of a Gaussian smoothing in time of the decoded motion before the tracker
    follows it (0: none, the files before this setting): the generated frames jitter where
    the library's clips do not, and the tracker loses its balance on the jitter."""


# ---- motion <-> features ---------------------------------------------------------------------


def canonical(clip: MotionClip) -> MotionClip:
    """`clip` turned about the vertical and shifted: its first frame's pelvis midpoint at the
    origin, agent 0 -> agent 1 along +x (the frame the model learns and generates in)."""
    from interagent.baselines.retrieval import anchored

    gap = float(np.linalg.norm(clip.root_pos[0, 1, :2] - clip.root_pos[0, 0, :2]))
    return anchored(clip, np.array([[-gap / 2, 0.0], [gap / 2, 0.0]]))


class MotionCodec:
    """Clips <-> the model's normalised features (B, 2, frames, 37)."""

    def __init__(self, frames: int, stride: int, norm: Normalizer | None = None, smooth_s: float = 0.0):
        self.frames, self.stride, self.norm, self.smooth_s = frames, stride, norm, smooth_s

    def raw(self, clip: MotionClip) -> np.ndarray:
        """(2, frames, 37) unnormalised features of a clip, canonicalised, every `stride`-th frame."""
        c = canonical(clip)
        idx = np.minimum(np.arange(self.frames) * self.stride, c.num_frames - 1)
        rot = matrix_to_6d(quat_to_matrix(torch.from_numpy(c.root_quat[idx]).double())).numpy()
        f = np.concatenate([c.root_pos[idx], rot, c.dof[idx]], -1)  # (frames, 2, 37)
        return f.transpose(1, 0, 2).astype(np.float32)

    def fit(self, clips: list[MotionClip]) -> np.ndarray:
        """The features of `clips` (N, 2, frames, 37), with the normaliser fitted on them."""
        raw = np.stack([self.raw(c) for c in clips])
        self.norm = Normalizer.fit(raw.reshape(-1, FEATURES))
        return raw

    def encode(self, raw: np.ndarray) -> torch.Tensor:
        return self.norm.normalize(torch.from_numpy(raw).float())

    def decode(self, x: torch.Tensor, clip_id: str = "generated", kind: str = "generated", texts: list[str] | None = None) -> MotionClip:
        """Normalised features (2, frames, 37) -> a 30-Hz clip (linear in time between the model's
        frames, then smoothed by a Gaussian of std `smooth_s` seconds; rotations through their
        6-D form, made orthonormal)."""
        f = self.norm.denormalize(x.float()).double().numpy().transpose(1, 0, 2)  # (frames, 2, 37)
        t = np.arange((self.frames - 1) * self.stride + 1) / self.stride
        lo = np.minimum(np.floor(t).astype(int), self.frames - 1)
        hi = np.minimum(lo + 1, self.frames - 1)
        w = (t - lo)[:, None, None]
        f = smoothed_in_time((1 - w) * f[lo] + w * f[hi], self.smooth_s * C.CONTROL_HZ)
        quat = matrix_to_quat(sixd_to_matrix(torch.from_numpy(f[..., 3:9]))).numpy()
        return MotionClip(clip_id, kind, list(texts or []), f[..., :3].copy(), quat, f[..., 9:].copy(), float(C.CONTROL_HZ), {})


def smoothed_in_time(f: np.ndarray, sigma: float) -> np.ndarray:
    """`f` (T, ...) convolved along time with a Gaussian of std `sigma` frames (the ends
    repeated, so a held last frame stays where it is); `sigma` 0 returns `f`."""
    if sigma <= 0:
        return f
    r = int(np.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(f[:1], r, 0), f, np.repeat(f[-1:], r, 0)])
    return sum(w * pad[i : i + len(f)] for i, w in enumerate(k))


# ---- the denoiser -----------------------------------------------------------------------------


class MutualBlock(nn.Module):
    """Self-attention over an agent's frames, attention to the other agent's frames, feed-forward;
    each adaLN-zero modulated by the condition."""

    def __init__(self, width: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.norms = nn.ModuleList(nn.LayerNorm(width, elementwise_affine=False, eps=1e-6) for _ in range(4))
        self.own = nn.MultiheadAttention(width, heads, batch_first=True)
        self.mutual = nn.MultiheadAttention(width, heads, batch_first=True)
        hidden = int(width * mlp_ratio)
        self.ffn = nn.Sequential(nn.Linear(width, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, width))
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 9 * width))

    def forward(self, h: torch.Tensor, other: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        s1, g1, b1, s2, g2, b2, s3, g3, b3 = self.modulation(c).chunk(9, dim=-1)
        x = modulate(self.norms[0](h), s1, g1)
        h = h + b1[:, None] * self.own(x, x, x, need_weights=False)[0]
        kv = self.norms[3](other)
        h = h + b2[:, None] * self.mutual(modulate(self.norms[1](h), s2, g2), kv, kv, need_weights=False)[0]
        return h + b3[:, None] * self.ffn(modulate(self.norms[2](h), s3, g3))


class InterGenDenoiser(nn.Module):
    """x_t {"m": (B, 2, frames, 37)}, timestep (B,), text (B, text_dim) -> the clean motion, the
    same shape. Both agents run through the same weights as a batch of 2B; each attends to the
    other's hidden features of the block's input, so swapping the agents swaps the outputs.
    `hist` is unused (the signature of `diffusion.sample`'s models)."""

    def __init__(self, cfg: KinematicConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.width
        self.t_embed = TimestepEmbedder(d)
        self.text_embed = TextEmbedder(cfg.text_dim, d)
        self.inp = nn.Linear(FEATURES, d)
        self.pos = nn.Parameter(torch.randn(cfg.frames, d) * 0.02)
        self.blocks = nn.ModuleList(MutualBlock(d, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.depth))
        self.final_norm = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.final_mod = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))
        self.out = nn.Linear(d, FEATURES)
        for layer in [b.modulation[-1] for b in self.blocks] + [self.final_mod[-1], self.out]:
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, x_t: dict, t: torch.Tensor, text: torch.Tensor, hist=None) -> dict:
        b = t.shape[0]
        c = (self.t_embed(t) + self.text_embed(text)).repeat_interleave(2, dim=0)  # (2B, d)
        h = self.inp(x_t["m"].reshape(2 * b, self.cfg.frames, FEATURES)) + self.pos
        for block in self.blocks:
            other = h.view(b, 2, *h.shape[1:]).flip(1).reshape(h.shape)
            h = block(h, other, c)
        shift, scale = self.final_mod(c).chunk(2, dim=-1)
        return {"m": self.out(modulate(self.final_norm(h), shift, scale)).view(b, 2, self.cfg.frames, FEATURES)}


# ---- training ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class KinematicTrainConfig:
    iterations: int = 4000
    batch: int = 32
    lr: float = 2e-4
    warmup: int = 300
    weight_decay: float = 1e-4
    ema: float = 0.999
    seed: int = 0
    save_every: int = 500


@dataclass
class RunStart:
    """What a kinematic baseline's training run starts (or resumes) from: its last checkpoint's
    path, step and tensors (None: a new run), its model config, the train clips' features through
    a fitted codec (a resumed run keeps its own normaliser) and their texts' embeddings."""

    last: Path
    step: int
    state: dict | None
    model_cfg: object
    codec: MotionCodec
    x: torch.Tensor
    """(N, 2, frames, 37) normalised features of the train clips."""
    texts: list[list[str]]
    table: dict[str, torch.Tensor]
    info: dict

    def batch(self, rng: np.random.Generator, size: int) -> tuple[np.ndarray, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(clip indices, their features with the agents swapped in about half (InterGen's
        augmentation), which were swapped, one of each clip's texts embedded)."""
        idx = rng.integers(0, len(self.texts), size)
        x0 = self.x[idx].clone()
        swap = torch.from_numpy(rng.random(size) < 0.5)
        x0[swap] = x0[swap].flip(1)
        text = torch.stack([self.table[self.texts[i][rng.integers(len(self.texts[i]))]] for i in idx])
        return idx, x0, swap, text


def start_run(lib, encoder, run_dir: str | Path, kind: str, model_cfg) -> RunStart:
    """The `RunStart` of a run of `kind` in `run_dir`, `model_cfg` (a frozen config dataclass)
    for a new one; the text encoder's name and width go into the config."""
    last = Path(run_dir) / "last.safetensors"
    step, state = 0, None
    if last.is_file():  # a resumed run keeps its own model config and normaliser
        state, meta = checkpoint.load(last, kind)
        model_cfg, step = type(model_cfg)(**meta["model_config"]), meta["step"]
    model_cfg = replace(model_cfg, text_dim=encoder.dim, text_encoder=encoder.name)
    clips = [lib.get(i) for i in lib.clip_ids("train")]
    codec = MotionCodec(model_cfg.frames, model_cfg.stride)
    raw = codec.fit(clips)
    if state is not None:
        codec.norm = normalizer_of(state)
    texts = [c.texts for c in clips]
    table = {t: e for ts in texts for t, e in zip(ts, encoder.encode(ts).float())}
    info = {"clips": len(clips), "library": paths.shown(getattr(lib, "path", ""))}
    return RunStart(last, step, state, model_cfg, codec, codec.encode(raw), texts, table, info)


def train(lib, encoder, run_dir: str | Path, model_cfg: KinematicConfig | None = None, cfg: KinematicTrainConfig | None = None,
          hours: float | None = None, log=print) -> Path:  # fmt: skip
    """Train (or resume, from `run_dir`/last.safetensors) on the library's train clips; returns
    the last checkpoint. The checkpoint holds the moving average of the weights as the model."""
    from tqdm import tqdm

    cfg = cfg or KinematicTrainConfig()
    run = start_run(lib, encoder, run_dir, KIND, model_cfg or KinematicConfig())
    last, step, state, model_cfg, codec = run.last, run.step, run.state, run.model_cfg, run.codec
    torch.manual_seed(cfg.seed)
    model, ema = InterGenDenoiser(model_cfg), InterGenDenoiser(model_cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    if state is not None:
        model.load_state_dict(checkpoint.unprefixed("raw.", state))
        ema.load_state_dict(checkpoint.unprefixed(checkpoint.MODEL, state))
        checkpoint.load_optimizer(opt, state)
    else:
        ema.load_state_dict(model.state_dict())
    sched = CosineSchedule(model_cfg.train_timesteps)
    deadline = time.time() + hours * 3600 if hours else None
    bar = tqdm(total=cfg.iterations, initial=step, desc="intergen train", unit="step")
    last_loss = float("nan")
    while step < cfg.iterations:
        rng = np.random.default_rng([cfg.seed, step])
        idx, x0, swap, text = run.batch(rng, cfg.batch)
        g = torch.Generator().manual_seed(int(rng.integers(2**31)))
        t = torch.randint(0, sched.timesteps, (cfg.batch,), generator=g)
        keep = (torch.rand(cfg.batch, generator=g) >= model_cfg.cfg_dropout).float()[:, None]
        x0 = {"m": x0}
        noise = {"m": torch.randn(x0["m"].shape, generator=g)}
        loss = (model(q_sample(sched, x0, t, noise), t, text * keep)["m"] - x0["m"]).pow(2).mean()
        optimizer_step(opt, model, loss, lr_at(step, cfg))  # Inter-DiT's warm-up and cosine
        decay = min(cfg.ema, (1 + step) / (10 + step))  # a moving average that warms up, so short runs have one too
        with torch.no_grad():
            for pe, pm in zip(ema.parameters(), model.parameters()):
                pe.lerp_(pm, 1 - decay)
        step += 1
        last_loss = loss.item()
        bar.update(1)
        bar.set_postfix(loss=f"{last_loss:.4f}")
        done = step >= cfg.iterations or (deadline is not None and time.time() > deadline)
        if step % cfg.save_every == 0 or done:
            _save(last, ema, codec.norm, model_cfg, step, cfg, run.info, model, opt)
        if done:
            break
    bar.close()
    log(f"intergen: step {step} of {cfg.iterations}, loss {last_loss:.4f}")
    return last


def optimizer_step(opt, model, loss, lr: float) -> None:
    """One step of a kinematic baseline's optimiser at learning rate `lr`, gradients clipped to norm 1."""
    for group in opt.param_groups:
        group["lr"] = lr
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    opt.step()


def _save(path, ema, norm, model_cfg, step, cfg, info, model=None, opt=None) -> None:
    tensors = {**checkpoint.prefixed(checkpoint.MODEL, ema.state_dict()), f"{checkpoint.NORM}mean": torch.from_numpy(norm.mean),
               f"{checkpoint.NORM}std": torch.from_numpy(norm.std)}  # fmt: skip
    if model is not None:
        tensors |= checkpoint.prefixed("raw.", model.state_dict()) | checkpoint.optimizer_tensors(opt)
    checkpoint.save(path, tensors, {"kind": KIND, "model_config": asdict(model_cfg), "step": step, "train_config": asdict(cfg), "data": info})


def export(run_last: str | Path, out: str | Path, quality: dict | None = None, guidance: float | None = None, smooth_s: float | None = None,
           kind: str = KIND, models: tuple[str, ...] = (checkpoint.MODEL,)) -> None:  # fmt: skip
    """The shipped file of a kinematic baseline's run of `kind`: the weights under the prefixes
    `models` (InterGen++: the moving average) in half precision and the normaliser, with the
    guidance scale and the smoothing it samples with by default (else the run's)."""
    tensors, meta = checkpoint.load(run_last, kind)
    keep = {k: (v.half() if k.startswith(models) and v.is_floating_point() else v) for k, v in tensors.items()
            if k.startswith((*models, checkpoint.NORM))}  # fmt: skip
    given = {"guidance": guidance, "smooth_s": smooth_s}
    model_config = dict(meta["model_config"], **{k: float(v) for k, v in given.items() if v is not None})
    checkpoint.save(out, keep, {**meta, "model_config": model_config, "quality": quality or meta.get("quality", {})})


def normalizer_of(tensors: dict) -> Normalizer:
    return Normalizer(tensors[f"{checkpoint.NORM}mean"].float().numpy(), tensors[f"{checkpoint.NORM}std"].float().numpy())


# ---- generating -------------------------------------------------------------------------------


class ClipGenerator:
    """A trained InterGen++ as the clip source of a `TrackedClipController`: `clip_for(prompt,
    seed)` samples a two-person motion for the prompt (the same seed, the same motion)."""

    name = KIND

    def __init__(self, model: InterGenDenoiser, norm: Normalizer, encoder, guidance: float | None = None, steps: int | None = None,
                 trained_steps: int | None = None):  # fmt: skip
        self.model, self.encoder, self.step = model.eval(), encoder, trained_steps
        self.codec = MotionCodec(model.cfg.frames, model.cfg.stride, norm, model.cfg.smooth_s)
        self.guidance = model.cfg.guidance if guidance is None else guidance
        self.steps = steps or model.cfg.sample_steps
        self.sched = CosineSchedule(model.cfg.train_timesteps)

    @classmethod
    def from_checkpoint(cls, path, encoder=None, **settings) -> ClipGenerator:
        from interagent.model.text import make_text_encoder

        tensors, meta = checkpoint.load(path, KIND, hint="interagent baseline train intergen")
        model = InterGenDenoiser(KinematicConfig(**meta["model_config"]))
        model.load_state_dict(checkpoint.unprefixed(checkpoint.MODEL, tensors, as_float=True))
        return cls(model, normalizer_of(tensors), encoder or make_text_encoder(model.cfg.text_encoder), trained_steps=meta.get("step"), **settings)

    @torch.inference_mode()
    def sample(self, texts: list[str], seed: int = 0) -> torch.Tensor:
        """Normalised motions (len(texts), 2, frames, 37)."""
        text = self.encoder.encode(list(texts)).float()
        g = torch.Generator().manual_seed(int(seed))
        shapes = {"m": (2, self.model.cfg.frames, FEATURES)}
        return sample(self.model, self.sched, text, {}, shapes, steps=self.steps, guidance=self.guidance, generator=g)["m"]

    def clip_for(self, prompt: str, seed: int = 0) -> tuple[MotionClip, dict]:
        """(the generated 30-Hz clip, what to record of it)."""
        x = self.sample([prompt], seed)[0]
        return self.codec.decode(x, texts=[prompt]), {"generated": KIND, "seed": int(seed), "guidance": self.guidance}

    @torch.inference_mode()
    def plan(self, prompt: str, seed: int, past_qpos: np.ndarray, steps: int | None = None) -> MotionClip:
        """CLoSD's replanning (closd.py): the prompt's motion whose first frames are the pair's
        motion since the prompt began, `past_qpos` (T, 2, 35) in the world frame, inpainted at
        every denoising step; returned in the world frame, on the prompt's timeline."""
        from interagent.baselines.retrieval import anchored

        q = np.asarray(past_qpos, np.float64)
        if q.shape[0] < 2:
            q = np.concatenate([q, q])
        past = MotionClip("past", "past", [prompt], q[..., :3], q[..., 3:7], q[..., 7:], float(C.CONTROL_HZ), {})
        known = self.codec.encode(self.codec.raw(past))  # canonical in the frame of the prompt's first frame
        k = min(self.codec.frames, (len(past_qpos) - 1) // self.codec.stride + 1)

        def inpaint(x0: dict) -> dict:
            m = x0["m"].clone()
            m[:, :, :k] = known[None, :, :k]
            return {"m": m}

        text = self.encoder.encode([prompt]).float()
        shapes = {"m": (2, self.model.cfg.frames, FEATURES)}
        x = sample(self.model, self.sched, text, {}, shapes, steps=steps or self.steps, guidance=self.guidance, inpaint=inpaint,
                   generator=torch.Generator().manual_seed(int(seed)))["m"][0]  # fmt: skip
        return anchored(self.codec.decode(x, texts=[prompt]), q[0, :, :2])


def kinematic_check(path, lib, split: str = "val", per_kind: int = 3, guidance: float | None = None, seed: int = 0) -> dict:
    """Generated motions alone, before tracking: for the first text of `per_kind` clips of each
    kind in `split`, the share whose motion passes its kind's interaction test (overall and per
    kind), and the mean gap between the generated and the clip's first frames' pelvises."""
    from interagent.baselines import generator_from_checkpoint
    from interagent.evaluation.interaction import acted_out
    from interagent.metrics import body_positions_from_qpos
    from interagent.motion.generator import KINDS

    gen = generator_from_checkpoint(path, guidance=guidance)
    clips = [lib.get(c) for kind in sorted(KINDS) for c in lib.clip_ids(split, kind=kind)[:per_kind]]
    x = torch.cat([gen.sample([c.texts[0] for c in clips[k : k + 16]], seed + k) for k in range(0, len(clips), 16)])
    passed: dict[str, list[bool]] = {}
    gaps = []
    for c, xi in zip(clips, x):
        m = gen.codec.decode(xi)
        passed.setdefault(c.kind, []).append(bool(acted_out(c.kind, body_positions_from_qpos(m.qpos()))))
        gaps.append(abs(np.linalg.norm(np.diff(m.root_pos[0, :, :2], axis=0)) - np.linalg.norm(np.diff(c.root_pos[0, :, :2], axis=0))))
    every = [v for vs in passed.values() for v in vs]
    return {"checkpoint": str(path), "split": split, "texts": len(every), "guidance": gen.guidance, "acted_out": round(float(np.mean(every)), 3),
            "per_kind": {k: round(float(np.mean(v)), 3) for k, v in passed.items()}, "start_gap_error_m": round(float(np.mean(gaps)), 3)}  # fmt: skip
