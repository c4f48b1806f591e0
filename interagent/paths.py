"""Where the project keeps data and checkpoints (override with INTERAGENT_DATA / INTERAGENT_CHECKPOINTS)."""

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def data_dir() -> Path:
    return Path(os.environ.get("INTERAGENT_DATA", REPO_ROOT / "data"))


def checkpoint_dir() -> Path:
    return Path(os.environ.get("INTERAGENT_CHECKPOINTS", REPO_ROOT / "checkpoints"))


ROLLOUTS_VERSION = "v2"
"""The collection the shipped Inter-DiT models learnt from (see tracking/collect.py)."""


def rollouts_dir() -> Path:
    return data_dir() / "rollouts" / ROLLOUTS_VERSION
