"""Inter-DiT training: AdamW (0.9, 0.999, weight decay 2e-5), cosine learning rate with
warm-up, resumable checkpoints, and PyTorch DDP when launched by `torchrun` (gloo on CPU).

Data parallelism splits each *global* batch by rank: the global batch, its timesteps, noise
and text dropout are all drawn from one generator seeded by the iteration, and rank r trains
on rows r, r + W, r + 2W, ... Gradients are averaged by DDP, so one process and W processes
take the same step on the same global batch.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from tqdm import tqdm

from interagent import checkpoint
from interagent.diffusion import CosineSchedule, q_sample
from interagent.model.checkpoint import (
    KIND,
    check_resumable,
    check_warm_start,
    ema_of,
    inter_dit_tensors,
    load,
    normalizers_of,
    run_settings,
    weights_of,
)
from interagent.model.config import InterDiTConfig, named_config
from interagent.model.inter_dit import InterDiT


@dataclass(frozen=True)
class TrainConfig:
    model: str = "sig3"
    """Named Inter-DiT config (see model/config.py)."""
    batch: int = 64
    """Global batch (split over DDP ranks)."""
    iterations: int = 20_000
    lr: float = 1e-4
    warmup: int = 500
    weight_decay: float = 2e-5
    save_every: int = 250
    ema: float = 0.999
    """Decay of an exponential moving average of the weights, kept next to them and shipped by
    `dit export` (as in DiT); 0 turns it off."""
    snapshot_every: int = 0
    """Also keep a copy of the run's state as step_<N>.safetensors every N steps (0: never)."""
    action_weight: float = 1.0
    """Weight of the action stream's loss against the states' (1: the paper's plain sum). The
    actions drive the servos, and their error is what makes a pair fall."""
    history_noise: float = 0.0
    """Largest std (normalised units) of Gaussian noise added to the history and current state;
    each sample draws its std uniformly in [0, history_noise]. It trains the model on states
    a little off the data, as closed-loop drift produces (0: off, the paper's setting)."""
    text_noise: float = 0.0
    """Std of Gaussian noise on each text embedding, taken as a unit vector and given its norm
    back after (conditioning augmentation, as StackGAN's: Zhang et al. 2017): the condition is learnt on a neighbourhood
    of each training phrasing, where a new wording lands (a held-out paraphrase lies at cosine
    0.73 from its kind's nearest training phrasing; a kind's phrasings at 0.84 from each other).
    The noise's norm is about `text_noise`, so the cosine to the phrasing about
    1/sqrt(1 + text_noise^2). 0: off."""
    phrasings: float = 0.0
    """Share of the training windows whose text is drawn from every training phrasing of their
    kind (`motion.texts.TRAIN` and `MORE_TRAIN`, the clip's hand kept) instead of their clip's
    own three (data.WindowSampler); 0: off."""
    train_only: str = ""
    """"text": only the text embedder (`InterDiT.text_embed`) learns, every other weight stays
    as it is, so a fine-tune teaches the condition more wordings without moving what the model
    does with it; "": every weight learns."""
    hold_weight: float = 1.0
    """Weight of anchor frames in a rollout's hold against the clip's (data.WindowSampler)."""
    start_weight: float = 1.0
    """Weight of anchor frames in a clip's first second against the rest of it (data.START_S)."""
    seed: int = 0
    init: str = ""
    """The Inter-DiT checkpoint a new run started from (its weights and normalisers; a fresh
    optimiser and schedule): "" for a run from scratch."""


def lr_at(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    progress = (step - cfg.warmup) / max(1, cfg.iterations - cfg.warmup)
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))


def _rank_world() -> tuple[int, int]:
    return (dist.get_rank(), dist.get_world_size()) if dist.is_available() and dist.is_initialized() else (0, 1)


def global_batch(sampler, cfg: TrainConfig, model_cfg: InterDiTConfig, step: int, sched: CosineSchedule):
    """The iteration's whole batch with its diffusion draws, identical on every rank."""
    rng = np.random.default_rng([cfg.seed, step])
    x0, hist, text, _ = sampler.batch(cfg.batch, rng)
    g = torch.Generator().manual_seed(int(rng.integers(2**31)))
    t = torch.randint(0, sched.timesteps, (cfg.batch,), generator=g)
    noise = {k: torch.randn(v.shape, generator=g) for k, v in x0.items()}
    keep = (torch.rand(cfg.batch, generator=g) >= model_cfg.cfg_dropout).float()[:, None]
    if cfg.history_noise > 0:  # drawn after the rest, so the batches with it off stay the same
        std = cfg.history_noise * torch.rand(cfg.batch, 1, 1, 1, generator=g)
        hist = {k: v + std * torch.randn(v.shape, generator=g) if k != "clock" else v for k, v in hist.items()}
    if cfg.text_noise > 0:  # drawn last, so the batches with it off stay the same
        norm = text.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        turn = torch.randn(text.shape, generator=g) * (cfg.text_noise / math.sqrt(text.shape[-1]))
        text = norm * F.normalize(text / norm + turn, dim=-1)
    return x0, hist, text * keep, t, noise


def batch_loss(model, sched, x0, hist, text, t, noise, action_weight: float = 1.0) -> tuple[torch.Tensor, dict]:
    """The paper's clean-sample loss ||X - Phi(X_t, t, c, S)||^2 per modality (normalised
    units), averaged over the modalities with the action's weight `action_weight`."""
    pred = model(q_sample(sched, x0, t, noise), t, text, hist)
    per = {k: (pred[k] - x0[k]).pow(2).mean() for k in x0}
    weights = {k: action_weight if k == "a" else 1.0 for k in per}
    return sum(weights[k] * v for k, v in per.items()) / sum(weights.values()), per


ROLE_LR_SCALE = 20.0
"""The role embedding's learning rate over the rest's (config.agent_roles), so that it moves
as fast as the model learns to read it: added to the window's tokens and started at zero, at
the common rate (1e-4) it was still a hundredth of the positional embeddings (norm 0.01
against 0.8) after 1000 steps, and the two agents of a kick prompt moved alike."""


def param_groups(model) -> list[dict]:
    """The optimiser's parameter groups: the role embedding, where there is one, in a group of
    its own at ROLE_LR_SCALE times the rate and without weight decay; the rest together."""
    if getattr(model, "role_pos", None) is None:
        return [{"params": list(model.parameters())}]
    rest = [p for p in model.parameters() if p is not model.role_pos]
    return [{"params": rest}, {"params": [model.role_pos], "lr_scale": ROLE_LR_SCALE, "weight_decay": 0.0}]


class InterDiTTrainer:
    def __init__(self, sampler, cfg: TrainConfig, run_dir: str | Path, data_info: dict | None = None, model_cfg: InterDiTConfig | None = None):
        self.cfg, self.run_dir, self.sampler = cfg, Path(run_dir), sampler
        self.model_cfg = model_cfg or replace(named_config(cfg.model), text_dim=next(iter(sampler.text_table.values())).shape[-1])
        torch.manual_seed(cfg.seed)
        self.model = InterDiT(self.model_cfg)
        if cfg.train_only not in ("", "text"):
            raise ValueError(f"train_only must be '' (every weight) or 'text', got {cfg.train_only!r}")
        if cfg.train_only == "text":  # the rest gets no gradient, so AdamW leaves it (and its decay) alone
            learnt = {id(p) for p in self.model.text_embed.parameters()}
            for p in self.model.parameters():
                p.requires_grad_(id(p) in learnt)
        self.rank, self.world = _rank_world()
        self.ddp = torch.nn.parallel.DistributedDataParallel(self.model) if self.world > 1 else None
        self.opt = torch.optim.AdamW(param_groups(self.model), lr=cfg.lr, betas=(0.9, 0.999), weight_decay=cfg.weight_decay)
        self.sched = CosineSchedule(self.model_cfg.train_timesteps)
        self.step, self.data_info, self.history = 0, data_info or {}, []
        self.ema = {k: v.detach().clone() for k, v in self.model.state_dict().items()} if cfg.ema else None
        if (self.run_dir / "last.safetensors").is_file():
            self._resume()
        elif cfg.init:
            self._warm_start(cfg.init)

    def train_step(self) -> dict:
        x0, hist, text, t, noise = global_batch(self.sampler, self.cfg, self.model_cfg, self.step, self.sched)
        if self.world > 1:  # this rank's rows of the global batch
            rows = slice(self.rank, None, self.world)
            x0, hist, noise = ({k: v[rows] for k, v in d.items()} for d in (x0, hist, noise))
            text, t = text[rows], t[rows]
        for group in self.opt.param_groups:
            group["lr"] = lr_at(self.step, self.cfg) * group.get("lr_scale", 1.0)
        loss, per = batch_loss(self.ddp or self.model, self.sched, x0, hist, text, t, noise, self.cfg.action_weight)
        self.opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
        self.opt.step()
        if self.ema is not None:
            with torch.no_grad():
                current = self.model.state_dict()
                floats = [k for k, v in self.ema.items() if v.is_floating_point()]
                torch._foreach_lerp_([self.ema[k] for k in floats], [current[k] for k in floats], 1 - self.cfg.ema)
        self.step += 1
        stats = torch.stack([loss.detach(), *[v.detach() for v in per.values()]])
        if self.world > 1:
            dist.all_reduce(stats)
            stats /= self.world
        return {"step": self.step, "loss": stats[0].item(), **{f"loss/{k}": v.item() for k, v in zip(per, stats[1:])}, "lr": lr_at(self.step - 1, self.cfg)}

    def run(self, log=print, stop_after_s: float | None = None, until: int | None = None, progress: bool = False) -> dict:
        """Train to the end of the schedule, or to step `until` (the schedule stays the same,
        so a later run resumes it), or for `stop_after_s` seconds. With `progress` a bar with
        the loss and an ETA replaces the log lines."""
        start, rec = time.time(), {}
        end = min(self.cfg.iterations, until or self.cfg.iterations)
        bar = tqdm(total=end, initial=self.step, desc="dit train", unit="step", disable=not progress or self.rank != 0)
        while self.step < end:
            t0 = time.time()
            rec = self.train_step()
            rec["s_per_step"] = round(time.time() - t0, 3)
            for k in ("history_noise", "text_noise", "phrasings", "train_only"):
                if getattr(self.cfg, k):
                    rec[k] = getattr(self.cfg, k)
            self.history.append(rec)
            if self.rank == 0:
                self.run_dir.mkdir(parents=True, exist_ok=True)
                with (self.run_dir / "log.jsonl").open("a") as f:
                    f.write(json.dumps(rec) + "\n")
                bar.update(1)
                if self.step % 50 == 0:
                    if progress:
                        bar.set_postfix_str(f"loss {rec['loss']:.4f} lr {rec['lr']:.2e}")
                    else:
                        log(f"step {self.step}/{self.cfg.iterations} loss {rec['loss']:.4f} lr {rec['lr']:.2e} {rec['s_per_step']:.2f} s/step")
                if self.step % self.cfg.save_every == 0:
                    self.save()
                if self.cfg.snapshot_every and self.step % self.cfg.snapshot_every == 0:
                    self.save(self.run_dir / f"step_{self.step}.safetensors")
            if stop_after_s is not None and time.time() - start > stop_after_s:
                break
        bar.close()
        if self.rank == 0:
            self.save()
        return rec

    # ---- checkpoints ---------------------------------------------------------------------
    def tensors(self, with_optimizer: bool = True) -> dict[str, torch.Tensor]:
        out = inter_dit_tensors(self.model.state_dict(), self.sampler.norm, self.ema)
        return out | (checkpoint.optimizer_tensors(self.opt) if with_optimizer else {})

    def meta(self) -> dict:
        return {"kind": KIND, "model_config": asdict(self.model_cfg), "train_config": asdict(self.cfg),
                "data": self.data_info, "step": self.step, "history_tail": self.history[-10:]}  # fmt: skip

    def save(self, path: Path | None = None, with_optimizer: bool = True) -> Path:
        path = path or self.run_dir / "last.safetensors"
        checkpoint.save(path, self.tensors(with_optimizer), self.meta())
        return path

    def _resume(self) -> None:
        tensors, meta = checkpoint.load(self.run_dir / "last.safetensors", KIND)
        check_resumable(meta, self.model_cfg, self.run_dir)
        self.model.load_state_dict(weights_of(tensors))
        if self.ema is not None:  # a run saved without an average starts one from its weights
            self.ema = ema_of(tensors, self.model.state_dict())
        checkpoint.load_optimizer(self.opt, tensors)
        self.sampler.norm = normalizers_of(tensors)  # the run's own, even on other rollouts
        self.step = meta["step"]
        self.history = list(meta.get("history_tail", []))

    def _warm_start(self, path: str | Path) -> None:
        """Start from a trained model's weights (a shipped checkpoint or a run's state) and its
        normalisers, which the weights were fitted to: new data is normalised as the old was."""
        tensors, meta = load(path)
        check_warm_start(meta, self.model_cfg, path)
        weights = weights_of(tensors)
        if self.model.role_pos is not None and "role_pos" not in weights:  # a model without roles: they start as initialised
            weights["role_pos"] = self.model.role_pos.detach().clone()
        self.model.load_state_dict(weights)
        if self.ema is not None:
            self.ema = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
        self.sampler.norm = normalizers_of(tensors)


def training_run(variant: str, base: str = "cpu", rollouts: list[str] | None = None, run: str | None = None, action: str | None = None,
                 lr: float | None = None, warmup: int | None = None, init: str | None = None, hold_weight: float | None = None,
                 start_weight: float | None = None, roles: bool = False, **settings) -> InterDiTTrainer:  # fmt: skip
    """A trainer of the named variant (at size `base`, cpu or paper) on the pooled rollout
    folders (default: data/rollouts/v2), in the folder `run` (default: runs/dit_<variant>).
    An existing run is resumed with its own model config, and `lr`, `warmup`, `init` and
    `hold_weight` and `start_weight` left None take its own values; a new run warm-started from `init` takes that
    checkpoint's model config; `roles` gives a new run the agents' role embedding
    (config.agent_roles; a warm start from a model without it begins with `initial_roles`). `settings` are the other TrainConfig fields (batch, iterations,
    seed, history_noise, text_noise, phrasings, train_only, snapshot_every, action_weight)."""
    from interagent import paths
    from interagent.model.data import Rollouts, WindowSampler, actor_first, collection_info, phrasing_texts
    from interagent.model.text import make_text_encoder

    folders = rollouts or [str(paths.rollouts_dir())]
    data = Rollouts.load_many(folders, split="train")
    model_cfg = named_config(variant if "-" in variant or base == "cpu" else f"{base}-{variant}")
    if action:
        model_cfg = replace(model_cfg, action=action)
    run_dir = Path(run or f"runs/dit_{variant}")
    given = {"model": variant, "lr": lr, "warmup": warmup, "init": init, "hold_weight": hold_weight, "start_weight": start_weight}
    model_cfg, own = run_settings(run_dir, model_cfg, given, asdict(TrainConfig()))
    if roles and not (run_dir / "last.safetensors").is_file():  # a new run; a resumed one keeps its own
        model_cfg = replace(model_cfg, agent_roles=True)
    if model_cfg.agent_roles:  # the actor in slot 0, as the role embedding reads it
        from interagent.motion.library import MotionLibrary

        data = actor_first(data, MotionLibrary.open_default())
    encoder = make_text_encoder(model_cfg.text_encoder, cache_path=paths.data_dir() / f"text_cache_{model_cfg.text_encoder}.safetensors")
    cfg = TrainConfig(**settings, **dict(own, init=str(own["init"])))
    texts = phrasing_texts(data) if cfg.phrasings > 0 else data.texts
    table = dict(zip(texts, encoder.encode(texts)))
    model_cfg = replace(model_cfg, text_dim=encoder.dim)
    sampler = WindowSampler(data, model_cfg, table, hold_weight=own["hold_weight"], start_weight=cfg.start_weight, phrasings=cfg.phrasings)
    shown = [paths.shown(f) for f in folders]
    data_info = {"rollouts": shown[0] if len(shown) == 1 else shown, "rollouts_count": len(data.meta), "hold_share": round(sampler.hold_share(), 3),
                 "collection": collection_info(folders[0]) if len(folders) == 1 else [collection_info(f) for f in folders]}  # fmt: skip
    return InterDiTTrainer(sampler, cfg, run_dir, data_info=data_info, model_cfg=model_cfg)


def init_distributed() -> None:
    """Join the process group torchrun describes (gloo on CPU); a no-op for one process."""
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not dist.is_initialized():
        dist.init_process_group("gloo" if not torch.cuda.is_available() else "nccl")
