"""Baselines next to Inter-DiT: methods a user can run in its place and compare side by side.

Each "make a clip, then track it" baseline is a clip source followed by the shipped tracker
(`retrieval.TrackedClipController`; CLoSD's `closd.CLoSDController` replans the clip from the
simulation as it goes); `tracked_controller` builds one by its variant name."""

from __future__ import annotations

from pathlib import Path

RETRIEVAL = "retrieval"
"""The variant name of retrieval + tracker (`baselines.retrieval`) in `generate --variant`,
`dit eval --variant` and the studio's variant list."""
INTERGEN = "intergen"
"""The variant name of InterGen++ (`baselines.kinematic`: a kinematic two-person diffusion
model whose motion the tracker follows)."""
INTERMASK = "intermask"
"""The variant name of InterMask++ (`baselines.masked`: a VQ tokeniser and a masked transformer
over the pair's tokens, its decoded motion followed by the tracker)."""
CLOSD = "closd"
"""The variant name of CLoSD (`baselines.closd`: InterGen++'s denoiser replanning from the
simulation every second, in closed loop with the tracker)."""
TRACKER_FILE = "tracker.safetensors"
FILES = {RETRIEVAL: TRACKER_FILE, INTERGEN: "intergen.safetensors", INTERMASK: "intermask.safetensors", CLOSD: "intergen.safetensors"}
"""The shipped file that stands for each baseline (with the tracker beside it)."""
_INTERGEN_HINT = "interagent baseline train intergen, then interagent baseline export"
HINTS = {RETRIEVAL: "interagent track export", INTERGEN: _INTERGEN_HINT, CLOSD: _INTERGEN_HINT,
         INTERMASK: "interagent baseline train intermask, then interagent baseline export"}


def tracked_controller(name: str, folder: str | Path, parts: tuple | None = None, lib=None, encoder=None, generator: str | Path | None = None,
                       **settings):  # fmt: skip
    """The `TrackedClipController` of baseline `name` from the shipped files in `folder`; `parts`
    (from `load_baseline_parts`) reuses loaded models; `generator` is another file of a
    generating baseline's model (a run's, before shipping). FileNotFoundError names what is missing."""
    from interagent.baselines.closd import CLoSDController
    from interagent.baselines.retrieval import TrackedClipController

    tracker, env_cfg, source, meta = parts or load_baseline_parts(name, folder, lib, encoder, generator)
    return (CLoSDController if name == CLOSD else TrackedClipController)(tracker, env_cfg, source, meta, **settings)


def load_baseline_parts(name: str, folder: str | Path, lib=None, encoder=None, generator: str | Path | None = None) -> tuple:
    """(tracker, its env config, the clip source, metadata) of baseline `name`: what every
    controller of it shares (retrieval: over `lib`'s train clips, the default library and the
    packaged encoder unless given; a generating baseline: its shipped model, or `generator`)."""
    from interagent.tracking.policy import load_tracker

    if name not in FILES:
        raise ValueError(f"unknown baseline {name!r}; baselines: {', '.join(FILES)}")
    if generator is not None and name == RETRIEVAL:
        raise ValueError("retrieval generates nothing: it takes no generator file")
    folder = Path(folder)
    model_file = Path(generator) if generator is not None else folder / FILES[name]
    for f in {folder / TRACKER_FILE, model_file}:
        if not f.is_file():
            raise FileNotFoundError(f"{name} needs {f}; make it with `{HINTS[name] if f == model_file else HINTS[RETRIEVAL]}`")
    tracker, env_cfg, meta = load_tracker(folder / TRACKER_FILE)
    info = {"step": meta.get("env_steps"), "tracker": str(folder / TRACKER_FILE)}
    if name == RETRIEVAL:
        from interagent.baselines.retrieval import ClipRetriever
        from interagent.model.text import make_text_encoder
        from interagent.motion.library import MotionLibrary

        return tracker, env_cfg, ClipRetriever(lib or MotionLibrary.open_default(), encoder or make_text_encoder("minilm")), info
    from interagent.checkpoint import file_hash

    source = generator_from_checkpoint(model_file, encoder)
    return tracker, env_cfg, source, {**info, "step": source.step, "tracker_env_steps": info["step"], "generator": str(model_file),
                                      "generator_hash": file_hash(model_file)}  # fmt: skip


def baseline_names(folder: str | Path) -> list[str]:
    """The baselines whose shipped files are all in `folder`."""
    folder = Path(folder)
    return [n for n, f in FILES.items() if (folder / f).is_file() and (folder / TRACKER_FILE).is_file()]


def generator_from_checkpoint(path: str | Path, encoder=None, guidance: float | None = None):
    """The clip source of a generating baseline's file, by the kind its metadata names: InterGen++'s
    `kinematic.ClipGenerator` or InterMask++'s `masked.TokenGenerator`; `guidance` overrides its own."""
    from interagent.baselines import kinematic, masked
    from interagent.checkpoint import read_kind

    kind = read_kind(path)
    if kind not in (kinematic.KIND, masked.KIND):
        raise ValueError(f"{path} is no generating baseline's model (its kind: {kind!r}); expected {kinematic.KIND} or {masked.KIND}")
    gen = (kinematic.ClipGenerator if kind == kinematic.KIND else masked.TokenGenerator).from_checkpoint(path, encoder)
    if guidance is not None:
        gen.guidance = guidance
    return gen
