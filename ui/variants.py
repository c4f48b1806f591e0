"""The Inter-DiT variants the studio can run: shipped checkpoints, loaded once and kept."""

from __future__ import annotations

import functools
import json
import threading
from collections.abc import Callable
from pathlib import Path

from interagent import paths
from interagent.baselines import FILES as BASELINES
from interagent.baselines import TRACKER_FILE, baseline_names
from interagent.guard import policy_candidates
from interagent.rules import EXECUTION_SUFFIXES, INFERENCE_PATHS, split_execution

PREFIX = "inter_dit_"
RATIOS = {"3/4": 0.75, "1/4": 0.25, "1/8": 0.125, "1": 1.0}
"""Inference-time SIG keep ratios offered for the main model: "sig3@1/4" is the sig3 checkpoint
(trained at 1/2) keeping a quarter of the edges per query."""
TRACKED, BLENDED = EXECUTION_SUFFIXES
"""Suffixes of a variant run with the shipped tracker (`interagent.plan_tracking`):
"sig3_dagger+tracked" follows the predicted states; "sig3_dagger+blended" executes the actions
with the legs' targets pulled towards the tracker's."""
FOLLOWED_VARIANTS = ("sig3_wide", "sig3_act_dagger", "sig3_act", "sig3", "sig3_dagger")
"""The Inter-DiT variants offered with the tracked and blended executions too (where the tracker is shipped)."""
OPENING = "sig3_wide" + BLENDED
"""The variant the studio opens on where it is shipped: of every Inter-DiT variant and
execution measured on the val texts, the one that acts out the most prompts standing."""


def split_variant(name: str) -> tuple[str, str, str]:
    """A studio variant name -> (its checkpoint's variant, SIG keep ratio or "", execution):
    "sig3@1/4" -> ("sig3", "1/4", "actions"), "sig3+blended" -> ("sig3", "", "blended")."""
    name, execution = split_execution(name)
    variant, _, ratio = name.partition("@")
    return variant, ratio, execution


def checkpoint_variant(name: str) -> str:
    """The checkpoint a studio variant name runs: "sig3@1/4" and "sig3+tracked" run sig3's."""
    return split_variant(name)[0]


def make_hint(variant: str) -> str:
    return (f"make it with `interagent dit train --variant {variant}` and then "
            f"`interagent dit export --run runs/dit_{variant} --out checkpoints/{PREFIX}{variant}.safetensors --half`")  # fmt: skip


class VariantStore:
    """Lists `checkpoints/inter_dit_<variant>.safetensors` and builds controllers from them
    (model weights loaded once per variant, the text encoder once for all). `inference` is
    the controllers' inference path (rules.INFERENCE_PATHS): "fast" by default; with "compiled" each
    variant is compiled for both of its call shapes as it loads (`app.py --inference compiled`)."""

    def __init__(self, folder: str | Path | None = None, threads: int | None = None, inference: str = "fast"):
        if inference not in INFERENCE_PATHS:
            raise ValueError(f"unknown inference path {inference!r}; paths: {', '.join(INFERENCE_PATHS)}")
        self.folder = Path(folder) if folder else paths.checkpoint_dir()
        self.threads, self.inference = threads, inference
        self._models: dict[str, tuple] = {}
        self._encoders: dict[str, object] = {}
        self._gaps: dict[str, float] | None = None  # each kind's median start gap (m), read once (`prompt_start`)
        self._lock = threading.Lock()

    def names(self) -> list[str]:
        """The shipped Inter-DiT variants (the main model first), the followed ones' tracked
        and blended executions, the main model's SIG ratios, and the baselines whose files are
        shipped with the tracker (baselines.FILES); OPENING, where shipped, comes before all."""
        found = sorted(p.name[len(PREFIX) : -len(".safetensors")] for p in self.folder.glob(f"{PREFIX}*.safetensors"))
        main = [n for n in found if n == "sig3"]
        baseline = baseline_names(self.folder)
        tracked = [n + s for n in FOLLOWED_VARIANTS if n in found for s in (BLENDED, TRACKED)] if (self.folder / TRACKER_FILE).is_file() else []
        names = main + [n for n in found if n != "sig3"] + tracked + [f"sig3@{r}" for r in RATIOS if main] + baseline
        return sorted(names, key=lambda n: n != OPENING)  # the opening variant first, the others in their order

    def path(self, variant: str) -> Path:
        return self.folder / f"{PREFIX}{variant}.safetensors"

    def describe(self, variant: str) -> dict:
        """The checkpoint's metadata (config, steps, measured quality), without the weights."""
        meta = self.path(variant).with_suffix(".json")
        return json.loads(meta.read_text()) if meta.is_file() else {}

    def _own(self, variant: str, key: str, default: float) -> float:
        """The setting `key` of the variant's checkpoint config (its metadata's `model_config`),
        or `default` where the metadata is missing or unreadable (loading the model then says why)."""
        try:
            return float(self.describe(checkpoint_variant(variant)).get("model_config", {}).get(key, default))
        except (OSError, ValueError, TypeError, AttributeError):
            return default

    def guidance(self, variant: str, default: float = 7.0) -> float:
        """The guidance scale the variant's checkpoint samples with, or `default` (`_own`)."""
        return self._own(variant, "guidance", default)

    def onset(self, variant: str) -> tuple[float, float]:
        """(seconds, guidance) of the onset sampler the variant's checkpoint opens a prompt with
        (its metadata; 0 seconds: none), the config's defaults where the metadata says nothing."""
        from interagent.model.config import InterDiTConfig

        default = InterDiTConfig()
        try:
            cfg = self.describe(checkpoint_variant(variant)).get("model_config", {})
            return float(cfg.get("onset_s", default.onset_s)), float(cfg.get("onset_guidance", default.onset_guidance))
        except (OSError, ValueError, TypeError, AttributeError):
            return float(default.onset_s), float(default.onset_guidance)

    def lead_in(self, variant: str) -> float:
        """Seconds of the lead-in the variant's checkpoint opens a prompt with (0: none, and for
        a baseline or a checkpoint whose metadata says nothing; `_own`)."""
        return self._own(variant, "lead_in_s", 0.0)

    def temperature(self, variant: str) -> float:
        """The sampler temperature a variant starts at in the studio: 0 (noiseless windows) for a
        tracked one, whose followed windows jitter at 1 and fell the pair in most val episodes
        (lab notes, "Executing the window"); 1 for the others."""
        return 0.0 if split_variant(variant)[2] == "tracked" else 1.0

    def prompt_start(self, text: str) -> tuple[str, float] | None:
        """(kind, gap): the interaction kind the prompt reads as (`model.text.NearestTextEncoder`,
        the MiniLM encoder) and the median gap (m) the library's training clips of that kind
        start at, where the pair starts in the evaluation's episodes (`dit eval --start-gap
        data`); None without a motion library. The encoder and the gaps load once."""
        from interagent.evaluation.closed_loop import data_reference
        from interagent.model.text import NearestTextEncoder
        from interagent.motion.library import MotionLibrary
        from interagent.motion.texts import TRAIN

        with self._lock:
            if self._gaps is None:
                try:
                    lib = MotionLibrary.open_default()
                except FileNotFoundError:
                    return None
                gaps = data_reference(lib, list(TRAIN))[1]
                self._gaps = {k: g["start_m"] for k, g in gaps.items() if g["start_m"] is not None}
            if "nearest" not in self._encoders:
                self._encoders["nearest"] = NearestTextEncoder(self._minilm())
            kind = self._encoders["nearest"].kinds([text])[0]
            gap = self._gaps.get(kind)
        return None if gap is None else (kind, float(gap))

    def _minilm(self):
        """The MiniLM text encoder, loaded once (the caller holds the store's lock)."""
        from interagent.model.text import make_text_encoder

        if "minilm" not in self._encoders:
            self._encoders["minilm"] = make_text_encoder("minilm")
        return self._encoders["minilm"]

    def has_guard(self) -> bool:
        """Whether the balance guard has a policy for this folder's variants (`guard.policy_candidates`)."""
        return any(f.is_file() for f in policy_candidates(self.folder))

    def controller(self, variant: str, seed: int = 0, progress=lambda fraction, text: None, start_gap: float | None = None, guard: bool = False,
                   lead_in: float | None = None, lead_in_before_act: float | None = None):  # fmt: skip
        """A fresh Controller for `variant` (the pair `start_gap` m apart, by default the
        controller's; with `guard`, an Inter-DiT variant's agents are caught by the balance
        guard, `interagent.guard`, when shoved or about to fall; `lead_in` seconds of each
        prompt tracked from a training clip, `interagent.lead_in`, None: the variant's own, each
        ending `lead_in_before_act` seconds before its clip's act where given);
        FileNotFoundError names the command that makes it."""
        from interagent.control import DEFAULT_EXECUTE, Controller
        from interagent.model.checkpoint import LoadedModels
        from interagent.rules import REST_GAP

        if variant in BASELINES:
            return self._baseline(variant, seed, progress, REST_GAP if start_gap is None else start_gap)
        self.check(variant)
        variant, ratio, execution = split_variant(variant)
        path = self.path(variant)
        loaded = LoadedModels(self._models, self._encoders, self._lock)  # weights once per variant, the text encoder once for all
        controller = Controller.from_checkpoint(path, sig_ratio=RATIOS[ratio] if ratio else None, cache=loaded, progress=progress, seed=seed,
                                                execute=DEFAULT_EXECUTE, start_gap=REST_GAP if start_gap is None else start_gap,
                                                path=self.inference, execution=execution, guard=bool(guard), lead_in=lead_in,
                                                lead_in_before_act=lead_in_before_act)  # fmt: skip
        if self.inference == "compiled":
            progress(0.95, "compiling the model (the first time on this machine: about a minute)")
            controller.warm_up()
        return controller

    def check(self, variant: str) -> None:
        """The errors `controller` would raise at once for `variant` (an unknown SIG ratio, a
        missing checkpoint), without loading anything."""
        if variant in BASELINES:
            return
        variant, ratio, _ = split_variant(variant)
        if ratio and ratio not in RATIOS:
            raise ValueError(f"unknown SIG keep ratio {ratio!r}; choose one of {', '.join(RATIOS)}")
        if not self.path(variant).is_file():
            raise FileNotFoundError(f"no checkpoint for variant {variant!r} ({self.path(variant)}); {make_hint(variant)}")

    def live_factory(self, variant: str, seed: int, start_gap: float, guard: bool = False, lead_in: float | None = None,
                     lead_in_before_act: float | None = None) -> Callable:  # fmt: skip
        """A picklable recipe for `variant`'s controller, built in a live run's own process."""
        return functools.partial(build_controller, str(self.folder), self.inference, variant, seed, start_gap, guard=guard, lead_in=lead_in,
                                 lead_in_before_act=lead_in_before_act)  # fmt: skip

    def live_run(self, variant: str, seed: int = 0, start_gap: float | None = None, guard: bool = False, lead_in: float | None = None,
                 lead_in_before_act: float | None = None):  # fmt: skip
        """`variant` live in a process of its own (interagent/session_process.py), loading as
        this returns; the child samples on this store's threads (the caller's torch threads
        by default)."""
        import torch

        from interagent.rules import REST_GAP
        from interagent.session_process import ProcessRun

        self.check(variant)
        factory = self.live_factory(variant, seed, REST_GAP if start_gap is None else float(start_gap), guard, lead_in, lead_in_before_act)
        return ProcessRun(variant, factory, threads=self.threads or torch.get_num_threads())

    def _baseline(self, name: str, seed: int, progress, start_gap: float):
        """A baseline + the tracker; the tracker and the clip source (the library's text
        embeddings, or the kinematic model) loaded once."""
        from interagent.baselines import load_baseline_parts, tracked_controller

        with self._lock:
            if name not in self._models:
                progress(0.2, f"loading the tracker and {name}")
                self._models[name] = load_baseline_parts(name, self.folder, encoder=self._minilm())
            parts = self._models[name]
        progress(1.0, "ready")
        return tracked_controller(name, self.folder, parts=parts, seed=seed, start_gap=start_gap)


def build_controller(folder: str, inference: str, variant: str, seed: int, start_gap: float, progress=lambda fraction, text: None, guard: bool = False,
                     lead_in: float | None = None, lead_in_before_act: float | None = None):  # fmt: skip
    """`variant`'s controller from the checkpoints in `folder` (what a live run's process builds)."""
    return VariantStore(folder, inference=inference).controller(variant, seed=seed, progress=progress, start_gap=start_gap, guard=guard, lead_in=lead_in,
                                                                lead_in_before_act=lead_in_before_act)  # fmt: skip
