"""Tracking reward of the supplement: r = r_ig * r_root (Eqs. d_pos, d_vel, r_ig, r_root).

The interaction graph of agent k has an edge between each of its 15 bodies and every body of
both agents: 15 x 15 self edges (its own pose) and 15 x 15 cross edges (its relation to the
partner). Following Zhang et al. (2023), closer pairs matter more: an edge's weight is
exp(-|p_ij^ref| / sigma), normalised to sum to one within each group, and the two groups are
averaged, so that neither the own pose nor the partner relation can be ignored:

    d_pos = sum_ij w_ij |p_ij^ref - p_ij^sim|,   d_vel = sum_ij w_ij |v_ij^ref - v_ij^sim|
    r_ig  = exp(-lambda_pos d_pos - lambda_vel d_vel)
    r_root = exp(-lambda_root . (|dp|, |dv|, angle(dR), |dw|))   on the pelvis

Edge vectors are world-frame differences of body-origin positions and velocities.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from interagent import rotations as R


@dataclass(frozen=True)
class RewardConfig:
    lambda_pos: float = 6.0
    """1/m: sensitivity to the weighted edge position error."""
    lambda_vel: float = 0.3
    """s/m: sensitivity to the weighted edge velocity error."""
    lambda_root: tuple[float, float, float, float] = (3.0, 0.3, 1.5, 0.1)
    """Sensitivities to the pelvis position (1/m), velocity (s/m), orientation (1/rad) and
    angular velocity (s/rad) errors."""
    sigma: float = 0.5
    """m: length scale of the edge weights."""


def pairwise_distances(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """|y_i - x_j| for x (..., n, 3) and y (..., m, 3) -> (..., n, m) indexed [j, i].
    Exact differences, coordinates first: a reduction over a trailing axis of 3 is an order of
    magnitude slower in torch on the CPU than over a leading one."""
    yt, xt = y.transpose(-1, -2).contiguous(), x.transpose(-1, -2).contiguous()  # (..., 3, ·) in memory too
    d = yt[..., :, None, :] - xt[..., :, :, None]  # (..., 3, n, m)
    return (d * d).sum(-3).sqrt()


def edge_weights(ref_pos: torch.Tensor, sigma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights of agent k's self and cross edges from the reference: ref_pos (..., 2, 15, 3)
    -> (..., 2, 15, 15) each, summing to one over the last two axes."""
    own, other = ref_pos, ref_pos.flip(-3)
    norm = lambda w: w / w.sum(dim=(-1, -2), keepdim=True)  # noqa: E731
    return norm(torch.exp(-pairwise_distances(own, own) / sigma)), norm(torch.exp(-pairwise_distances(own, other) / sigma))


def _edge_errors(delta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """|e_ij^ref - e_ij^sim| for self and cross edges from delta = ref - sim per body, (..., 2, 15, 3).
    Edges are differences, so their errors are differences of the per-body errors."""
    return pairwise_distances(delta, delta), pairwise_distances(delta, delta.flip(-3))


def interaction_graph_reward(sim_pos, sim_vel, ref_pos, ref_vel, cfg: RewardConfig) -> dict[str, torch.Tensor]:
    """Per agent r_ig (..., 2) with its d_pos and d_vel. Inputs (..., 2, 15, 3)."""
    w_self, w_cross = edge_weights(ref_pos, cfg.sigma)
    terms = {}
    for name, sim, ref in (("pos", sim_pos, ref_pos), ("vel", sim_vel, ref_vel)):
        e_self, e_cross = _edge_errors(ref - sim)
        terms[f"d_{name}"] = 0.5 * ((w_self * e_self).sum(dim=(-1, -2)) + (w_cross * e_cross).sum(dim=(-1, -2)))
    terms["r_ig"] = torch.exp(-cfg.lambda_pos * terms["d_pos"] - cfg.lambda_vel * terms["d_vel"])
    return terms


def root_reward(sim_pos, sim_rot, sim_vel, sim_ang, ref_pos, ref_rot, ref_vel, ref_ang, cfg: RewardConfig) -> torch.Tensor:
    """Per agent r_root (...,) from pelvis position (..., 3), rotation (..., 3, 3), linear and
    angular velocity (..., 3)."""
    lp, lv, lr, lw = cfg.lambda_root
    angle = R.matrix_angle(sim_rot.transpose(-1, -2) @ ref_rot)
    err = lp * (ref_pos - sim_pos).norm(dim=-1) + lv * (ref_vel - sim_vel).norm(dim=-1)
    err = err + lr * angle + lw * (ref_ang - sim_ang).norm(dim=-1)
    return torch.exp(-err)


def tracking_reward(sim, ref, cfg: RewardConfig) -> dict[str, torch.Tensor]:
    """r = r_ig * r_root per agent. `sim` and `ref` are BodyStates with shape (..., 2, 15, ·)."""
    out = interaction_graph_reward(sim.pos, sim.linvel, ref.pos, ref.linvel, cfg)
    out["r_root"] = root_reward(
        sim.pos[..., 0, :], sim.rot[..., 0, :, :], sim.linvel[..., 0, :], sim.angvel[..., 0, :],
        ref.pos[..., 0, :], ref.rot[..., 0, :, :], ref.linvel[..., 0, :], ref.angvel[..., 0, :], cfg,
    )  # fmt: skip
    out["reward"] = out["r_ig"] * out["r_root"]
    return out
