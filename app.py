"""InterAgent Studio in the browser: python app.py [--host H] [--port P] [--motions PATH]
[--checkpoints DIR] [--threads N] [--inference PATH]. Runs the shipped Inter-DiT checkpoints live from a prompt."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from interagent.control import Episode
from interagent.motion.clip import MotionClip
from interagent.motion.library import MotionLibrary, PreviewLibrary
from interagent.motion.texts import HELD_OUT, TRAIN, fill
from interagent.rules import INFERENCE_PATHS
from ui.studio import ClipSource, create_studio
from ui.variants import VariantStore


class NpzClips:
    """Clips saved with MotionClip.save, or episodes written by `interagent generate` (played
    back with their SIG attention): one .npz file, or a folder of them."""

    def __init__(self, path: Path) -> None:
        files = [path] if path.is_file() else sorted(path.glob("*.npz"))
        if not files:
            raise SystemExit(f"--motions {path}: no .npz clip files there")
        self._clips = {c.clip_id: c for c in map(_load_npz, files)}

    def clip_ids(self) -> list[str]:
        return list(self._clips)

    def get(self, clip_id: str) -> MotionClip:
        return self._clips[clip_id]




def _load_npz(path: Path) -> MotionClip:
    """A clip file, or an episode file turned into a clip that carries its attention."""
    with np.load(path, allow_pickle=False) as z:
        is_episode = "info" in z.files
    if not is_episode:
        return MotionClip.load(path)
    ep = Episode.load(path)
    clip = ep.to_clip(f"episode:{path.stem}")
    clip.attention = np.asarray(ep.attention, dtype=np.float32)  # (T, layers, 2, heads, 15, 15)
    return clip


def example_prompts() -> list[str]:
    """Held-out paraphrases first (wording the model never saw), then the training texts."""
    held = [fill(t, "right") for texts in HELD_OUT.values() for t in texts]
    train = [fill(t, "right") for texts in TRAIN.values() for t in texts]
    return list(dict.fromkeys(held + train))


def open_clips(motions: str | None) -> ClipSource:
    """--motions: a library folder (with manifest.json), a clip .npz file or a folder of them.
    Without it: the newest library under data/motions, or a preview of every kind if none is built."""
    if motions:
        path = Path(motions)
        return MotionLibrary.open(path) if (path / "manifest.json").is_file() else NpzClips(path)
    try:
        return MotionLibrary.open_default()
    except FileNotFoundError as err:
        print(f"[studio] {err}\n[studio] showing a preview (one clip per kind) meanwhile")
        return PreviewLibrary()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on")
    parser.add_argument("--port", type=int, default=8080, help="port to listen on")
    parser.add_argument("--motions", metavar="PATH", help="a motion library folder, or clip .npz file(s)")
    parser.add_argument("--checkpoints", metavar="DIR", help="folder of inter_dit_<variant>.safetensors (default: checkpoints/)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads for sampling, in each live run's process (default 1: the model's many small operations gain little from a second thread, "
                        "which then fights the page server and any other process for the cores)")  # fmt: skip
    parser.add_argument("--inference", choices=INFERENCE_PATHS, default="fast",
                        help="how Inter-DiT runs: fast (the default: eager), compiled (about 1.35x faster once compiled, but each variant "
                        "is compiled as it loads, a minute or more per variant and process) or reference")  # fmt: skip
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    variants = VariantStore(args.checkpoints, threads=args.threads, inference=args.inference)
    print(f"[studio] variants: {', '.join(variants.names()) or 'none (clip playback only)'}")
    app = create_studio(open_clips(args.motions), host=args.host, port=args.port, variants=variants, examples=example_prompts(),
                        gap_from_prompt=True)  # fmt: skip
    app.warm_prompt_reading()
    print(f"[studio] open http://{args.host}:{args.port} (Ctrl-C to stop)")
    app.serve_forever()


if __name__ == "__main__":
    main()
