"""PPO for the interaction tracking policy, written to be read top to bottom (after CleanRL's
ppo_continuous_action, but importable and resumable).

One Gaussian policy and one value function (policy.ActorCritic) serve both agents: every env step gives two
samples. Observations are normalised with running statistics, advantages per minibatch.
GAE bootstraps through time-limit truncations (the value of the last observation) but not
through terminations (falls).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from interagent import checkpoint
from interagent.tracking.env import EnvConfig, TrackingEnv
from interagent.tracking.policy import HINT, KIND, ActorCritic


@dataclass
class PPOConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    horizon: int = 32
    """Env steps per rollout (each env gives 2 samples per step)."""
    epochs: int = 3
    """Passes over each rollout."""
    minibatches: int = 2
    lr: float = 2e-4
    """Learning rate. Measured on 34 train clips from their first frame (zero-residual policy:
    38% tracked): 2e-4 with 3 x 2 minibatches reached 65% after 1.5M env steps, 3e-5 with
    5 x 4 minibatches 50% after 0.9M."""
    target_kl: float | None = None
    """If set, an rl_games-style adaptive learning rate: divided by 1.5 when a minibatch's KL
    to the old policy exceeds twice this, multiplied by 1.5 below half of it (1e-5 .. 1e-3)."""
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    vf_coef: float = 1.0
    ent_coef: float = 0.0
    max_grad_norm: float = 1.0
    init_log_std: float = -1.8
    """Initial log standard deviation of the actions (units of action_scale)."""
    hidden: tuple[int, ...] = (512, 256)
    total_env_steps: int = 20_000_000
    save_every: int = 25
    """Iterations between checkpoints."""
    snapshot_every: int = 0
    """If set, iterations between snapshots: the full state also kept as
    `snapshots/<env steps>.safetensors`, to choose among on val or to average."""
    seed: int = 0


def gae(rewards, values, next_values, terminated, done, gamma: float, lam: float) -> torch.Tensor:
    """Generalised advantage estimation over a rollout, all (T, ...).

    next_values[t] is V(s_{t+1}) for the transition at t, taken before any reset (so a
    truncated episode bootstraps from its last state); `terminated` zeroes it; `done` (either
    end) cuts the recursion between episodes."""
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(rewards.shape[0])):
        delta = rewards[t] + gamma * next_values[t] * (1 - terminated[t]) - values[t]
        last = delta + gamma * lam * (1 - done[t]) * last
        adv[t] = last
    return adv


def ppo_loss(model: ActorCritic, obs, actions, old_logp, advantages, returns, cfg: PPOConfig,
             critic_only: bool = False) -> tuple[torch.Tensor, dict]:  # fmt: skip
    """Clipped surrogate + value loss - entropy bonus, with normalised advantages; with
    `critic_only` the value loss alone (the surrogate and entropy still reported)."""
    d = model.dist(obs)
    logp = d.log_prob(actions).sum(-1)
    ratio = (logp - old_logp).exp()
    adv = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    policy = -torch.min(ratio * adv, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * adv).mean()
    value = 0.5 * (model.value(obs) - returns).pow(2).mean()
    entropy = d.entropy().sum(-1).mean()
    loss = cfg.vf_coef * value if critic_only else policy + cfg.vf_coef * value - cfg.ent_coef * entropy
    with torch.no_grad():
        kl = ((ratio - 1) - (logp - old_logp)).mean().item()
    stats = {"losses/policy": policy.item(), "losses/value": value.item(), "losses/entropy": entropy.item(),
             "losses/clip_frac": ((ratio - 1).abs() > cfg.clip).float().mean().item(), "losses/approx_kl": kl}  # fmt: skip
    return loss, stats


class Trainer:
    """Owns the env, the model and the optimiser; `run` trains until the step budget, saving
    `run_dir/last.safetensors` every `save_every` iterations (and, with `snapshot_every`, a
    copy under `run_dir/snapshots/`); a new Trainer on the same run_dir resumes from it."""

    def __init__(self, bank, cfg: PPOConfig, run_dir: str | Path, data_version: str = ""):
        self.cfg, self.run_dir, self.data_version = cfg, Path(run_dir), data_version
        torch.manual_seed(cfg.seed)
        self.env = TrackingEnv(bank, cfg.env, seed=cfg.seed)
        self.model = ActorCritic(hidden=cfg.hidden, init_log_std=cfg.init_log_std)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=cfg.lr, eps=1e-5)
        self.iteration, self.env_steps = 0, 0
        self.lr = cfg.lr
        self.history: list[dict] = []
        self.warm_start_from: dict | None = None  # the policy a warm-started run began from
        self.critic_until = 0
        """Iterations below this update the value function only (`critic_warmup`)."""
        if (self.run_dir / "last.safetensors").is_file():
            self._resume()

    # ---- checkpoints ---------------------------------------------------------------------
    def state(self) -> tuple[dict, dict]:
        tensors = checkpoint.prefixed(checkpoint.MODEL, self.model.state_dict()) | checkpoint.optimizer_tensors(self.opt)
        tensors["env.fail_rate"] = torch.from_numpy(self.env.fail_rate)
        meta = {
            "kind": KIND, "config": jsonable(asdict(self.cfg)), "data_version": self.data_version,
            "iteration": self.iteration, "env_steps": self.env_steps, "lr": self.lr, "clip_ids": self.env.bank.clip_ids,
            "rng": jsonable(self.env.rng.bit_generator.state), "history_tail": self.history[-20:],
            "warm_start_from": self.warm_start_from,
        }  # fmt: skip
        return tensors, meta

    def warm_start(self, path: str | Path, other_library: bool = False) -> None:
        """Start a new run from a shipped policy (actor, observation statistics, action spread;
        the critic learns afresh), or from a run's full state (`last.safetensors`: its critic
        and, for the clips the two share by id, its curriculum too). The clips may differ (a
        run on some kinds only starts from a policy of all of them); a policy of another motion
        library version is refused unless `other_library` (fine-tuning a policy onto a new
        library: its inputs are the same)."""
        tensors, meta = checkpoint.load(path, KIND, hint=HINT)
        version = meta.get("data_version")
        if not other_library and self.data_version and version != self.data_version:
            raise checkpoint.CheckpointError(f"{path} was trained on motion library {version!r}, this run uses {self.data_version!r}"
                                             " (--init-other-library fine-tunes it onto this one)")  # fmt: skip
        self.model.load_state_dict(checkpoint.unprefixed(checkpoint.MODEL, tensors, as_float=True), strict=False)
        if "env.fail_rate" in tensors:  # a run's full state: its curriculum carries over, clip by clip
            rates = dict(zip(meta["clip_ids"], tensors["env.fail_rate"].double().numpy()))
            self.env.fail_rate[:] = [rates.get(c, r) for c, r in zip(self.env.bank.clip_ids, self.env.fail_rate)]
        self.env_steps = int(meta.get("env_steps", 0))  # the policy's experience, for the logs
        self.warm_start_from = {"path": str(path), "env_steps": self.env_steps, "clips": len(meta.get("clip_ids", [])),
                                "before": meta.get("warm_start_from")}  # fmt: skip
        if version != self.data_version:
            self.warm_start_from["data_version"] = version

    def critic_warmup(self, iterations: int) -> None:
        """Update only the value function for the next `iterations` iterations: the policy,
        its action spread and its optimiser state stay as they are. After a change of task
        (shoves added to a trained tracker) the old critic's errors would otherwise steer full
        sized policy updates."""
        self.critic_until = self.iteration + iterations

    def set_lr(self, lr: float) -> None:
        self.lr = lr
        for group in self.opt.param_groups:
            group["lr"] = lr

    def save(self, path: Path | None = None) -> Path:
        path = path or self.run_dir / "last.safetensors"
        tensors, meta = self.state()
        checkpoint.save(path, tensors, meta)
        return path

    def _resume(self) -> None:
        tensors, meta = checkpoint.load(self.run_dir / "last.safetensors", KIND)
        if meta["clip_ids"] != self.env.bank.clip_ids:
            raise checkpoint.CheckpointError(f"checkpoint in {self.run_dir} was trained on other clips (data version {meta.get('data_version')!r}); use a new --run folder")
        self.model.load_state_dict(checkpoint.unprefixed(checkpoint.MODEL, tensors))
        checkpoint.load_optimizer(self.opt, tensors)
        self.env.fail_rate[:] = tensors["env.fail_rate"].numpy()
        self.env.rng.bit_generator.state = meta["rng"]
        self.iteration, self.env_steps = meta["iteration"], meta["env_steps"]
        self.set_lr(meta.get("lr", self.cfg.lr))
        self.history = list(meta.get("history_tail", []))
        self.warm_start_from = meta.get("warm_start_from")

    # ---- training ------------------------------------------------------------------------
    def collect(self) -> dict[str, torch.Tensor]:
        env, model, T = self.env, self.model, self.cfg.horizon
        n = env.cfg.num_envs
        obs = env.observe() if not hasattr(self, "_obs") else self._obs
        buf = {k: [] for k in ("obs", "actions", "logp", "values", "rewards", "next_values", "terminated", "done")}
        infos = []
        for _ in range(T):
            with torch.no_grad():
                d = model.dist(obs)
                action = d.sample()
                logp = d.log_prob(action).sum(-1)
                value = model.value(obs)
            next_obs, reward, terminated, truncated, info = env.step(action.numpy())
            with torch.no_grad():
                boot = next_obs.clone()
                if "final_obs" in info:  # truncated episodes bootstrap from their last observation
                    boot[info["trunc_ids"]] = info["final_obs"]
                next_value = model.value(boot)
            done = terminated | truncated
            for k, v in (("obs", obs), ("actions", action), ("logp", logp), ("values", value), ("rewards", reward),
                         ("next_values", next_value)):  # fmt: skip
                buf[k].append(v)
            buf["terminated"].append(torch.from_numpy(np.repeat(terminated[:, None], 2, 1)).float())
            buf["done"].append(torch.from_numpy(np.repeat(done[:, None], 2, 1)).float())
            infos.append(info)
            obs = next_obs
        self._obs = obs
        self.env_steps += T * n
        out = {k: torch.stack(v) for k, v in buf.items()}
        out["infos"] = infos
        return out

    def update(self, roll: dict) -> dict:
        cfg, model = self.cfg, self.model
        adv = gae(roll["rewards"], roll["values"], roll["next_values"], roll["terminated"], roll["done"], cfg.gamma, cfg.gae_lambda)
        returns = adv + roll["values"]
        flat = lambda x: x.reshape(-1, *x.shape[3:])  # noqa: E731  (T, N, 2, ...) -> (T*N*2, ...)
        obs, actions, logp, adv, returns = map(flat, (roll["obs"], roll["actions"], roll["logp"], adv, returns))
        stats: dict[str, float] = {}
        critic_only = self.iteration < self.critic_until
        policy_params = [*model.actor.parameters(), model.log_std]
        size = obs.shape[0] // cfg.minibatches
        for _ in range(cfg.epochs):
            perm = torch.randperm(obs.shape[0])
            for k in range(cfg.minibatches):
                idx = perm[k * size : (k + 1) * size]
                loss, s = ppo_loss(model, obs[idx], actions[idx], logp[idx], adv[idx], returns[idx], cfg, critic_only)
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                # Clip the two networks apart: early value errors are large, and one joint
                # norm would let them shrink the policy's gradient to nothing.
                nn.utils.clip_grad_norm_(policy_params, cfg.max_grad_norm)
                nn.utils.clip_grad_norm_(model.critic.parameters(), cfg.max_grad_norm)
                if critic_only:  # no gradient: Adam leaves the policy (and its moments) alone
                    for p in policy_params:
                        p.grad = None
                self.opt.step()
                if cfg.target_kl is not None and not critic_only:  # a held policy's zero KL says nothing about the step size
                    if s["losses/approx_kl"] > 2 * cfg.target_kl:
                        self.set_lr(max(self.lr / 1.5, 1e-5))
                    elif s["losses/approx_kl"] < cfg.target_kl / 2:
                        self.set_lr(min(self.lr * 1.5, 1e-3))
                for key, v in s.items():
                    stats[key] = stats.get(key, 0.0) + v / (cfg.epochs * cfg.minibatches)
        # Only now: the rollout's log-probabilities were taken under the old statistics.
        model.norm.update(obs)
        return stats

    def run(self, log=print, stop_after_s: float | None = None, progress: bool = False) -> dict:
        """Train to cfg.total_env_steps or for `stop_after_s` seconds, saving as it goes. With
        `progress` a bar over the env steps (reward, MPJPE, fail rate, ETA) replaces the log lines."""
        cfg = self.cfg
        self.run_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.run_dir / "log.jsonl"
        start = time.time()
        episodes: list[dict] = []
        bar = tqdm(total=cfg.total_env_steps, initial=self.env_steps, desc="track train", unit="env step", unit_scale=True, disable=not progress)
        while self.env_steps < cfg.total_env_steps:
            t0 = time.time()
            roll = self.collect()
            t1 = time.time()
            stats = self.update(roll)
            self.iteration += 1
            episodes += self.env.pop_finished()
            rec = {"iteration": self.iteration, "env_steps": self.env_steps, **stats, "critic_only": self.iteration <= self.critic_until,
                   "charts/reward": float(roll["rewards"].mean()),
                   "charts/mpjpe_mm": 1000 * float(np.mean([i["mpjpe_m"] for i in roll["infos"]])),
                   "charts/sps": round(cfg.horizon * cfg.env.num_envs / (time.time() - t0)),
                   "charts/collect_s": round(t1 - t0, 2), "charts/update_s": round(time.time() - t1, 2),
                   "charts/action_std": float(self.model.log_std.detach().exp().mean()), "charts/lr": self.lr}  # fmt: skip
            for k in ("r_ig", "r_root", "d_pos", "d_vel"):
                rec[f"reward/{k}"] = float(np.mean([i[f"reward/{k}"] for i in roll["infos"]]))
            if episodes and self.iteration % 5 == 0:
                rec["charts/episode_return"] = float(np.mean([e["return"] for e in episodes]))
                rec["charts/episode_length"] = float(np.mean([e["length"] for e in episodes]))
                rec["charts/fail_rate"] = float(np.mean([e["failed"] for e in episodes]))
                rec["charts/clip_fail_rate_ema"] = float(self.env.fail_rate.mean())
                episodes = []
            self.history.append(rec)
            with log_path.open("a") as f:
                f.write(json.dumps(rec) + "\n")
            bar.update(self.env_steps - bar.n)
            if self.iteration % 5 == 0:
                line = (f"it {self.iteration} steps {self.env_steps} reward {rec['charts/reward']:.3f} mpjpe {rec['charts/mpjpe_mm']:.0f} mm "
                        f"fail {rec.get('charts/fail_rate', float('nan')):.2f} sps {rec['charts/sps']} std {rec['charts/action_std']:.3f}")
                if progress:
                    bar.set_postfix_str(line.split(" reward ", 1)[1])
                else:
                    log(line)
            if self.iteration % cfg.save_every == 0:
                self.save()
            if cfg.snapshot_every and self.iteration % cfg.snapshot_every == 0:
                self.save(self.run_dir / "snapshots" / f"{self.env_steps}.safetensors")
            if stop_after_s is not None and time.time() - start > stop_after_s:
                break
        bar.close()
        self.save()
        return self.history[-1] if self.history else {}


def config_from_dict(d: dict) -> PPOConfig:
    """Rebuild a PPOConfig stored in a checkpoint's metadata (resuming keeps a run's settings).
    A setting this version does not know is refused by name: dropping it could change what
    the resumed run does."""
    from interagent.tracking.rewards import RewardConfig

    def known(cls, values: dict, where: str) -> dict:
        if unknown := sorted(set(values) - set(cls.__dataclass_fields__)):
            raise checkpoint.CheckpointError(f"the checkpoint's {where} settings {', '.join(f'{k}={values[k]!r}' for k in unknown)} are unknown to this version")
        return values

    env = dict(known(EnvConfig, d["env"], "env"))
    reward = known(RewardConfig, env["reward"], "reward")
    env["reward"] = RewardConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in reward.items()})
    if "push_mps" in env:
        env["push_mps"] = tuple(env["push_mps"])
    out = {k: v for k, v in known(PPOConfig, d, "training").items() if k != "env"}
    out["hidden"] = tuple(out.get("hidden", (512, 256)))
    return PPOConfig(env=EnvConfig(**env), **out)


def tracker_trainer(run: str | Path, steps: int, envs: int = 128, threads: int = 2, seed: int = 0, clips: int | None = None,
                    motions: str | None = None, kinds: list[str] | None = None, lr: float | None = None, target_kl: float | None = None,
                    curriculum_floor: float | None = None, snapshot_every: int | None = None, init: str | None = None,
                    init_other_library: bool = False, push_rate: float | None = None, push_mps: tuple[float, float] | None = None,
                    push_drift: float | None = None, critic_warmup: int = 0, standing: bool = False, settle: bool = False, recovery_reward: bool | None = None,
                    action_std: float | None = None, settle_caught: list[str] | None = None, say=print) -> Trainer:  # fmt: skip
    """A trainer on the train split of the motion library at `motions` (`clips` N of it, of
    some kinds only if given) for a budget of `steps` env steps. A run folder that holds a last
    state resumes with that run's own settings; `lr`, `target_kl`, `curriculum_floor`,
    `snapshot_every` and the shoves (`push_rate`, `push_mps`, `push_drift`, `recovery_reward`) replace the settings where
    given, also a resumed run's. A new run starts
    from the policy `init` if given (`Trainer.warm_start`). The first `critic_warmup`
    iterations from here update the value function only. With `standing` the references are
    the rest pose held still (`reference.standing_bank`) instead of the library's clips: a
    balance policy, trained with shoves; with `settle` they are clips of the library cut at a
    random pose and settling into the rest pose there (`reference.settle_bank`), with the
    standing ones, and with `settle_caught` the states of those `dit eval --catches` files
    (`reference.caught_settle_clips`). `action_std` sets the policy's action spread (every
    hinge alike, in units of the action) from here on, e.g. wider to explore a skill the
    trained spread never tries (stepping out of a shove). `say` reports a warm start or a
    resumption."""
    from interagent.tracking.reference import library_bank, settle_bank, standing_bank

    if settle_caught and not settle:
        raise ValueError("the guard's takes (--settle-caught) are settle references: they need --settle")
    if settle:
        bank, version = settle_bank(path=motions, caught=settle_caught)
    elif standing:
        bank, version = standing_bank()
    else:
        bank, version = library_bank("train", clips, motions, kinds)
    last = Path(run) / "last.safetensors"
    if last.is_file():  # resuming keeps the run's own settings; only the step budget is new
        _, meta = checkpoint.load(last, KIND)
        cfg = replace(config_from_dict(meta["config"]), total_env_steps=steps)
    else:
        cfg = PPOConfig(env=EnvConfig(num_envs=envs, threads=threads), total_env_steps=steps, seed=seed)
    if lr is not None or target_kl is not None:  # new settings, also for a resumed run
        cfg = replace(cfg, lr=lr if lr is not None else cfg.lr, target_kl=target_kl if target_kl is not None else cfg.target_kl)
    if curriculum_floor is not None:
        cfg = replace(cfg, env=replace(cfg.env, curriculum_floor=curriculum_floor))
    if snapshot_every is not None:
        cfg = replace(cfg, snapshot_every=snapshot_every)
    if push_rate is not None or push_mps is not None:
        cfg = replace(cfg, env=replace(cfg.env, push_rate=cfg.env.push_rate if push_rate is None else push_rate,
                                       push_mps=cfg.env.push_mps if push_mps is None else tuple(push_mps)))  # fmt: skip
    if push_drift is not None:
        cfg = replace(cfg, env=replace(cfg.env, push_drift=push_drift))
    if recovery_reward is not None:
        cfg = replace(cfg, env=replace(cfg.env, recovery_reward=recovery_reward))
    trainer = Trainer(bank, cfg, run, data_version=version)
    if lr is not None:
        trainer.set_lr(lr)
    if init and not trainer.iteration:
        trainer.warm_start(init, other_library=init_other_library)
        say(f"warm start from {init} ({trainer.env_steps} env steps of experience)")
    if trainer.iteration:
        say(f"resuming {run} at iteration {trainer.iteration} ({trainer.env_steps} env steps)")
    trainer.critic_warmup(critic_warmup)
    if action_std is not None:
        if not action_std > 0:
            raise ValueError(f"the action spread must be positive, got {action_std}")
        with torch.no_grad():
            trainer.model.log_std.fill_(math.log(action_std))
        say(f"action spread set to {action_std:g}")
    return trainer


def jsonable(x):
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    return x
