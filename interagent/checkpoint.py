"""Checkpoints as safetensors (tensors only: loading never runs pickled code) plus a JSON
metadata file beside them (config, data version, steps, measured quality)."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt, or made for something else."""


MODEL, NORM, EMA = "model.", "norm.", "ema."
"""Prefixes of a checkpoint's tensor names: the model's weights, its input and output
normalisers, and the moving average of its weights (Inter-DiT runs)."""


def prefixed(prefix: str, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """`state`'s tensors named under `prefix` (a state dict as checkpoint tensors)."""
    return {f"{prefix}{k}": v for k, v in state.items()}


def unprefixed(prefix: str, tensors: dict[str, torch.Tensor], as_float: bool = False) -> dict[str, torch.Tensor]:
    """The tensors named under `prefix`, without it (float32 with `as_float`: shipped weights
    may be half precision)."""
    return {k[len(prefix) :]: v.float() if as_float else v for k, v in tensors.items() if k.startswith(prefix)}


def file_hash(path: str | Path, chars: int = 16) -> str:
    """The first `chars` hex digits of the file's SHA-256."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:chars]


def checkpoint_hash(path: str | Path, chars: int = 16) -> str:
    """The first `chars` hex digits of the SHA-256 of a checkpoint's weights and its metadata
    file (where a model's sampling settings live: a re-export with another guidance is another
    checkpoint)."""
    path = Path(path)
    meta = path.with_suffix(".json")
    return hashlib.sha256(path.read_bytes() + (meta.read_bytes() if meta.is_file() else b"")).hexdigest()[:chars]


def save(path: str | Path, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    """Write `path` (.safetensors) and `path` with .json, each atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(tmp))
    os.chmod(tmp, 0o644)  # safetensors writes its file readable by its owner only; a checkpoint is for everyone who runs the studio
    os.replace(tmp, path)
    meta_path = path.with_suffix(".json")
    tmp = meta_path.with_name(meta_path.name + ".tmp")
    tmp.write_text(json.dumps(meta, indent=1))
    os.replace(tmp, meta_path)


def weighted_mean(states: list[dict[str, torch.Tensor]], weights: list[float] | None = None, what: str = "checkpoint",
                  holds: str = "a model") -> dict[str, torch.Tensor]:
    """The mean, tensor by tensor, of state dicts with the same names and shapes, weighted by
    `weights` (which must sum to 1; uniform when None), computed in float32 and stored in the
    first state's dtypes. An error names the first state unlike the first by `what`, its index
    in the list, and what it `holds`."""
    weights = [1 / len(states)] * len(states) if weights is None else list(weights)
    if len(weights) != len(states) or any(not 0 <= w <= 1 for w in weights) or abs(sum(weights) - 1) > 1e-6:
        raise ValueError(f"the weights of an average must be shares in [0, 1] summing to 1, one per {what}, got {weights}")
    first = states[0]
    for i, s in enumerate(states[1:], 1):
        if s.keys() != first.keys() or any(s[k].shape != first[k].shape for k in s):
            raise CheckpointError(f"{what} {i} of the average holds {holds} of another shape")
    return {k: sum(w * s[k].float() for w, s in zip(weights, states)).to(first[k].dtype) for k in first}


def read_kind(path: str | Path) -> str | None:
    """What a checkpoint holds, from its metadata file (None where it has none or it is unreadable)."""
    try:
        return json.loads(Path(path).with_suffix(".json").read_text()).get("kind")
    except (OSError, json.JSONDecodeError, AttributeError):
        return None


def load(path: str | Path, kind: str, hint: str = "") -> tuple[dict[str, torch.Tensor], dict]:
    """Read a checkpoint written by `save` whose metadata says `kind`; errors name the file and
    say how to make one (`hint`)."""
    path = Path(path)
    meta_path = path.with_suffix(".json")
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}" + (f"; make it with `{hint}`" if hint else ""))
    if not meta_path.is_file():
        raise CheckpointError(f"checkpoint {path} has no metadata file {meta_path.name}")
    try:
        meta = json.loads(meta_path.read_text())
        tensors = load_file(str(path))
    except (json.JSONDecodeError, SafetensorError, OSError) as err:
        raise CheckpointError(f"checkpoint {path} is corrupt ({err})") from err
    if meta.get("kind") != kind:
        raise CheckpointError(f"checkpoint {path} holds a {meta.get('kind')!r}, not a {kind!r}")
    return tensors, meta


def optimizer_tensors(opt: torch.optim.Optimizer, prefix: str = "opt.") -> dict[str, torch.Tensor]:
    """An optimiser's per-parameter state as flat tensors (steps become 0-d tensors)."""
    out = {}
    for i, state in opt.state_dict()["state"].items():
        for k, v in state.items():
            out[f"{prefix}{i}.{k}"] = v if torch.is_tensor(v) else torch.tensor(v)
    return out


def load_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], prefix: str = "opt.") -> None:
    """Inverse of `optimizer_tensors`."""
    state = opt.state_dict()
    for i in (i for group in state["param_groups"] for i in group["params"]):
        keys = [k for k in tensors if k.startswith(f"{prefix}{i}.")]
        if keys:
            state["state"][i] = {k[len(f"{prefix}{i}.") :]: tensors[k] for k in keys}
    opt.load_state_dict(state)
