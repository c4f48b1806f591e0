"""State features of the paper, batched over any leading axes (time, environments), for torch
tensors and numpy arrays alike.

Frame convention. "The agent's root frame" is its *heading frame*: origin at the pelvis, axes
rotated from the world by the pelvis yaw only (z stays vertical). We use heading rather than the
full pelvis orientation, as PHC and UniPhys do, so that the direction of gravity stays visible in
the features: with the full pelvis frame, the pelvis rotation would always be the identity and a
tilting (falling) humanoid would look upright in its own frame.

* proprioception (Eq. "state"), x_p = (R_h, p, r, v, w), 223 numbers per agent:
  R_h  pelvis height above the floor                                   1
  p    the 14 non-root body positions relative to the pelvis           14 x 3
  r    the 15 body orientations, 6D (first two matrix columns)         15 x 6
  v, w the 15 body-origin linear and angular velocities                15 x 3, 15 x 3
  all expressed in the agent's heading frame.
* RS exteroception: the other agent's proprioception in this agent's heading frame, 226 numbers:
  other pelvis height (1), its 15 body positions relative to this pelvis (45), orientations (90),
  linear and angular velocities (45, 45).
* FIG exteroception (Eq. "FIG extra"): for every body j of this agent and i of the other, the
  edge e_ji = p_i - p_j in this agent's heading frame, shape (15, 15, 3) indexed [j, i].
* edge velocities (for the interaction-graph reward): v_i - v_j, same layout.

`pair_features` computes all of them for a pair, the exteroception of agent k looking at 1 - k.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from interagent import rotations as R
from interagent.sim import constants as C
from interagent.sim.kinematics import BodyState, forward

J = C.N_BODIES
RS_DIM = 1 + J * 3 + J * 6 + J * 3 + J * 3  # 226

# Slices of the 223-vector.
PROPRIO_SLICES = {
    "root_height": slice(0, 1),
    "pos": slice(1, 1 + (J - 1) * 3),
    "rot6d": slice(1 + (J - 1) * 3, 1 + (J - 1) * 3 + J * 6),
    "linvel": slice(1 + (J - 1) * 3 + J * 6, 1 + (J - 1) * 3 + J * 9),
    "angvel": slice(1 + (J - 1) * 3 + J * 9, C.PROPRIO_DIM),
}


def heading_inverse(state: BodyState) -> torch.Tensor:
    """World -> heading frame rotation of each agent, (..., 3, 3)."""
    return R.yaw_matrix(-R.heading(state.rot[..., 0, :, :]))


def to_frame(h_inv: torch.Tensor, vecs: torch.Tensor) -> torch.Tensor:
    """Rotate (..., N, 3) vectors by (..., 3, 3)."""
    return torch.einsum("...ab,...nb->...na", h_inv, vecs)


def _in_frame(me: BodyState, s: BodyState, first: int, h_inv: torch.Tensor | None = None) -> torch.Tensor:
    """Bodies `first`.. of `s` seen from `me`'s heading frame: height of s's pelvis, positions
    relative to me's pelvis, orientations (6D), linear and angular velocities, flattened.
    `h_inv` is heading_inverse(me), when the caller has it already. All vectors turn in one
    product: the positions, the first two columns of each rotation (R_h R's 6D is R_h applied
    to R's first two columns), and the velocities."""
    h_inv = heading_inverse(me) if h_inv is None else h_inv
    n = s.pos.shape[-2] - first
    vecs = torch.cat([s.pos[..., first:, :] - me.pos[..., :1, :], s.rot[..., 0], s.rot[..., 1], s.linvel, s.angvel], dim=-2)
    p, c0, c1, v, w = to_frame(h_inv, vecs).split([n, J, J, J, J], dim=-2)
    lead = me.pos.shape[:-2]
    r = torch.cat([c0, c1], dim=-1)
    return torch.cat([s.pos[..., 0, 2:3], *(x.reshape(lead + (-1,)) for x in (p, r, v, w))], dim=-1)


def proprioception(state: BodyState, h_inv: torch.Tensor | None = None) -> torch.Tensor:
    """(..., 15, ·) body state of one agent -> (..., 223) (the pelvis's own position is omitted)."""
    return _in_frame(state, state, first=1, h_inv=h_inv)


def relative_state(me: BodyState, other: BodyState, h_inv: torch.Tensor | None = None) -> torch.Tensor:
    """RS exteroception: `other` in `me`'s heading frame, (..., 226)."""
    return _in_frame(me, other, first=0, h_inv=h_inv)


def interaction_graph(me: BodyState, other: BodyState, velocities: bool = True, h_inv: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """FIG edges and edge velocities (None with velocities=False) in `me`'s heading frame, each
    (..., 15, 15, 3) as [j_me, i_other]. Rotating the bodies first, then differencing, is the
    same as differencing then rotating, and 15x cheaper."""
    h_inv = heading_inverse(me) if h_inv is None else h_inv
    vecs = [other.pos, me.pos] + ([other.linvel, me.linvel] if velocities else [])
    turned = to_frame(h_inv, torch.cat(vecs, dim=-2)).split(J, dim=-2)  # one product for all
    edges = lambda o, m: o[..., None, :, :] - m[..., :, None, :]  # noqa: E731
    return edges(turned[0], turned[1]), (edges(turned[2], turned[3]) if velocities else None)


def _agent(state: BodyState, k: int) -> BodyState:
    return BodyState(state.pos[..., k, :, :], state.rot[..., k, :, :, :], state.linvel[..., k, :, :], state.angvel[..., k, :, :])


@dataclass(frozen=True)
class PairFeatures:
    """Features of both agents, agent axis just before the feature axes."""

    proprio: torch.Tensor  # (..., 2, 223)
    rs: torch.Tensor  # (..., 2, 226)
    fig: torch.Tensor  # (..., 2, 15, 15, 3)
    fig_vel: torch.Tensor  # (..., 2, 15, 15, 3)


def _views(state: BodyState):
    """A pair's state -> for each agent (me, other, my heading frame), agent 0 first."""
    a, b = _agent(state, 0), _agent(state, 1)
    return (a, b, heading_inverse(a)), (b, a, heading_inverse(b))


def _both(views, f, dim: int = -2) -> torch.Tensor:
    """f(me, other, h_inv) of each agent, stacked on the agent axis at `dim`."""
    return torch.stack([f(*v) for v in views], dim=dim)


def _proprio(me: BodyState, other: BodyState, h_inv: torch.Tensor) -> torch.Tensor:
    return proprioception(me, h_inv)


def pair_features(state: BodyState) -> PairFeatures:
    """Body state of a pair with agent axis (..., 2, 15, ·) -> PairFeatures."""
    views = _views(state)
    graphs = [interaction_graph(me, other, h_inv=h) for me, other, h in views]
    return PairFeatures(
        proprio=_both(views, _proprio),
        rs=_both(views, relative_state),
        fig=torch.stack([g[0] for g in graphs], dim=-4),
        fig_vel=torch.stack([g[1] for g in graphs], dim=-4),
    )


def unpack_proprioception(x) -> dict:
    """Inverse of the flattening: (..., 223) -> named parts, rotations as matrices (..., 15, 3, 3)."""
    t = R.as_torch(x)
    lead = t.shape[:-1]
    parts = {k: t[..., s] for k, s in PROPRIO_SLICES.items()}
    out = {
        "root_height": parts["root_height"][..., 0],
        "pos": parts["pos"].reshape(lead + (J - 1, 3)),
        "rot": R.sixd_to_matrix(parts["rot6d"].reshape(lead + (J, 6))),
        "linvel": parts["linvel"].reshape(lead + (J, 3)),
        "angvel": parts["angvel"].reshape(lead + (J, 3)),
    }
    return {k: R.like(v, x) for k, v in out.items()}


@dataclass
class Normalizer:
    """Per-feature mean and standard deviation; works on numpy arrays and torch tensors."""

    mean: np.ndarray
    std: np.ndarray

    MIN_STD = 1e-3

    @classmethod
    def fit(cls, x, axis_dims: int = 1) -> Normalizer:
        """Statistics over every axis but the last `axis_dims` ones."""
        arr = np.asarray(x.numpy() if isinstance(x, torch.Tensor) else x, dtype=np.float64)
        flat = arr.reshape((-1,) + arr.shape[arr.ndim - axis_dims :])
        return cls(flat.mean(0).astype(np.float32), np.maximum(flat.std(0), cls.MIN_STD).astype(np.float32))

    def _stats(self, x):
        if isinstance(x, torch.Tensor):
            return torch.as_tensor(self.mean, dtype=x.dtype), torch.as_tensor(self.std, dtype=x.dtype)
        return self.mean.astype(np.asarray(x).dtype), self.std.astype(np.asarray(x).dtype)

    def normalize(self, x):
        mean, std = self._stats(x)
        return (x - mean) / std

    def denormalize(self, x):
        mean, std = self._stats(x)
        return x * std + mean

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean, "std": self.std}

    @classmethod
    def from_state_dict(cls, d) -> Normalizer:
        return cls(np.asarray(d["mean"], dtype=np.float32), np.asarray(d["std"], dtype=np.float32))


def pair_features_from_qpos(qpos, qvel=None) -> PairFeatures:
    """Pair qpos (..., 2, 35) and qvel (..., 2, 34), numpy or torch -> PairFeatures of the same kind."""
    f = pair_features(forward(qpos, qvel))
    return PairFeatures(*(R.like(x, qpos) for x in (f.proprio, f.rs, f.fig, f.fig_vel)))


def extero_of(feats, kind: str) -> torch.Tensor:
    """The exteroception of PairFeatures in the layout the model takes: (..., 2, E)."""
    if kind == "rs":
        return feats.rs
    return feats.fig.reshape(*feats.fig.shape[:-3], -1)


def state_features(qpos, qvel, kind: str) -> dict[str, torch.Tensor]:
    """Raw states (..., 2, 35) / (..., 2, 34) -> {"p": (..., 2, 223), "e": (..., 2, E)} float32:
    the PairFeatures' proprioception and `extero_of` them, computing only those (the closed
    loop's every sampling reads its history through here)."""
    views = _views(forward(torch.as_tensor(qpos, dtype=torch.float64), torch.as_tensor(qvel, dtype=torch.float64)))
    if kind == "rs":
        e = _both(views, relative_state)
    else:
        fig = _both(views, lambda me, other, h: interaction_graph(me, other, False, h)[0], dim=-4)
        e = fig.reshape(*fig.shape[:-3], -1)
    return {"p": _both(views, _proprio).float(), "e": e.float()}
