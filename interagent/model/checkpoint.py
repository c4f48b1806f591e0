"""Inter-DiT checkpoints: what a run's state or a shipped model holds (the weights, their
moving average, the normalisers, the model config in the metadata), loading one, shipping a
run (`dit export`), and what a resumed or warm-started run takes from its checkpoint.

A run's state (`runs/<run>/last.safetensors`) also holds the optimiser; a shipped model
(`checkpoints/inter_dit_<variant>.safetensors`) holds one set of weights, maybe in float16,
under the same names as a run's raw weights.
"""

from __future__ import annotations

import json
import threading
from dataclasses import asdict, replace
from pathlib import Path

import torch

from interagent import checkpoint
from interagent.checkpoint import EMA, MODEL, NORM
from interagent.features import Normalizer
from interagent.model.config import InterDiTConfig
from interagent.model.inter_dit import InterDiT

KIND = "inter_dit"
"""The kind an Inter-DiT checkpoint's metadata names."""
HINT = "interagent dit train"
"""How to make an Inter-DiT checkpoint (named when one is missing)."""
MODALITIES = ("p", "e", "a")
"""The normalised streams: proprioception, exteroception, actions."""
OPTIONAL_NORMS = ("dp",)
"""Normalisers only some configs have: "dp", the window's residual states (config `state`)."""
SAMPLING = ("guidance", "guidance_rescale", "guidance_interval", "sample_steps", "sample_last_level", "onset_s", "onset_steps", "onset_guidance", "lead_in_s")
"""The model config's sampling defaults: a warm start may differ in these, not in the model."""


def load(path: str | Path) -> tuple[dict[str, torch.Tensor], dict]:
    """The tensors and metadata of an Inter-DiT checkpoint (a run's state or a shipped model)."""
    return checkpoint.load(path, KIND, hint=HINT)


def inter_dit_tensors(weights: dict, norms: dict[str, Normalizer], ema: dict | None = None) -> dict[str, torch.Tensor]:
    """A checkpoint's tensors: the model's weights (a state dict), their moving average if
    kept, and the normalisers."""
    out = checkpoint.prefixed(MODEL, weights)
    if ema is not None:
        out |= checkpoint.prefixed(EMA, ema)
    for k, n in norms.items():
        out[f"{NORM}{k}.mean"], out[f"{NORM}{k}.std"] = torch.from_numpy(n.mean), torch.from_numpy(n.std)
    return out


def weights_of(tensors: dict) -> dict[str, torch.Tensor]:
    """The model weights stored in an Inter-DiT checkpoint, as float32 (shipped ones are half)."""
    return checkpoint.unprefixed(MODEL, tensors, as_float=True)


def ema_of(tensors: dict, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The moving average of the weights stored in a run's state, as copies; a weight it has no
    average of (a run saved without one) starts from `state`'s."""
    return {k: tensors.get(f"{EMA}{k}", v).detach().clone() for k, v in state.items()}


LEGACY = {"action": "absolute", "text_embed": "linear", "clock_s": 0.0}
"""What a checkpoint written before a model setting existed was trained with."""


def normalizers_of(tensors: dict) -> dict[str, Normalizer]:
    """The normalisers stored in an Inter-DiT checkpoint."""
    keys = [*MODALITIES, *(k for k in OPTIONAL_NORMS if f"{NORM}{k}.mean" in tensors)]
    return {k: Normalizer(tensors[f"{NORM}{k}.mean"].float().numpy(), tensors[f"{NORM}{k}.std"].float().numpy()) for k in keys}


def saved_config(meta: dict) -> InterDiTConfig:
    """The model config a checkpoint was written with; a setting it lacks takes the value of
    the time before the setting existed (absolute PD targets, a linear text embedder, no clock)."""
    return InterDiTConfig(**{**LEGACY, **meta["model_config"]})


def load_inter_dit(path: str | Path) -> tuple[InterDiT, dict[str, Normalizer], dict]:
    """A trained Inter-DiT, its normalisers and metadata (for the controllers and the studio)."""
    tensors, meta = load(path)
    model = InterDiT(saved_config(meta))
    model.load_state_dict(weights_of(tensors))
    return model.eval(), normalizers_of(tensors), meta


# ---- resuming and warm starts ------------------------------------------------------------------


def check_resumable(meta: dict, model_cfg: InterDiTConfig, run_dir: str | Path) -> None:
    """Refuse to resume a run's state of another model config."""
    if saved_config(meta) != model_cfg:
        raise checkpoint.CheckpointError(f"{run_dir} holds a different model config; use a new --run folder")


def check_warm_start(meta: dict, model_cfg: InterDiTConfig, path: str | Path) -> None:
    """Refuse a warm start from a checkpoint of another model, naming the settings that differ
    (the sampling defaults may differ)."""
    keep = (*SAMPLING, "agent_roles") if model_cfg.agent_roles else SAMPLING  # a model without roles may start one with them
    theirs, ours = (replace(c, **{k: getattr(model_cfg, k) for k in keep}) for c in (saved_config(meta), model_cfg))
    if theirs != ours:
        diff = ", ".join(f"{k}={getattr(theirs, k)!r}" for k in asdict(ours) if getattr(theirs, k) != getattr(ours, k))
        raise checkpoint.CheckpointError(f"{path} holds another model ({diff}); start from a checkpoint of this variant")


def run_settings(run_dir: str | Path, model_cfg: InterDiTConfig, given: dict, defaults: dict) -> tuple[InterDiTConfig, dict]:
    """The model config and training settings of a run: a run folder that holds a state is
    resumed with its own model config, and each setting of `given` left None takes the run's
    own value; a new run warm-started from `given["init"]` takes that checkpoint's model
    config and its variant's name (`model`: a fig1 fine-tune is a fig1 run, whatever the
    command line's variant). Other settings left None take `defaults` (the TrainConfig's)."""
    last = Path(run_dir) / "last.safetensors"
    resuming = last.is_file()
    source = last if resuming else given.get("init")
    saved, given = {}, dict(given)
    if source:
        meta = load(source)[1]
        model_cfg = saved_config(meta)
        train = meta.get("train_config", {})
        saved = train if resuming else {}
        if train.get("model"):
            given["model"] = train["model"]
    return model_cfg, {k: v if v is not None else saved.get(k, defaults[k]) for k, v in given.items()}


# ---- shipping ----------------------------------------------------------------------------------


def export_inter_dit(run: str | Path, out: str | Path, half: bool = False, weights: str = "ema", quality: str | Path | None = None,
                     guidance: float | None = None, rescale: float | None = None, guidance_interval=None, steps: int | None = None,
                     last_level: float | None = None, follow_share: float | None = None, average: list | None = None,
                     average_share: float | None = None, onset: tuple | None = None, lead_in: float | None = None) -> dict:  # fmt: skip
    """Ship a run: the model's weights (`weights` "ema": their moving average, "raw": the last
    ones; float16 with `half`) and normalisers, no optimiser, with the run's metadata, the
    measured figures of the JSON file `quality` if given, and the sampling defaults the model
    ships with (guidance scale, rescale, interval, DDIM steps and the last one's noise level,
    the blended execution's follow share, the onset's (seconds, steps, guidance), the lead-in's seconds, any of
    them None; else the run's). `run` is a run folder (its last state), one of its checkpoint files, or a
    shipped checkpoint (exported again with other sampling defaults or figures: the same
    weights, its source run kept). With `average` (checkpoints of the same model and
    normalisers: snapshots, or fine-tunes of one start), the weights are a weighted mean of
    `run`'s and theirs, theirs together weighing `average_share` (default: all alike), as in
    WiSE-FT (Wortsman et al. 2022, the mean of a model and its fine-tune) and model soups."""
    from interagent.model.data import collection_info

    source = Path(run) if Path(run).is_file() else Path(run) / "last.safetensors"
    tensors, meta = load(source)
    shipped = "source_run" in meta  # a shipped checkpoint exported again: its weights, and where they came from, stay
    shipped_weights = _weights_to_ship(tensors, meta, weights, source)
    if average_share is not None and not average:
        raise ValueError("an average share needs checkpoints to average with (--average)")
    averaged = []
    if average:
        shipped_weights, averaged = _averaged(shipped_weights, tensors, meta, source, average, average_share, weights)
    keep = {k: v.half() if half and v.is_floating_point() else v for k, v in shipped_weights.items()}
    keep |= {k: v for k, v in tensors.items() if k.startswith(NORM)}
    figures = json.loads(Path(quality).read_text()) if quality else {}
    data = meta.get("data") or {}
    if data.get("rollouts") and "collection" not in data:  # runs started before the data info held it
        meta = dict(meta, data=dict(data, collection=collection_info(data["rollouts"])))
    sampling = {"guidance": guidance, "guidance_rescale": rescale, "guidance_interval": guidance_interval, "sample_steps": steps,
                "sample_last_level": last_level, "follow_share": follow_share, "lead_in_s": lead_in,
                **dict(zip(("onset_s", "onset_steps", "onset_guidance"), onset or (None, None, None)))}
    meta = dict(meta, model_config=dict(meta["model_config"], **{k: v for k, v in sampling.items() if v is not None}))
    provenance = {k: meta[k] for k in ("source_run", "weights")} if shipped else {"source_run": str(run), "weights": weights}
    if averaged:  # a new average's ingredients; a shipped average exported again keeps its own
        provenance["averaged_with"] = averaged
    checkpoint.save(out, keep, dict({k: v for k, v in meta.items() if k != "history_tail"}, quality=figures, **provenance))
    return {"out": out, "bytes": Path(out).stat().st_size, "step": meta["step"], "dtype": str(torch.float16 if half else torch.float32),
            **({"averaged_with": averaged} if averaged else {})}  # fmt: skip


def _weights_to_ship(tensors: dict, meta: dict, weights: str, source: Path) -> dict[str, torch.Tensor]:
    """A checkpoint's weights as a shipped model names them: a run state's moving average
    (`weights` "ema") or last weights ("raw"); a shipped model's own."""
    prefix = EMA if weights == "ema" and "source_run" not in meta else MODEL
    if not any(k.startswith(prefix) for k in tensors):
        raise checkpoint.CheckpointError(f"{source} holds no {weights} weights (a run trained with ema 0); use --weights raw")
    return checkpoint.prefixed(MODEL, checkpoint.unprefixed(prefix, tensors))


def _averaged(own: dict, tensors: dict, meta: dict, source: Path, average: list, share: float | None, weights: str) -> tuple[dict, list]:
    """`own` weights averaged with those of the checkpoints `average` (`export_inter_dit`),
    and what the metadata records of each: refused, naming the file, where one holds another
    model or other normalisers (its weights would then read other inputs)."""
    share = len(average) / (len(average) + 1) if share is None else share
    if not 0 < share < 1:
        raise ValueError(f"the share of the averaged checkpoints must lie strictly between 0 and 1, got {share}")
    states, record = [own], []
    for path in average:
        theirs, their_meta = load(path)
        check_warm_start(their_meta, saved_config(meta), path)
        if any(k.startswith(NORM) and not torch.equal(v, theirs.get(k, torch.empty(0))) for k, v in tensors.items()):
            raise checkpoint.CheckpointError(f"{path} holds other normalisers than {source}; average fine-tunes of one start only")
        states.append(_weights_to_ship(theirs, their_meta, weights, Path(path)))
        record.append({"checkpoint": str(path), "step": their_meta.get("step"), "source_run": their_meta.get("source_run", str(path)),
                       "share": round(share / len(average), 6)})  # fmt: skip
    mean = checkpoint.weighted_mean(states, [1 - share, *[share / len(average)] * len(average)], what="checkpoint")
    return mean, record


# ---- loaded once -------------------------------------------------------------------------------


class LoadedModels:
    """Inter-DiT checkpoints and their text encoders, each loaded once and kept (thread-safe):
    what the controllers of one checkpoint share. `models` / `encoders` / `lock` let a caller
    keep them in its own dicts."""

    def __init__(self, models: dict | None = None, encoders: dict | None = None, lock=None):
        self.models = {} if models is None else models
        self.encoders = {} if encoders is None else encoders
        self.lock = lock if lock is not None else threading.Lock()

    def get(self, path: str | Path, progress=None) -> tuple[InterDiT, dict[str, Normalizer], dict, object]:
        """The model, normalisers, metadata and text encoder of the checkpoint at `path`;
        `progress(fraction, text)` hears of what is loaded."""
        from interagent.model.text import make_text_encoder

        progress = progress or (lambda fraction, text: None)
        key = str(path)
        with self.lock:
            if key not in self.models:
                progress(0.2, f"loading {checkpoint_name(path)} weights")
                self.models[key] = load_inter_dit(path)
            model, norms, meta = self.models[key]
            name = model.cfg.text_encoder
            if name not in self.encoders:
                progress(0.6, f"loading the {name} text encoder")
                self.encoders[name] = make_text_encoder(name)
        return model, norms, meta, self.encoders[name]


def checkpoint_name(path: str | Path) -> str:
    """How a checkpoint is named to the user: its variant for a shipped one
    (`inter_dit_<variant>.safetensors`), else its file name's stem."""
    return Path(path).stem.removeprefix("inter_dit_")
