"""The rules every layer shares, each defined once: what counts as a fall, what a prompt may
be, where an episode may start and how long it may last, and what the sampler accepts.

The tracking env, the controllers (single and batched), the live session, the studio and the
command line all read these; nothing else restates them.
"""

from __future__ import annotations

import numpy as np

FALL_PELVIS_M = 0.45
"""A humanoid has fallen once its pelvis is below this height (m)..."""
FALL_HEAD_M = 0.7
"""...or its head below this one (m)."""


def fell_from_heights(pelvis_z, head_z):
    """The fall rule: pelvis below FALL_PELVIS_M or head below FALL_HEAD_M. Works on floats,
    numpy arrays and torch tensors alike (element-wise)."""
    if isinstance(pelvis_z, (int, float, np.floating, list, tuple)):
        pelvis_z, head_z = np.asarray(pelvis_z), np.asarray(head_z)
    return (pelvis_z < FALL_PELVIS_M) | (head_z < FALL_HEAD_M)


MAX_PROMPT_CHARS = 300


def check_prompt(text) -> str:
    """The prompt, stripped; a TypeError for anything but a str, a ValueError for an empty or
    over-long one (more than MAX_PROMPT_CHARS characters)."""
    if not isinstance(text, str):
        raise TypeError(f"a prompt must be text, got {type(text).__name__}")
    text = text.strip()
    if not text:
        raise ValueError("the prompt is empty: type what the two people should do")
    if len(text) > MAX_PROMPT_CHARS:
        raise ValueError(f"the prompt has {len(text)} characters; at most {MAX_PROMPT_CHARS} are allowed")
    return text


REST_GAP = 1.0
"""Metres between the pelvises where an episode starts unless told otherwise."""
GAP_RANGE = (0.4, 4.0)
"""Start gaps allowed (m): the bodies overlap closer; the data's clips never start further apart."""


def checked_gap(gap) -> float:
    """A start gap in metres, refused outside GAP_RANGE."""
    if isinstance(gap, bool) or not isinstance(gap, (int, float, np.floating, np.integer)):
        raise TypeError(f"the start gap must be a number of metres, got {type(gap).__name__}")
    gap = float(gap)
    if not np.isfinite(gap) or not GAP_RANGE[0] <= gap <= GAP_RANGE[1]:
        raise ValueError(f"the start gap must be {GAP_RANGE[0]}-{GAP_RANGE[1]} m, got {gap}")
    return gap


MAX_EPISODE_S = 600.0
"""The longest single episode a command simulates (s)."""
MAX_GUIDANCE = 50.0
"""The largest classifier-free guidance scale a controller accepts (the models use 3.5-9)."""
MAX_TEMPERATURE = 2.0
"""The largest sampler temperature (the scale of the starting noise x_T)."""
MAX_SAMPLE_STEPS = 1000
"""The most DDIM steps a sampling may take (the models train on 1000 noise levels)."""
MAX_ONSET_S = 10.0
"""The longest onset a sampler may have (`control.onset_settings`): a prompt's clock."""
MAX_LEAD_IN_S = 2.0
"""The longest lead-in (`lead_in.LeadIn`): the library's shortest clips last 2.5 s."""
LEAD_BEFORE_ACT_S = 0.3
"""The studio's lead-in ending before the act stops this long before its clip's act first passes the
kind's test (`lead_in.LeadIn`, `--lead-in-before-act`; the margin the lab notes measured)."""


INFERENCE_PATHS = ("reference", "fast", "compiled")
"""How the controller runs the model, the same numbers to float tolerance: "reference"
(autograd off with torch.no_grad, SDPA attention, the history's keys and values recomputed in
every denoising step), "fast" (model/fused.py: torch.inference_mode, the streams stacked, the
linear maps folded together, attention written out, the history's keys and values and each
step's condition computed once) and "compiled" (the model through torch.compile with its C++
wrapper and frozen weights; the fast path where compiling fails)."""
EXECUTIONS = ("actions", "tracked", "blended")
"""How a sampled window drives the pair: its actions as PD targets (the paper), its predicted
states followed by the tracker, or its actions with the legs' targets pulled towards the
tracker's by the follow share (`plan_tracking`)."""
EXECUTION_SUFFIXES = {"+tracked": "tracked", "+blended": "blended"}
"""A variant named with one of these suffixes runs that execution: "sig3_act_dagger+blended" is
the checkpoint sig3_act_dagger with the blended execution (the studio, the evaluation tables)."""


def split_execution(name: str) -> tuple[str, str]:
    """A variant name -> (the name without its execution suffix, the execution):
    "sig3+blended" -> ("sig3", "blended"), "sig3" -> ("sig3", "actions")."""
    for suffix, how in EXECUTION_SUFFIXES.items():
        if name.endswith(suffix):
            return name.removesuffix(suffix), how
    return name, "actions"


def execution_suffix(execution: str) -> str:
    """The suffix a variant name carries for an execution, `split_execution`'s inverse: "" for
    the paper's "actions", "+blended" for "blended"."""
    return "" if execution == "actions" else f"+{execution}"


DEFAULT_FOLLOW_SHARE = 0.3
"""The blended execution's share of the tracker in the legs' PD targets (chosen on the val texts)."""

HOLD_AFTER_CLOCK = True
"""Once the prompt's clock has run out (the model config's `clock_s`: the data's ten seconds), the
tracked and blended executions hand the pair to the tracker, which holds the rest pose where each
agent stands until the next prompt (`plan_tracking.standing_reference`): past the data's horizon
the model's pair drifts and falls (lab notes, "Executing the window")."""

GUARD_CAPTURE_M = 0.25
"""The balance guard takes an agent once its capture point lies this far (m) from its feet
(`interagent.guard`; no episode of the main model's val texts without a fall goes past 0.20)."""
GUARD_JOLT_MPS = 0.3
"""...or at once, where the mean floor velocity of its bodies changes by more than this (m/s)
within one control step: a shove (`guard.velocity_change`)."""
GUARD_CALM_FACTOR = 0.6
"""A held agent is calm while its capture point stays within this share of GUARD_CAPTURE_M..."""
GUARD_RELEASE_S = 3.0
"""...and is handed back to the model after this long calm (s)."""
