"""The versioned motion library on disk: build it, list it, load clips.

Layout of `data/motions/v<version>/` (the generator's newest version by default):
  manifest.json     version, seed, clip count, counts per kind and split, quality statistics
  <split>.npz       the clips of one split, concatenated: root_pos, root_quat, dof, offsets, meta
  paraphrases.json  held-out paraphrased texts per kind, and one per test clip

Splits are deterministic: within each kind, clip i goes to test when i % 10 == 0, to val when
i % 10 == 1, else to train. Every clip's parameters come from its own seed
(seed, kind, i), so a clip does not depend on how many workers built the library.
A build writes into a temporary folder and renames it into place at the end: an interrupted
build never damages the library that was there.
"""

from __future__ import annotations

import json
import multiprocessing
import shutil
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
from tqdm import tqdm

from interagent import paths
from interagent.motion import generator as G
from interagent.motion.clip import MotionClip, MotionFormatError
from interagent.motion.texts import HELD_OUT, fill

SPLITS = ("train", "val", "test")
MAX_FIX_TRIES = 6


def split_of(index: int) -> str:
    return "test" if index % 10 == 0 else "val" if index % 10 == 1 else "train"


def version_name(version: int = G.GENERATOR_VERSION) -> str:
    return f"v{version}"


def _build_clip(task: tuple[int, str, int, int]) -> tuple[MotionClip, dict]:
    """Generate one clip and push the agents apart until they no longer interpenetrate."""
    from interagent.motion.validate import PENETRATION_TOL

    seed, kind, index, version = task
    rng = np.random.default_rng([seed, list(G.KINDS).index(kind), index])
    params = G.sample_params(kind, rng)
    texts = G.pick_texts(kind, params["hand"], rng)
    clip_id = f"{kind}_{index:04d}"
    checker = _checker()
    found = 0
    for attempt in range(MAX_FIX_TRIES):
        clip, diag = G.generate(kind, params, clip_id, texts, version)
        report = checker.check(clip, diag["planted"])
        if report["penetration_m"] <= PENETRATION_TOL:
            break
        found += 1
        params = dict(params, distance=params["distance"] + report["penetration_m"] + 0.01)
    report.update(reach_error_m=diag["reach_error_m"], penetration_found=found,
                  penetration_fixed=found if report["penetration_m"] <= PENETRATION_TOL else found - 1)  # fmt: skip
    clip.params = dict(clip.params, distance=params["distance"])
    return clip, report


_CHECKER = None


def _checker():
    global _CHECKER  # one MuJoCo world per worker process
    if _CHECKER is None:
        from interagent.motion.validate import ClipChecker

        _CHECKER = ClipChecker()
    return _CHECKER


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)  # one per worker process: the workers are the parallelism


def _tasks(n_clips: int, seed: int, version: int = G.GENERATOR_VERSION) -> list[tuple[int, str, int, int]]:
    kinds = list(G.KINDS)
    per = [n_clips // len(kinds) + (1 if k < n_clips % len(kinds) else 0) for k in range(len(kinds))]
    return [(seed, kind, i, version) for kind, n in zip(kinds, per) for i in range(n)]


def build_dataset(out: str | Path | None = None, n_clips: int = 1200, seed: int = 0, workers: int = 2, progress: bool = True,
                  version: int = G.GENERATOR_VERSION) -> dict:  # fmt: skip
    """Generate, check and write the library of generator `version`; returns the manifest."""
    if n_clips < len(G.KINDS):
        raise ValueError(f"--clips must be at least {len(G.KINDS)} (one per kind), got {n_clips}")
    G.check_version(version)
    out = Path(out) if out else paths.data_dir() / "motions" / version_name(version)
    tasks = _tasks(n_clips, seed, version)
    start = time.time()
    # Workers are spawned, never forked: a fork copies a process whose other threads (OpenMP's,
    # torch.compile's) may hold locks, and the child's first parallel op then waits forever.
    with multiprocessing.get_context("spawn").Pool(workers, _one_thread) if workers > 1 else nullcontext() as pool:
        built = pool.imap(_build_clip, tasks, chunksize=4) if pool else map(_build_clip, tasks)
        results = list(tqdm(built, total=len(tasks), desc="build clips", unit="clip", disable=not progress))
    by_split: dict[str, list[MotionClip]] = {s: [] for s in SPLITS}
    reports: dict[str, dict] = {}
    for (_, kind, index, _), (clip, report) in zip(tasks, results):
        by_split[split_of(index)].append(clip)
        reports[clip.clip_id] = report
    manifest = _manifest(by_split, reports, n_clips, seed, time.time() - start, version)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))
    try:
        for split, clips in by_split.items():
            _write_split(tmp / f"{split}.npz", clips)
        (tmp / "paraphrases.json").write_text(json.dumps(_paraphrases(by_split["test"], seed), indent=1))
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return dict(manifest, path=str(out))


def _manifest(by_split, reports, n_clips, seed, seconds, version) -> dict:
    counts = {kind: {s: 0 for s in SPLITS} for kind in G.KINDS}
    frames = {kind: [] for kind in G.KINDS}
    for split, clips in by_split.items():
        for c in clips:
            counts[c.kind][split] += 1
            frames[c.kind].append(c.num_frames)
    rep = list(reports.values())
    stat = lambda key, fn=np.mean: round(float(fn([r[key] for r in rep])), 4)  # noqa: E731
    return {
        "version": version_name(version),
        "generator_version": version,
        "seed": seed,
        "clips": n_clips,
        "fps": G.FPS,
        "build_seconds": round(seconds, 1),
        "splits": {s: len(c) for s, c in by_split.items()},
        "kinds": counts,
        "mean_frames": {k: round(float(np.mean(v)), 1) for k, v in frames.items()},
        "quality": {
            "penetration_violations_found": int(sum(r["penetration_found"] for r in rep)),
            "penetration_violations_fixed": int(sum(r["penetration_fixed"] for r in rep)),
            "clips_still_penetrating": int(sum(r["penetration_found"] > r["penetration_fixed"] for r in rep)),
            "max_penetration_m": stat("penetration_m", np.max),
            "max_floor_penetration_m": stat("floor_penetration_m", np.max),
            "mean_skate_mm_per_frame": stat("skate_mm_per_frame"),
            "max_float_mm": stat("float_mm", np.max),
            "mean_com_outside_m": stat("com_outside_m"),
            "max_joint_speed_rad_s": stat("max_joint_speed", np.max),
            "mean_reach_error_m": stat("reach_error_m"),
        },
        "per_clip": reports,
    }


def _paraphrases(test_clips, seed) -> dict:
    rng = np.random.default_rng([seed, 99])
    per_clip = {}
    for c in test_clips:
        pool = HELD_OUT[c.kind]
        per_clip[c.clip_id] = fill(pool[int(rng.integers(len(pool)))], c.params.get("hand", "right"))
    kinds = {k: sorted({fill(t, h) for t in v for h in ("right", "left")}) for k, v in HELD_OUT.items()}
    return {"kinds": kinds, "test_clips": per_clip}


def _write_split(path: Path, clips: list[MotionClip]) -> None:
    offsets = np.cumsum([0] + [c.num_frames for c in clips])
    meta = [{"clip_id": c.clip_id, "kind": c.kind, "texts": c.texts, "fps": c.fps, "params": c.params} for c in clips]
    cat = lambda name: np.concatenate([getattr(c, name) for c in clips]) if clips else np.zeros((0, 2, 1), np.float32)  # noqa: E731
    np.savez_compressed(
        path, root_pos=cat("root_pos"), root_quat=cat("root_quat"), dof=cat("dof"), offsets=offsets,
        meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
    )  # fmt: skip


class MotionLibrary:
    """Read access to a built library: `clip_ids(split)`, `get(clip_id)`, `summary()`."""

    def __init__(self, path: Path, manifest: dict, splits: dict[str, dict], paraphrases: dict):
        self.path = path
        self.manifest = manifest
        self._splits = splits
        self.paraphrases = paraphrases
        self._index = {m["clip_id"]: (s, k) for s, d in splits.items() for k, m in enumerate(d["meta"])}

    @classmethod
    def open(cls, path: str | Path) -> MotionLibrary:
        path = Path(path)
        manifest_path = path / "manifest.json"
        if not manifest_path.is_file():
            raise FileNotFoundError(f"no motion library at {path} (missing {manifest_path.name}); build one with `interagent motions build`")
        try:
            manifest = json.loads(manifest_path.read_text())
            splits = {}
            for s in SPLITS:
                with np.load(path / f"{s}.npz", allow_pickle=False) as z:
                    splits[s] = {k: z[k] for k in ("root_pos", "root_quat", "dof", "offsets")}
                    splits[s]["meta"] = json.loads(bytes(z["meta"]).decode())
            paraphrases = json.loads((path / "paraphrases.json").read_text())
        except FileNotFoundError as err:
            raise FileNotFoundError(f"motion library {path} is incomplete: {err.filename} is missing; rebuild it with `interagent motions build`") from err
        except (OSError, ValueError, KeyError) as err:
            raise MotionFormatError(f"motion library {path} is corrupt ({err}); rebuild it with `interagent motions build`") from err
        return cls(path, manifest, splits, paraphrases)

    @classmethod
    def open_version(cls, version: str) -> MotionLibrary:
        """The library of one generator version under data/motions (e.g. the one a tracker learnt)."""
        path = paths.data_dir() / "motions" / version
        if not (path / "manifest.json").is_file():
            number = version[1:] if version[1:].isdigit() else "N"
            raise FileNotFoundError(f"no motion library {version} at {path}; build it with `interagent motions build --version {number}`")
        return cls.open(path)

    @classmethod
    def open_default(cls) -> MotionLibrary:
        root = paths.data_dir() / "motions"
        versions = sorted((p for p in root.glob("v*") if (p / "manifest.json").is_file()), key=lambda p: int(p.name[1:]) if p.name[1:].isdigit() else -1)
        if not versions:
            raise FileNotFoundError(f"no motion library under {root}; build one with `interagent motions build`")
        return cls.open(versions[-1])

    def clip_ids(self, split: str | None = None, kind: str | None = None) -> list[str]:
        """The clips of a split (all splits by default), of one interaction kind if given."""
        if split is not None and split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; splits are {', '.join(SPLITS)}")
        return [m["clip_id"] for s in ([split] if split else SPLITS) for m in self._splits[s]["meta"] if kind is None or m["kind"] == kind]

    def split(self, clip_id: str) -> str:
        return self._lookup(clip_id)[0]

    def _lookup(self, clip_id: str) -> tuple[str, int]:
        if clip_id not in self._index:
            raise KeyError(f"unknown motion {clip_id!r} in {self.path}; see `interagent motions list`")
        return self._index[clip_id]

    def get(self, clip_id: str) -> MotionClip:
        s, k = self._lookup(clip_id)
        d = self._splits[s]
        a, b = int(d["offsets"][k]), int(d["offsets"][k + 1])
        m = d["meta"][k]
        return MotionClip(m["clip_id"], m["kind"], m["texts"], d["root_pos"][a:b], d["root_quat"][a:b], d["dof"][a:b], m["fps"], m["params"])

    def texts(self, split: str | None = None) -> list[str]:
        return sorted({t for s in ([split] if split else SPLITS) for m in self._splits[s]["meta"] for t in m["texts"]})

    def summary(self) -> dict:
        m = self.manifest
        return {
            "path": str(self.path),
            "version": m["version"],
            "clips": m["clips"],
            "splits": m["splits"],
            "kinds": m["kinds"],
            "mean_frames": m["mean_frames"],
            "quality": m["quality"],
            "held_out_paraphrases": sum(len(v) for v in self.paraphrases["kinds"].values()),
        }


class PreviewLibrary:
    """A few clips of every kind generated in memory (about a second): what the studio shows
    before `interagent motions build` has written the full library."""

    def __init__(self, per_kind: int = 1, seed: int = 0):
        self._clips = {}
        for task in _tasks(per_kind * len(G.KINDS), seed):
            clip, _ = _build_clip(task)
            self._clips[clip.clip_id] = clip

    def clip_ids(self, split: str | None = None) -> list[str]:
        return list(self._clips)

    def get(self, clip_id: str) -> MotionClip:
        if clip_id not in self._clips:
            raise KeyError(f"unknown motion {clip_id!r} in the preview library")
        return self._clips[clip_id]
