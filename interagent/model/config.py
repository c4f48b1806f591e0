"""Inter-DiT configurations: one dataclass, stored inside every checkpoint, and a registry of
named sizes and ablation variants (every ablation of the paper is one name away)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from interagent.features import RS_DIM
from interagent.rules import DEFAULT_FOLLOW_SHARE, MAX_ONSET_S
from interagent.sim import constants as C


def checked_last_level(level) -> float:
    """The noise level t/T of the last DDIM step (`InterDiTConfig.sample_last_level`), a float,
    refused outside [0, 1)."""
    level = float(level)
    if not 0.0 <= level < 1.0:
        raise ValueError(f"the last step's noise level must be in [0, 1), got {level}")
    return level


def checked_onset_s(seconds) -> float:
    """How long the onset sampler lasts (`InterDiTConfig.onset_s`), a float, refused unless
    finite and in [0, MAX_ONSET_S] seconds."""
    seconds = float(seconds)
    if not (math.isfinite(seconds) and 0.0 <= seconds <= MAX_ONSET_S):
        raise ValueError(f"the onset must last between 0 and {MAX_ONSET_S:g} s, got {seconds}")
    return seconds


def checked_interval(interval) -> tuple[float, float]:
    """A guidance interval (lo, hi) of noise levels as floats (a list, as read back from JSON,
    is fine); refused unless 0 <= lo <= hi <= 1."""
    lo, hi = (float(v) for v in interval)
    if not 0.0 <= lo <= hi <= 1.0:
        raise ValueError(f"the guidance interval must be 0 <= lo <= hi <= 1, got {tuple(interval)}")
    return lo, hi


@dataclass(frozen=True)
class InterDiTConfig:
    extero: str = "sig"
    """Exteroception: "rs" (relative state), "fig" (full interaction graph) or "sig" (sparse)."""
    streams: int = 3
    """1: all modalities in one stream; 2: state / action; 3: proprio / extero / action."""
    mutual: bool = True
    """Each agent's blocks attend to the other agent's hidden features (Inter-DiT); False: the
    agents meet only through the exteroception (the PDP baseline, a policy per agent)."""
    sparsity: float = 0.5
    """Fraction of IG edges SIG keeps per query (1, 3/4, 1/2, 1/4, 1/8)."""
    sig_mode: str = "edge"
    """SIG keeps single edges ("edge") or all edges of a joint together ("joint")."""
    sig_layout: str = "input"
    """Where IG attention sits (fig / sig): "input", the edges embedded once at the input by
    attention from learned per-frame queries (ours before); "block", the released code's
    layout, every block's streams attending to the history's recent and far edges in turn
    (model/graph_attention.py), the window's edges projected like RS."""
    sig_topk: str = "masked"
    """With sig_layout "block": "masked" keeps M o A (the paper's Eq. sparse attn) or
    "straight_through" renormalises the kept weights and lets the gradient reach every edge."""
    sig_noise: float = 1.0
    """Scale of the Gumbel noise SIG adds to its logits in training (1: standard Gumbel, std
    1.28, the paper's Gumbel-Softmax). Beyond the paper: the trained logits spread by about 0.3
    per row, so at 1 the kept set in training is close to a random half of the edges. At 0.25
    (`sig3_quiet`) the trained logits shrink with the noise, to about a quarter of its std again,
    and the attention selects no more (lab notes, "Exteroception and streams")."""
    graph_heads: int = 30
    """With sig_layout "block": heads of the edge attention, each owning an even share of the edges."""
    depth: int = 4
    width: int = 768
    heads: int = 8
    sig_heads: int = 4
    mlp_ratio: float = 4.0
    horizon: int = 4
    """m: frames predicted per sample."""
    history: int = 364
    """h: frames in the history buffer."""
    history_keep: int = 4
    """Most recent history frames kept as they are."""
    history_samples: int = 12
    """The older h - keep frames, uniformly downsampled to this many."""
    action: str = "residual"
    """What the action stream holds: "residual", the PD targets minus the current joint angles
    (a_{n+k} - q_n for the window's k-th action), or "absolute" PD targets (the paper's
    wording; checkpoints written before this setting existed hold absolute ones). A residual
    spares the network from rebuilding q_n out of body rotations, and its spread is a
    fraction of the poses', so the same normalised error moves the servos far less."""
    state: str = "absolute"
    """What the window's proprioception stream holds: "absolute", the next m frames' features
    (Eq. "state"); or "residual", beyond the paper, their change from the current frame
    (p_{n+k} - p_n), normalised with its own statistics as residual actions are. Over a
    4-frame window a feature moves about a quarter of its spread, the size of the model's
    loss on absolute states, so absolute predicted states barely carry the motion that the
    tracked execution follows."""
    text_encoder: str = "minilm"
    text_dim: int = 384
    text_embed: str = "mlp"
    """How the text embedding enters the condition c (added to the timestep's): "mlp", the
    embedding scaled to unit-variance entries, then Linear-SiLU-Linear, as the timestep's
    embedder; "linear", one linear layer on the unit-norm embedding (checkpoints before this
    setting). The linear one starts about 9 times weaker than the timestep's (width 128) and
    falls further behind in training (Adam moves each weight alike, and its inputs are 0.05 to
    the timestep features' 1): in the shipped main model the text-dependent part of c is 2 %
    of its norm, and the model ignores the text."""
    clock_s: float = 10.0
    """The prompt's clock, beyond the paper: the seconds since the current prompt began
    (clamped at this value, the length of the data's rollouts) are embedded and added to c,
    so a pair standing at the start of a handshake is told apart from one standing after it.
    0: no clock (checkpoints before this setting)."""
    cfg_dropout: float = 0.1
    """Fraction of text embeddings zeroed in training (classifier-free guidance)."""
    guidance: float = 3.5
    guidance_rescale: float = 0.0
    """phi of the guidance rescale at sampling (diffusion.guidance_rescale; 0: plain guidance)."""
    guidance_interval: tuple[float, float] = (0.0, 1.0)
    """Noise levels t / T (lo, hi) of the sampling steps that are guided; the others take the
    conditional model alone (diffusion.sample)."""
    train_timesteps: int = 1000
    sample_steps: int = 5
    """DDIM steps at sampling."""
    sample_last_level: float = 0.0
    """Beyond the paper: the noise level t/T from which the last DDIM step predicts the clean
    window; the steps' timesteps run evenly from T - 1 down to it (0: down to t = 0, the
    usual DDIM grid). With two steps and 0.1 the second prediction starts from the first one
    noised back to t = 100 (diffusion.sampling_timesteps)."""
    follow_share: float = DEFAULT_FOLLOW_SHARE
    """Beyond the paper: the blended execution's share of the tracker in the legs' PD targets
    this model runs with unless told otherwise (plan_tracking.execution_weights), chosen per
    model on the val texts as the sampling settings are."""
    onset_s: float = 0.0
    """Beyond the paper: for the samplings in the first onset_s seconds of a prompt's clock
    the sampler takes `onset_steps` DDIM steps and guidance `onset_guidance` instead of
    its own (0: no onset). Two unguided steps from pure noise sample close to the
    conditional mean, which from the symmetric standing start is the pair standing still;
    a guided sampler of many steps commits to one way of starting the act, and the history
    carries it on from there (control.onset_settings)."""
    onset_steps: int = 20
    onset_guidance: float = 1.0
    lead_in_s: float = 0.0
    """Beyond the paper: the first lead_in_s seconds of each prompt the tracker follows the
    training clip the prompt reads as, and the model drives from there with that start in its
    history (`lead_in.LeadIn`; 0: none): the closed loop's setting this model ships with."""
    agent_roles: bool = False
    """Beyond the paper: a learned embedding per role added to an agent's condition c,
    role 0 for the agent who acts (in training the more active agent of the clip, moved to
    slot 0 by `data.actor_first`), role 1 for its partner; `hist["actor"]` (B,) says which slot
    acts (default 0). Without it the weight-sharing agents are exchangeable: from the
    symmetric standing start a sampler close to the conditional mean gives both agents the
    same half of a one-sided act (both lift a foot 0.2 rad for a kick the data does with one
    leg at 0.8-1.1 rad). False: checkpoints before this setting."""

    def __post_init__(self):
        if self.extero not in ("rs", "fig", "sig"):
            raise ValueError(f"extero must be rs, fig or sig, not {self.extero!r}")
        if self.streams not in (1, 2, 3):
            raise ValueError(f"streams must be 1, 2 or 3, not {self.streams}")
        if self.sig_layout not in ("input", "block"):
            raise ValueError(f"sig_layout must be input or block, not {self.sig_layout!r}")
        if self.text_embed not in ("mlp", "linear"):
            raise ValueError(f"text_embed must be mlp or linear, not {self.text_embed!r}")
        if not 0 <= self.sig_noise <= 10:
            raise ValueError(f"sig_noise must be in [0, 10], not {self.sig_noise}")
        if self.clock_s < 0:
            raise ValueError(f"clock_s must be >= 0, not {self.clock_s}")
        if self.action not in ("residual", "absolute"):
            raise ValueError(f"action must be residual or absolute, not {self.action!r}")
        if self.state not in ("residual", "absolute"):
            raise ValueError(f"state must be residual or absolute, not {self.state!r}")
        object.__setattr__(self, "guidance_interval", checked_interval(self.guidance_interval))
        object.__setattr__(self, "sample_last_level", checked_last_level(self.sample_last_level))
        object.__setattr__(self, "onset_s", checked_onset_s(self.onset_s))
        from interagent.lead_in import checked_lead_in_s

        object.__setattr__(self, "lead_in_s", checked_lead_in_s(self.lead_in_s))

    @property
    def extero_dim(self) -> int:
        return RS_DIM if self.extero == "rs" else C.FIG_EDGES * 3

    @property
    def history_tokens(self) -> int:
        return self.history_samples + self.history_keep

    def history_offsets(self) -> list[int]:
        """Frame offsets (<= 0) of the history tokens relative to the current frame."""
        old = self.history - self.history_keep
        stride = old / self.history_samples
        first = [-(self.history - 1) + int(round(k * stride)) for k in range(self.history_samples)]
        return first + list(range(-self.history_keep + 1, 1))


_BASES = {
    # The paper's size, for GPU users (4 blocks, width 768; batch 256, 80K iterations).
    "paper": InterDiTConfig(),
    # Sized for two CPU cores: trains to a useful model in a few hours, runs the studio live.
    "cpu": InterDiTConfig(depth=2, width=128, heads=4, sig_heads=4, mlp_ratio=2.0),
    # The widest that the fast path still runs at real time on one core (1.1 times, width 192).
    "wide": InterDiTConfig(depth=2, width=192, heads=6, sig_heads=4, mlp_ratio=2.0),
}
_VARIANTS = {
    "sig3": dict(extero="sig", streams=3),
    "fig3": dict(extero="fig", streams=3),
    "fig2": dict(extero="fig", streams=2),
    "fig1": dict(extero="fig", streams=1),
    "rs3": dict(extero="rs", streams=3),
    # The main variant without the prompt's clock (what the clock adds, measured).
    "sig3_noclock": dict(extero="sig", streams=3, clock_s=0.0),
    # The PDP baseline (after Truong et al. 2024, extended to two agents): a single-stream
    # state-action diffusion policy per agent, the other agent seen through relative states only.
    "pdp": dict(extero="rs", streams=1, mutual=False),
    # The window's states as their change from the current frame (for the tracked execution).
    "sig3_residual_state": dict(extero="sig", streams=3, state="residual"),
    # SIG whose training noise is a quarter of the standard Gumbel's (std 0.32, about the logits' spread).
    "sig3_quiet": dict(extero="sig", streams=3, sig_noise=0.25),
    # The released code's layout: sparse edge attention inside every block, straight-through top-k.
    "sig3_block": dict(extero="sig", streams=3, sig_layout="block", sig_topk="straight_through"),
    **{f"sig3_{name}": dict(extero="sig", streams=3, sparsity=r) for name, r in (("3of4", 0.75), ("1of4", 0.25), ("1of8", 0.125))},
    **{f"sig3_joint_{name}": dict(extero="sig", streams=3, sparsity=r, sig_mode="joint")
       for name, r in (("3of4", 0.75), ("1of2", 0.5), ("1of4", 0.25), ("1of8", 0.125))},  # fmt: skip
}


def named_config(name: str) -> InterDiTConfig:
    """"cpu", "wide", "paper", or "<base>-<variant>" / "<variant>" (on the cpu base), e.g. "paper-fig2"."""
    base, _, variant = name.partition("-") if "-" in name else (("cpu", "", name) if name in _VARIANTS else (name, "", ""))
    if base not in _BASES:
        raise KeyError(f"unknown Inter-DiT config {name!r}; bases: {', '.join(_BASES)}; variants: {', '.join(_VARIANTS)}")
    if variant and variant not in _VARIANTS:
        raise KeyError(f"unknown Inter-DiT variant {variant!r}; variants: {', '.join(_VARIANTS)}")
    return replace(_BASES[base], **_VARIANTS.get(variant, {}))


def config_names() -> list[str]:
    return list(_BASES) + list(_VARIANTS)
