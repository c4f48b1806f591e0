"""Where the project keeps data and checkpoints (override with INTERAGENT_DATA / INTERAGENT_CHECKPOINTS)."""

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def data_dir() -> Path:
    return Path(os.environ.get("INTERAGENT_DATA", REPO_ROOT / "data"))


def shown(path: str | Path) -> str:
    """A path as metadata records it: relative to the repository when inside it, so that a
    shipped file does not carry the machine's directory layout."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(path)


def checkpoint_dir() -> Path:
    return Path(os.environ.get("INTERAGENT_CHECKPOINTS", REPO_ROOT / "checkpoints"))


ROLLOUTS_VERSION = "v2"
"""The collection the shipped Inter-DiT models learnt from (see tracking/collect.py)."""


def rollouts_dir() -> Path:
    return data_dir() / "rollouts" / ROLLOUTS_VERSION
