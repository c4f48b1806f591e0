"""The text-motion evaluator: a contrastive motion encoder and text head, after InterGen's
InterCLIP (Liang et al. 2024), which the paper retrained on its own state representation.

Every motion is read as 10 s of both agents' world body positions (`pos`, (T, 2, 15, 3) at
30 Hz): a clip shorter than that holds its last frame (as the rollouts and the closed-loop
episodes do), a longer one is cut. `pair_features` puts the pair in one shared frame, set by
the first frame (origin between the pelvises on the floor, x from agent 0's pelvis to agent
1's), and keeps every sixth frame (5 Hz): per frame both agents' 15 body positions and their
velocities, 180 numbers. A transformer encodes the frames and averages them; the text is the
frozen packaged sentence encoder (or CLIP, when its weights are present) plus a trainable
two-layer head. Both sides end L2-normalised in a 128-d space.

Training (`train_evaluator`) is InfoNCE over a batch in both directions with a learned
temperature (CLIP's loss), where every pair of a batch that shares the same text counts as a
positive. Data: the library's train clips and the tracker's rollouts of them, each drawn with
one of its texts, the agents swapped half the time (either agent may act). The snapshot with
the best R-precision top-3 on the val clips is kept.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from interagent import checkpoint
from interagent.sim import constants as C

KIND = "text_motion_evaluator"
SECONDS = 10.0
STRIDE = 6  # 30 Hz -> 5 Hz
FRAMES = int(round(SECONDS * C.CONTROL_HZ))  # 300
TOKENS = FRAMES // STRIDE  # 50
FEATURES = 2 * C.N_BODIES * 3 * 2  # positions and velocities of both agents: 180
PELVIS = C.BODY_INDEX["pelvis"]


@dataclass(frozen=True)
class EvaluatorConfig:
    width: int = 96
    """Transformer width of the motion encoder."""
    layers: int = 3
    heads: int = 4
    embed: int = 128
    """Size of the shared text-motion space."""
    dropout: float = 0.1
    text_encoder: str = "minilm"
    text_dim: int = 384
    """Size of the frozen text encoder's output (384 MiniLM, 768 CLIP)."""


# ---- motion features ---------------------------------------------------------------------------


def fixed_length(pos: np.ndarray, frames: int = FRAMES) -> np.ndarray:
    """(T, 2, 15, 3) -> (frames, 2, 15, 3): cut, or hold the last frame."""
    p = np.asarray(pos, dtype=np.float32)
    if len(p) >= frames:
        return p[:frames]
    return np.concatenate([p, np.repeat(p[-1:], frames - len(p), 0)])


def pair_features(pos: np.ndarray, swap: bool = False) -> np.ndarray:
    """(T, 2, 15, 3) world body positions -> (T // 3, 180) features in the pair's shared frame.
    `swap` exchanges the agents first (the frame then points the other way)."""
    p = fixed_length(pos).astype(np.float64)
    if swap:
        p = p[:, ::-1]
    mid = 0.5 * (p[0, 0, PELVIS] + p[0, 1, PELVIS])
    axis = p[0, 1, PELVIS, :2] - p[0, 0, PELVIS, :2]
    n = np.linalg.norm(axis)
    c, s = (axis / n) if n > 1e-6 else (1.0, 0.0)
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> pair frame
    local = (p - np.array([mid[0], mid[1], 0.0])) @ rot.T
    vel = np.gradient(local, axis=0) * C.CONTROL_HZ
    sub = slice(0, FRAMES, STRIDE)
    return np.concatenate([local[sub].reshape(TOKENS, -1), 0.1 * vel[sub].reshape(TOKENS, -1)], -1).astype(np.float32)


# ---- the model ---------------------------------------------------------------------------------


class MotionEncoder(nn.Module):
    def __init__(self, cfg: EvaluatorConfig):
        super().__init__()
        self.inp = nn.Linear(FEATURES, cfg.width)
        self.pos = nn.Parameter(torch.zeros(1, TOKENS, cfg.width))
        layer = nn.TransformerEncoderLayer(cfg.width, cfg.heads, 2 * cfg.width, cfg.dropout, batch_first=True, norm_first=True)
        self.body = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.out = nn.Sequential(nn.LayerNorm(cfg.width), nn.Linear(cfg.width, cfg.embed))
        nn.init.normal_(self.pos, std=0.02)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, 50, 180) -> (B, embed), unit rows."""
        h = self.body(self.inp(x) + self.pos)  # (B, 50, width)
        return F.normalize(self.out(h.mean(1)), dim=-1)


class TextMotionEvaluator(nn.Module):
    def __init__(self, cfg: EvaluatorConfig = EvaluatorConfig()):
        super().__init__()
        self.cfg = cfg
        self.motion = MotionEncoder(cfg)
        self.text = nn.Sequential(nn.Linear(cfg.text_dim, 256), nn.GELU(), nn.Linear(256, cfg.embed))
        self.logit_scale = nn.Parameter(torch.tensor(math.log(1 / 0.07)))
        self.register_buffer("feat_mean", torch.zeros(FEATURES))
        self.register_buffer("feat_std", torch.ones(FEATURES))

    def encode_motion(self, feats: torch.Tensor) -> torch.Tensor:
        return self.motion((feats - self.feat_mean) / self.feat_std)

    def encode_text(self, text_emb: torch.Tensor) -> torch.Tensor:
        """Frozen sentence embeddings (B, text_dim) -> (B, embed), unit rows."""
        return F.normalize(self.text(text_emb), dim=-1)


def info_nce(motion: torch.Tensor, text: torch.Tensor, same_text: torch.Tensor, logit_scale: torch.Tensor) -> torch.Tensor:
    """Symmetric InfoNCE (CLIP's loss) with several positives: `same_text` (B, B) marks the
    pairs whose texts are equal; each row's target spreads evenly over its positives."""
    logits = logit_scale.exp().clamp(max=100.0) * motion @ text.T  # (B, B)
    target = same_text.float() / same_text.float().sum(1, keepdim=True)
    return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target.T))


# ---- data --------------------------------------------------------------------------------------


@dataclass
class MotionSet:
    """Motions to train or measure on: features (N, 50, 180), their texts, kinds and sources."""

    feats: np.ndarray
    texts: list[list[str]]
    kinds: list[str]
    ids: list[str]

    @classmethod
    def from_positions(cls, items: list[tuple[str, str, list[str], np.ndarray]], swap: bool = False) -> MotionSet:
        """items: (id, kind, texts, pos (T, 2, 15, 3))."""
        feats = np.stack([pair_features(p, swap=swap) for _, _, _, p in items]) if items else np.zeros((0, TOKENS, FEATURES), np.float32)
        return cls(feats, [t for _, _, t, _ in items], [k for _, k, _, _ in items], [i for i, _, _, _ in items])

    def __len__(self) -> int:
        return len(self.kinds)

    def __add__(self, other: MotionSet) -> MotionSet:
        return MotionSet(np.concatenate([self.feats, other.feats]), self.texts + other.texts, self.kinds + other.kinds, self.ids + other.ids)


def library_items(lib, split: str) -> list[tuple[str, str, list[str], np.ndarray]]:
    """The library clips of a split as (id, kind, texts, world body positions)."""
    from interagent.metrics import body_positions_from_qpos

    out = []
    for cid in lib.clip_ids(split):
        clip = lib.get(cid)
        out.append((cid, clip.kind, clip.texts, body_positions_from_qpos(clip.qpos())))
    return out


def rollout_items(data) -> list[tuple[str, str, list[str], np.ndarray]]:
    """Recorded rollouts (model.data.Rollouts) as (id, kind, texts, world body positions)."""
    from interagent.metrics import body_positions_from_qpos

    out = []
    for r, m in enumerate(data.meta):
        q = data.qpos[data.offsets[r] : data.offsets[r + 1]]
        out.append((f"{m['clip_id']}/rollout{m.get('rollout', 0)}", m["kind"], m["texts"], body_positions_from_qpos(q)))
    return out


# ---- embedding and measuring -------------------------------------------------------------------


class Embedder:
    """A trained evaluator with its frozen text encoder: motion and text embeddings as numpy."""

    def __init__(self, model: TextMotionEvaluator, text_encoder):
        self.model = model.eval()
        self.text_encoder = text_encoder

    @torch.no_grad()
    def motions(self, feats: np.ndarray, batch: int = 256) -> np.ndarray:
        out = [self.model.encode_motion(torch.from_numpy(feats[i : i + batch])) for i in range(0, len(feats), batch)]
        return torch.cat(out).numpy() if out else np.zeros((0, self.model.cfg.embed), np.float32)

    @torch.no_grad()
    def texts(self, texts: list[str]) -> np.ndarray:
        return self.model.encode_text(self.text_encoder.encode(list(texts)).float()).numpy()

    def positions(self, pos_list: list[np.ndarray]) -> np.ndarray:
        return self.motions(np.stack([pair_features(p) for p in pos_list]))


def retrieval(embedder: Embedder, data: MotionSet, kind_texts: dict[str, list[str]], batch: int = 96, seed: int = 0) -> dict:
    """R-precision top-1/2/3 (first text of each motion, batches of `batch`), MM-dist and
    kind-level retrieval (the nearest of all kinds' texts is of the right kind)."""
    from interagent.evaluation import scores

    m = embedder.motions(data.feats)
    t = embedder.texts([ts[0] for ts in data.texts])
    kinds = sorted(kind_texts)
    all_texts = [(k, x) for k in kinds for x in kind_texts[k]]
    te = embedder.texts([x for _, x in all_texts])
    nearest = np.argmin(((m[:, None] - te[None]) ** 2).sum(-1), 1)
    kind_ok = float(np.mean([all_texts[j][0] == k for j, k in zip(nearest, data.kinds)]))
    out = {"motions": len(data), "mm_dist": scores.mm_dist(m, t), "kind_retrieval": kind_ok}
    if len(data) >= batch:
        rep = scores.replicate(lambda rng: {"r": scores.r_precision(m, t, batch=batch, rng=rng)}, replications=20, seed=seed)
        out["r_precision"] = [round(x, 4) for x in rep["r"]["mean"]]
        out["r_precision_ci95"] = [round(x, 4) for x in rep["r"]["ci95"]]
    return out


def duplicate_cap(data: MotionSet, batch: int = 96, seed: int = 0) -> list[float]:
    """R-precision top-1/2/3 of an oracle that knows each motion's text exactly but cannot tell
    apart motions whose first texts are the same string (it ranks them at random): what
    identical texts in a batch cap R-precision at."""
    rng = np.random.default_rng(seed)
    texts = [ts[0] for ts in data.texts]
    n = len(texts) // batch * batch
    hits = np.zeros(3)
    for _ in range(20):
        order = rng.permutation(len(texts))[:n]
        for b in range(0, n, batch):
            chunk = [texts[i] for i in order[b : b + batch]]
            for i, x in enumerate(chunk):
                same = sum(1 for y in chunk if y == x)  # the true one among `same` equal texts
                hits += [min(1.0, k / same) for k in (1, 2, 3)]
    return (hits / (20 * n)).round(4).tolist() if n else [float("nan")] * 3


def information_cap(kinds: list[str], hands: list[str], texts: list[str], batch: int = 96, seed: int = 0) -> list[float]:
    """R-precision top-1/2/3 of an oracle that knows each motion's kind and hand and nothing
    more: the library draws a clip's texts at random from its kind's pool, so beyond the kind
    and the hand a text names ("... with their left hands") a motion cannot tell its own text
    from the other texts of its kind. It ranks at random among the batch's texts of the
    motion's kind that name its hand or no hand."""
    def hand_of(t: str) -> str | None:
        words = t.replace(".", " ").replace(",", " ").split()
        return "right" if "right" in words else "left" if "left" in words else None

    rng = np.random.default_rng(seed)
    n = len(texts) // batch * batch
    hits, count = np.zeros(3), 0
    for _ in range(20):
        order = rng.permutation(len(texts))[:n]
        for b in range(0, n, batch):
            chunk = order[b : b + batch]
            for i in chunk:
                same = sum(1 for j in chunk if kinds[j] == kinds[i] and hand_of(texts[j]) in (None, hands[i]))
                hits += [min(1.0, k / same) for k in (1, 2, 3)]
                count += 1
    return (hits / count).round(4).tolist() if count else [float("nan")] * 3


# ---- training ----------------------------------------------------------------------------------


def _text_table(encoder, sets: list[MotionSet]) -> dict[str, torch.Tensor]:
    texts = sorted({t for s in sets for ts in s.texts for t in ts})
    emb = encoder.encode(texts).float()
    return dict(zip(texts, emb))


def train_evaluator(train: MotionSet, val: MotionSet, text_encoder, cfg: EvaluatorConfig = EvaluatorConfig(), steps: int = 3000,
                    batch: int = 128, lr: float = 3e-4, eval_every: int = 250, seed: int = 0, log=print,
                    progress: bool = False) -> tuple[TextMotionEvaluator, dict]:
    """Train on `train` (swapped copies included by the caller), keep the val-best snapshot.
    Returns the model and a history of val figures."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = TextMotionEvaluator(cfg)
    flat = train.feats.reshape(-1, FEATURES)
    model.feat_mean.copy_(torch.from_numpy(flat.mean(0)))
    model.feat_std.copy_(torch.from_numpy(flat.std(0) + 1e-3))
    table = _text_table(text_encoder, [train, val])
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, (s + 1) / 200) * 0.5 * (1 + math.cos(math.pi * min(s, steps) / steps)))
    feats = torch.from_numpy(train.feats)
    best, best_state, history = -1.0, None, []
    start = time.time()
    kind_texts = {}
    for ts, k in zip(val.texts, val.kinds):
        kind_texts.setdefault(k, set()).update(ts)
    kind_texts = {k: sorted(v) for k, v in kind_texts.items()}
    bar = tqdm(range(1, steps + 1), desc="evaluator train", unit="step", disable=not progress)
    log = bar.write if progress else log  # the val figures above the bar
    for step in bar:
        model.train()
        idx = rng.choice(len(train), size=min(batch, len(train)), replace=False)
        chosen = [train.texts[i][rng.integers(len(train.texts[i]))] for i in idx]
        text = torch.stack([table[t] for t in chosen])
        same = torch.tensor([[a == b for b in chosen] for a in chosen])
        loss = info_nce(model.encode_motion(feats[idx]), model.encode_text(text), same, model.logit_scale)
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        if step % eval_every == 0 or step == steps:
            fig = retrieval(Embedder(model, text_encoder), val, kind_texts, batch=min(96, len(val)))
            score = fig.get("r_precision", [0, 0, fig["kind_retrieval"]])[2]
            history.append({"step": step, "loss": round(loss.item(), 4), **fig, "seconds": round(time.time() - start)})
            log(f"step {step} loss {loss.item():.3f} val top-3 {score:.3f} kinds {fig['kind_retrieval']:.3f} ({time.time() - start:.0f} s)")
            if score > best:
                best, best_state = score, {k: v.detach().clone() for k, v in model.state_dict().items()}
                history[-1]["best"] = True
    model.load_state_dict(best_state)
    return model.eval(), {"history": history, "best_val_top3": best}


# ---- checkpoints -------------------------------------------------------------------------------


def save_evaluator(path, model: TextMotionEvaluator, meta: dict) -> None:
    tensors = {k: v.half() if v.is_floating_point() and not k.startswith("feat_") else v for k, v in model.state_dict().items()}
    checkpoint.save(path, tensors, dict(meta, kind=KIND, config=asdict(model.cfg)))


def load_evaluator(path) -> tuple[Embedder, dict]:
    """The evaluator of a checkpoint with its frozen text encoder."""
    from interagent.model.text import make_text_encoder

    tensors, meta = checkpoint.load(path, KIND, hint="interagent evaluator train")
    try:
        cfg = EvaluatorConfig(**meta["config"])
    except TypeError as err:
        raise checkpoint.CheckpointError(f"checkpoint {path} has an evaluator config this version does not know ({err})") from err
    model = TextMotionEvaluator(cfg)
    model.load_state_dict({k: v.float() for k, v in tensors.items()})
    return Embedder(model, make_text_encoder(cfg.text_encoder)), meta


# ---- the whole recipe --------------------------------------------------------------------------


def kind_texts_of(lib) -> dict[str, list[str]]:
    """Every training phrasing of every kind, as the library's clips carry them."""
    out: dict[str, set] = {}
    for cid in lib.clip_ids():
        clip = lib.get(cid)
        out.setdefault(clip.kind, set()).update(clip.texts)
    return {k: sorted(v) for k, v in sorted(out.items())}


def fit(lib, rollouts_dir=None, steps: int = 3000, batch: int = 128, seed: int = 0, log=print, progress: bool = False) -> tuple[TextMotionEvaluator, dict]:
    """Train the evaluator on the library's train clips and, with `rollouts_dir`, the tracker's
    rollouts of them (each also with the agents swapped); choose on the val clips; measure on
    the test clips and the rollouts of the test clips. Returns the model and its metadata."""
    from interagent.model.data import Rollouts
    from interagent.model.text import make_text_encoder

    cfg = EvaluatorConfig()
    encoder = make_text_encoder(cfg.text_encoder)
    items = library_items(lib, "train")
    sources = {"library_train_clips": len(items)}
    roll_test = None
    if rollouts_dir is not None:
        r_train = rollout_items(Rollouts.load(rollouts_dir, split="train"))
        sources["rollouts_train"] = len(r_train)
        items += r_train
        roll_test = MotionSet.from_positions(rollout_items(Rollouts.load(rollouts_dir, split="test")))
    train = MotionSet.from_positions(items) + MotionSet.from_positions(items, swap=True)
    val = MotionSet.from_positions(library_items(lib, "val"))
    test = MotionSet.from_positions(library_items(lib, "test"))
    log(f"training on {len(train)} motions (swapped copies included), choosing on {len(val)} val clips")
    start = time.time()
    model, info = train_evaluator(train, val, encoder, cfg, steps=steps, batch=batch, seed=seed, log=log, progress=progress)
    kinds = kind_texts_of(lib)
    emb = Embedder(model, encoder)
    quality = {"test_clips": retrieval(emb, test, kinds), "test_clips_duplicate_cap": duplicate_cap(test)}
    if roll_test is not None:
        quality["test_rollouts"] = retrieval(emb, roll_test, kinds)
    meta = {"data": {"motions": lib.manifest["version"], "rollouts": str(rollouts_dir) if rollouts_dir else None, **sources},
            "steps": steps, "batch": batch, "seed": seed, "train_seconds": round(time.time() - start), "selection": "best val R-precision top-3",
            "val_history": info["history"], "quality": quality}  # fmt: skip
    return model, meta
