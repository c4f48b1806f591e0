"""The tracking policy: its network (one Gaussian actor and a critic over normalised
observations, shared by both agents), and its checkpoints: loading one, shipping a run's
policy (`track export`) and averaging a run's snapshots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from interagent import checkpoint
from interagent.sim import constants as C
from interagent.tracking.env import OBS_DIM, EnvConfig

KIND = "tracker"
"""The kind a tracker checkpoint's metadata names."""
HINT = "interagent track train"
"""How to make a tracker checkpoint (named when one is missing)."""


class RunningNorm(nn.Module):
    """Running mean and variance of the observations (Chan et al. parallel update)."""

    def __init__(self, dim: int, clip: float = 10.0):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.tensor(1e-4))
        self.clip = clip

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1])
        b_mean, b_var, b_count = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta, total = b_mean - self.mean, self.count + b_count
        self.mean += delta * b_count / total
        self.var = (self.var * self.count + b_var * b_count + delta**2 * self.count * b_count / total) / total
        self.count = total

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / torch.sqrt(self.var + 1e-8)).clamp(-self.clip, self.clip)


def _mlp(sizes: list[int], out_gain: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        lin = nn.Linear(sizes[i], sizes[i + 1])
        last = i == len(sizes) - 2
        nn.init.orthogonal_(lin.weight, out_gain if last else np.sqrt(2))
        nn.init.zeros_(lin.bias)
        layers += [lin] if last else [lin, nn.ELU()]
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """a = pi(s_t, s_ref_{t+1}): the observation holds both (see env.py)."""

    def __init__(self, obs_dim: int = OBS_DIM, act_dim: int = C.N_DOF, hidden=(512, 256), init_log_std: float = -1.8):
        super().__init__()
        self.norm = RunningNorm(obs_dim)
        self.actor = _mlp([obs_dim, *hidden, act_dim], 0.01)
        self.critic = _mlp([obs_dim, *hidden, 1], 1.0)
        self.log_std = nn.Parameter(torch.full((act_dim,), init_log_std))

    def dist(self, obs: torch.Tensor) -> torch.distributions.Normal:
        mean = self.actor(self.norm(obs))
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(self.norm(obs)).squeeze(-1)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        if deterministic:  # the mean alone: building the distribution costs more than the MLP on a few rows
            return self.actor(self.norm(obs))
        return self.dist(obs).sample()


POLICY_TENSORS = tuple(checkpoint.MODEL + k for k in ("actor.", "norm.", "log_std"))
"""What a shipped policy keeps of a run's state: no critic, no optimiser."""


def average_policies(states: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The mean, tensor by tensor, of the policies of several snapshots of one run: actor
    weights, action spread and observation statistics (stochastic weight averaging, Izmailov
    et al. 2018: the snapshots of one run stay near one another, so their mean is a policy
    too, often a steadier one). The observation count is the first one's."""
    policies = [{k: v for k, v in s.items() if k.startswith(POLICY_TENSORS)} for s in states]
    out = checkpoint.weighted_mean(policies, what="snapshot", holds="a policy")
    count = checkpoint.MODEL + "norm.count"
    out[count] = policies[0][count]
    return out


def load_tracker(path: str | Path) -> tuple[ActorCritic, EnvConfig, dict]:
    """The tracking policy, its env config and metadata from a checkpoint written by the
    trainer or `track export` (the critic may be missing)."""
    from dataclasses import fields

    tensors, meta = checkpoint.load(path, KIND, hint=HINT)
    cfg = meta["config"]
    model = ActorCritic(hidden=tuple(cfg["hidden"]))
    missing = model.load_state_dict(checkpoint.unprefixed(checkpoint.MODEL, tensors, as_float=True), strict=False).missing_keys
    if [k for k in missing if not k.startswith("critic.")]:
        raise checkpoint.CheckpointError(f"checkpoint {path} lacks {missing[:3]}...")
    env_cfg = {f.name: cfg["env"][f.name] for f in fields(EnvConfig) if f.name in cfg["env"] and f.name != "reward"}
    return model.eval(), EnvConfig(**env_cfg), meta


def export_tracker(run: str | Path, out: str | Path, quality: str | Path | None = None, average: list | None = None) -> dict:
    """Ship a run: the policy (actor, observation statistics, action spread) without the critic
    and optimiser, with the metadata of the run and, if given, the measured figures of the JSON
    file `quality`. `run` is a run folder (its last state) or one state file (a snapshot); with
    `average`, the policy is the mean of its weights and those of these snapshots of the same
    run (`average_policies`)."""
    source = Path(run) / "last.safetensors" if Path(run).is_dir() else Path(run)
    tensors, meta = checkpoint.load(source, KIND, hint=HINT)
    keep = {k: v for k, v in tensors.items() if k.startswith(POLICY_TENSORS)}
    if average:
        keep = average_policies([keep, *(checkpoint.load(p, KIND)[0] for p in average)])
    figures = json.loads(Path(quality).read_text()) if quality else {}
    out_meta = {k: meta[k] for k in ("kind", "config", "data_version", "iteration", "env_steps", "lr", "warm_start_from") if k in meta}
    out_meta.update(clip_ids=meta["clip_ids"], quality=figures, source_run=str(run))
    if average:
        out_meta["averaged_with"] = [str(p) for p in average]
    checkpoint.save(out, keep, out_meta)
    return {"out": out, "bytes": Path(out).stat().st_size, "env_steps": meta["env_steps"], "iteration": meta["iteration"]}
