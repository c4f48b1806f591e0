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

import numpy as np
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
    """|y_i - x_j| for x (..., n, 3) and y (..., m, 3) -> (..., n, m) indexed [j, i]."""
    return _distances(x.transpose(-1, -2).contiguous(), y.transpose(-1, -2).contiguous())


def _distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """|b_i - a_j| for coordinates-first a (..., 3, n) and b (..., 3, m) -> (..., n, m).
    Exact differences (no |a|^2 + |b|^2 - 2ab cancellation), one coordinate at a time, in
    place: on the CPU this is 2x faster than differencing all three at once and reducing
    over them (a reduction over a trailing axis of 3 is slower still)."""
    total = None
    for ac, bc in zip(a.unbind(-2), b.unbind(-2)):
        d = (bc.unsqueeze(-2) - ac.unsqueeze(-1)).square_()
        total = d if total is None else total.add_(d)
    return sqrt(total)


def sqrt(x: torch.Tensor) -> torch.Tensor:
    """Elementwise square root. Without autograd it goes through numpy: torch's vectorised CPU
    sqrt is ~10x slower on arrays with zeros in them (every self-edge matrix has a zero
    diagonal), numpy's is not."""
    if x.requires_grad or x.device.type != "cpu":
        return x.sqrt()
    return torch.from_numpy(np.sqrt(x.numpy()))


def edge_weights(ref_pos: torch.Tensor, sigma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights of agent k's self and cross edges from the reference: ref_pos (..., 2, 15, 3)
    -> (..., 2, 15, 15) each, summing to one over the last two axes (the reward computes the
    same weights inline, sharing the work between the agents)."""
    own, other = ref_pos, ref_pos.flip(-3)
    norm = lambda w: w / w.sum(dim=(-1, -2), keepdim=True)  # noqa: E731
    return norm(torch.exp(-pairwise_distances(own, own) / sigma)), norm(torch.exp(-pairwise_distances(own, other) / sigma))


def interaction_graph_reward(sim_pos, sim_vel, ref_pos, ref_vel, cfg: RewardConfig) -> dict[str, torch.Tensor]:
    """Per agent r_ig (..., 2) with its d_pos and d_vel. Inputs (..., 2, 15, 3).

    Edges are differences, so an edge's error is the difference of its two bodies' errors
    delta = ref - sim. Agent 1's cross edges are agent 0's transposed, with the same normalised
    weights, so both agents share one cross term, computed once. Position and velocity errors
    and the reference (for the weights) go through the distances together, coordinates first
    (see pairwise_distances)."""
    x = torch.stack([ref_pos - sim_pos, ref_vel - sim_vel, ref_pos]).transpose(-1, -2).contiguous()  # (3, ..., 2, 3, 15)
    d_self = _distances(x, x)  # (3, ..., 2, 15, 15)
    d_cross = _distances(x[..., 0, :, :], x[..., 1, :, :])  # (3, ..., 15, 15), agent 0's cross edges

    def group(d):  # sum_ij w_ij |e_ij^ref - e_ij^sim| / sum_ij w_ij, for positions and velocities
        w = torch.exp(-d[2] / cfg.sigma)
        return (w * d[:2]).sum(dim=(-1, -2)) / w.sum(dim=(-1, -2))

    d_pos, d_vel = 0.5 * (group(d_self) + group(d_cross)[..., None])  # each (..., 2)
    return {"d_pos": d_pos, "d_vel": d_vel, "r_ig": torch.exp(-cfg.lambda_pos * d_pos - cfg.lambda_vel * d_vel)}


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
