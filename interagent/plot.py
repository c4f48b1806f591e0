"""Training curves of a run folder: `log.jsonl` (one JSON record per step or iteration, written
by `dit train`, `track train` and the evaluator's training) drawn as one panel per figure."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

X_KEYS = ("env_steps", "step", "iteration")
"""The first of these a log has is the x axis."""
SKIP = {"s_per_step", "charts/sps", "charts/collect_s", "charts/update_s", "history_noise"}
"""Timings and constants: not curves of the training's progress."""


def read_log(run: str | Path) -> list[dict]:
    """The records of `run/log.jsonl` (or of the file itself); a clear error for a missing or
    unreadable log. A torn last line (a run stopped mid-write) is skipped."""
    path = Path(run)
    path = path / "log.jsonl" if path.is_dir() else path
    if not path.is_file():
        raise FileNotFoundError(f"no training log at {path} (a run folder holds log.jsonl)")
    records = []
    lines = path.read_text().splitlines()
    for n, line in enumerate(lines):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as err:
            if n < len(lines) - 1:
                raise ValueError(f"{path} line {n + 1} is not JSON ({err})") from err
    if not records:
        raise ValueError(f"{path} holds no records yet")
    return records


def curves(records: list[dict], keys: list[str] | None = None) -> tuple[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """(x key, {curve: (x, y)}) of the numeric fields; a tracker's fail rate is also shown as its
    success rate. `keys` picks curves by name (an unknown one is an error)."""
    xkey = next((k for k in X_KEYS if k in records[0]), None)
    found: dict[str, list] = {}
    for i, r in enumerate(records):
        x = r.get(xkey, i) if xkey else i
        for k, v in r.items():
            if k in X_KEYS or k in SKIP or isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                continue
            found.setdefault(k, []).append((x, v))
            if k == "charts/fail_rate":
                found.setdefault("charts/success_rate", []).append((x, 1.0 - v))
    if keys:
        missing = [k for k in keys if k not in found]
        if missing:
            raise ValueError(f"no curve named {', '.join(missing)} in the log; it has {', '.join(sorted(found))}")
        found = {k: found[k] for k in keys}
    return xkey or "record", {k: tuple(np.array(c, float).T) for k, c in found.items()}


def smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Running mean over `window` records (shorter at the start)."""
    if window <= 1 or len(y) < 2:
        return y
    c = np.cumsum(np.r_[0.0, y])
    idx = np.arange(1, len(y) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def plot_run(run: str | Path, out: str | Path, keys: list[str] | None = None, smooth_window: int = 20) -> dict:
    """Draw the run's curves into the PNG `out`; returns the curves drawn and the records read."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xkey, cs = curves(read_log(run), keys)
    if not cs:
        raise ValueError(f"{run}: the log has no numeric curves")
    n = len(cs)
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows), squeeze=False)
    for ax, (k, (x, y)) in zip(axes.ravel(), cs.items()):
        ax.plot(x, y, color="0.75", lw=0.8)
        ax.plot(x, smooth(y, smooth_window), color="C0", lw=1.5)
        ax.set_title(k, fontsize=9)
        ax.set_xlabel(xkey, fontsize=8)
        ax.tick_params(labelsize=7)
        if k.startswith("loss") and (y > 0).all() and y.max() / max(y.min(), 1e-12) > 20:
            ax.set_yscale("log")
        else:
            ax.ticklabel_format(axis="y", useOffset=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle(str(run), fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    last = {k: float(y[-1]) for k, (x, y) in cs.items()}
    return {"out": str(out), "x": xkey, "curves": list(cs), "records": int(max(len(x) for x, _ in cs.values())), "last": last}
