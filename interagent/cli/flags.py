"""The argparse types of the numeric flags: each takes a finite number in its flag's range and
refuses anything else with a message that says the range (argparse names the flag and exits
with status 2), and the ranges the commands share."""

from __future__ import annotations

import argparse
import math

from interagent.rules import (
    GAP_RANGE,
    MAX_EPISODE_S,
    MAX_GUIDANCE,
    MAX_LEAD_IN_S,
    MAX_ONSET_S,
    MAX_SAMPLE_STEPS,
    MAX_TEMPERATURE,
)

MAX_SEED = 2**32 - 1
"""The largest seed a flag takes (32 bits)."""
MAX_THREADS = 1024


def _bounds(lo: float, hi: float, above: bool) -> str:
    if hi == math.inf:
        return f"> {lo:g}" if above else f">= {lo:g}"
    return f"in {'(' if above else '['}{lo:g}, {hi:g}]"


def finite_float(lo: float = -math.inf, hi: float = math.inf, above: bool = False, unit: str = "", note: str = ""):
    """A type for a finite number in [lo, hi] (in (lo, hi] with `above`); `unit` and `note`
    go into the message ("a number of seconds in (0, 600] (600 s is the longest episode)")."""

    def number(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and lo <= value <= hi and not (above and value == lo)):
            what = f"a number of {unit}" if unit else "a number"
            raise argparse.ArgumentTypeError(f"must be {what} {_bounds(lo, hi, above)}{f' ({note})' if note else ''}, got {text!r}")
        return value

    return number


def whole(lo: int = 0, hi: float = math.inf, note: str = ""):
    """A type for a whole number in [lo, hi]."""

    def whole_number(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be a whole number {_bounds(lo, hi, False)}{f' ({note})' if note else ''}, got {text!r}")
        return value

    return whole_number


episode_seconds = finite_float(0.0, MAX_EPISODE_S, above=True, unit="seconds", note=f"{MAX_EPISODE_S:g} s is the longest episode")
"""Simulated seconds of one episode."""
episode_span = finite_float(0.0, MAX_EPISODE_S, unit="seconds", note=f"{MAX_EPISODE_S:g} s is the longest episode")
"""Simulated seconds within one episode (0 allowed)."""
wall_seconds = finite_float(0.0, 24 * 3600.0, above=True, unit="seconds")
"""Wall-clock seconds of a measurement."""
hours = finite_float(0.0, 24 * 365.0, above=True, unit="hours")
start_gap = finite_float(*GAP_RANGE, unit="metres", note="the rules' start gaps")
share = finite_float(0.0, 1.0)
"""A share, a ratio or a probability in [0, 1]."""
positive = finite_float(0.0, above=True)
non_negative = finite_float(0.0)
guidance = finite_float(0.0, MAX_GUIDANCE)
temperature = finite_float(0.0, MAX_TEMPERATURE)
sample_steps = whole(1, MAX_SAMPLE_STEPS)
onset_seconds = finite_float(0.0, MAX_ONSET_S, unit="seconds", note="the onset sampler's first seconds of a prompt (0: none)")
lead_in_seconds = finite_float(0.0, MAX_LEAD_IN_S, unit="seconds", note="the lead-in's first seconds of a prompt (0: none)")
last_level = finite_float(0.0, 0.99, note="the noise level t/T of the last DDIM step; 1 is pure noise")
count = whole(1)
"""How many of something (at least one)."""
seed = whole(0, MAX_SEED)
threads = whole(1, MAX_THREADS)


def checkpoint_file(text: str) -> str:
    """A checkpoint file to write: `.safetensors` is added to a name without it (its metadata
    goes beside it as `.json`)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must name a file")
    return text if text.endswith(".safetensors") else text + ".safetensors"


def gap_or_data(text: str) -> float | str:
    """A start gap in metres within the rules' GAP_RANGE, or 'data' (each kind where its clips start)."""
    if text == "data":
        return text
    try:
        return start_gap(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be a number of metres in [{GAP_RANGE[0]:g}, {GAP_RANGE[1]:g}] or 'data', got {text!r}") from None
