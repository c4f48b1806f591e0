"""The lead-in: a prompt's first seconds tracked from a training clip of its kind, then Inter-DiT.

Beyond the paper. From the standing start the two people are alike, and two denoising steps
sample close to the conditional mean of the window: both agents doing half of a one-sided act,
or nothing (lab notes, "Who acts"). Once the history shows an act under way the model carries it
on: teacher-forced it predicts the kicker from 0.2 s into a kick. So the closed loop can begin
each prompt the way the data begins it. With a lead-in of S seconds, the tracker follows the
first S seconds of the training clip the prompt reads as, and Inter-DiT drives from there with
that start in its history. The prompt's clock runs from the prompt, so the model reads S seconds
at the hand-over, as it does at that frame of the clip's rollouts.

Which clip: the prompt's kind as `model.text.NearestTextEncoder` reads it (the kind whose
training clips' phrasings have the nearest mean embedding: the right kind for 29 of the 34 val
paraphrases), then, among that kind's training clips, those with the text nearest the prompt;
the episode's seed picks one of them (`baselines.retrieval.ClipRetriever` holds the texts).

Where: a prompt that opens an episode starts the pair where its clip starts (the rest pose at
the clip's own gap), as retrieval + tracker does; a later prompt turns and shifts the clip onto
the pair where it stands (`baselines.retrieval.anchored`). An episode with a pinned agent has no
lead-in (the tracker follows both agents of a clip). With `before_act_s` each lead-in also ends
that long before its clip's act first passes the kind's test (`act_frame`), so the act itself is
always the model's. The balance guard watches from the
hand-over: the tracker follows clips of the data, 95 % of which it tracks without a fall.

Rows: the lead-in keeps one reference per row of a batched closed loop (`batched_control`), one
row for the single controller.
"""

from __future__ import annotations

import numpy as np
import torch

from interagent.rules import check_prompt
from interagent.sim import constants as C


class LeadIn:
    """The lead-in of `seconds` for `rows` rows: `choose(prompt, seed)` picks a prompt's clip,
    `start(rows, clips, qpos_now)` begins rows' lead-ins on their clips, `active(rows,
    clock_steps)` says which are in theirs, and `targets(me, rows, clock_steps)` gives their PD
    targets: the tracker following the clip's next frame (`plan_tracking.StateFollower`). With
    `before_act_s` each row's lead-in is as long as its clip allows (`row_steps`)."""

    def __init__(self, seconds: float, follower, retriever, rows: int = 1, before_act_s: float | None = None):
        from interagent.model.text import NearestTextEncoder

        self.seconds = checked_lead_in_s(seconds)
        if before_act_s is not None and not (np.isfinite(before_act_s) and before_act_s >= 0.0):
            raise ValueError(f"the lead-in's margin before the act must be a number of seconds >= 0, got {before_act_s}")
        self.before_act_s = before_act_s
        self.follower, self.retriever, self.rows = follower, retriever, rows
        self.row_steps = np.full(rows, self.steps)  # per row, its lead-in's length (control steps)
        self._act_frames: dict[str, int] = {}
        self.kind_of_text = retriever.kinds[retriever.owners]
        groups: dict[str, list[str]] = {}
        for kind, text in zip(self.kind_of_text, retriever.texts):
            groups.setdefault(str(kind), []).append(text)
        self.kinds = NearestTextEncoder(retriever.encoder, {k: list(dict.fromkeys(v)) for k, v in groups.items()})  # the kinds' phrasings in the library
        self.on = np.zeros(rows, bool)

    @classmethod
    def beside(cls, path, seconds: float, encoder, rows: int = 1, lib=None, before_act_s: float | None = None) -> LeadIn:
        """The lead-in of the Inter-DiT checkpoint at `path`: the tracker beside it (else the
        shipped one, `control.follower_beside`) and the motion library's training clips
        (the default library unless `lib`); FileNotFoundError names what is missing."""
        from interagent.baselines.retrieval import ClipRetriever
        from interagent.control import follower_beside
        from interagent.motion.library import MotionLibrary

        try:
            lib = lib or MotionLibrary.open_default()
        except FileNotFoundError as err:
            raise FileNotFoundError(f"the lead-in follows training clips: {err} (or run with --lead-in 0)") from None
        return cls(seconds, follower_beside(path), ClipRetriever(lib, encoder), rows, before_act_s)

    @property
    def steps(self) -> int:
        """The lead-in's length in control steps."""
        return int(round(self.seconds * C.CONTROL_HZ))

    def choose(self, prompt: str, seed: int = 0):
        """(clip, record) for `prompt`: a training clip of the prompt's kind whose text is the
        kind's nearest to it, the `seed`-th of those that carry it (see the module's docstring);
        the record names the clip, its kind, the text and its cosine."""
        r = self.retriever
        prompt = check_prompt(prompt)
        kind = self.kinds.kinds([prompt])[0]
        q = torch.nn.functional.normalize(r.encoder.encode([prompt]).float(), dim=-1)[0]
        sims = (r.emb @ q).numpy().astype(np.float64)
        sims = np.where(self.kind_of_text == kind, sims, -2.0)
        best = sims.max()
        owners = list(dict.fromkeys(r.owners[np.flatnonzero(sims >= best - 1e-6)].tolist()))  # the clips carrying the nearest text
        owner = owners[int(seed) % len(owners)]
        k = int(np.flatnonzero((r.owners == owner) & (sims >= best - 1e-6))[0])
        clip = r.lib.get(r.ids[owner])
        return clip, {"clip": clip.clip_id, "kind": clip.kind, "text": r.texts[k], "similarity": round(float(best), 3),
                      "seconds": round(self._length(clip) / C.CONTROL_HZ, 3)}

    def start(self, rows, clips: list, qpos_now: np.ndarray | None = None) -> None:
        """Rows `rows` begin their lead-ins on `clips`: as they are where the episode opens
        (`qpos_now` None: the pair stands at the clip's first frame), else turned and shifted
        onto the pair where it stands (qpos_now (k, 2, 35))."""
        from interagent.baselines.retrieval import anchored

        rows = np.asarray(rows)
        frames = self.steps + 2  # the reference's frames: the clip's first, and one past the lead-in's last step
        refs = []
        for k, clip in enumerate(clips):
            if qpos_now is not None:
                clip = anchored(clip, np.asarray(qpos_now, np.float64)[k, :, :2])
            q = clip.qpos()[:frames].astype(np.float64)
            refs.append(np.concatenate([q, np.repeat(q[-1:], frames - len(q), 0)]) if len(q) < frames else q)
        self.follower.follow(rows, np.stack(refs), self.rows)
        self.on[rows] = True
        self.row_steps[rows] = [self._length(clip) for clip in clips]

    def _length(self, clip) -> int:
        """A lead-in's length on `clip` (control steps): the lead-in's, or with `before_act_s`
        that long before the clip's act first passes its kind's test, if sooner."""
        if self.before_act_s is None:
            return self.steps
        return max(0, min(self.steps, self.act_frame(clip) - int(round(self.before_act_s * C.CONTROL_HZ))))

    def act_frame(self, clip) -> int:
        """The first frame count at which `clip`'s prefix passes its kind's interaction test
        (`evaluation.interaction.acted_out`; the clip's length where it never does)."""
        from interagent.evaluation.interaction import acted_out
        from interagent.metrics import body_positions_from_qpos

        if clip.clip_id not in self._act_frames:
            pos = body_positions_from_qpos(clip.qpos().astype(np.float64))
            lo, hi = 1, len(pos)
            if not acted_out(clip.kind, pos):
                lo = len(pos)
            while lo < hi:  # a prefix that passes stays passing when it grows: the first one, by halving
                mid = (lo + hi) // 2
                lo, hi = (lo, mid) if acted_out(clip.kind, pos[:mid]) else (mid + 1, hi)
            self._act_frames[clip.clip_id] = lo
        return self._act_frames[clip.clip_id]

    def stop(self, rows) -> None:
        """Rows `rows` have no lead-in (a pinned agent, a prompt without one)."""
        self.on[np.asarray(rows)] = False

    def active(self, rows, clock_steps) -> np.ndarray:
        """Which of `rows` are within their lead-in at their prompt's clock (control steps)."""
        rows = np.asarray(rows)
        return self.on[rows] & (np.asarray(clock_steps) < self.row_steps[rows])

    def targets(self, me, rows, clock_steps) -> np.ndarray:
        """PD targets (k, 2, 28) of `rows`, in their lead-ins, at their prompt's clock
        (control steps): the tracker following the clip's next frame from the pair's simulated
        body states `me` (k, 2, 15, ·), as retrieval + tracker follows it."""
        return self.follower.targets(me, np.asarray(rows), np.asarray(clock_steps) + 1)


def checked_lead_in_s(seconds) -> float:
    """A lead-in's length (s), refused unless finite and in [0, rules.MAX_LEAD_IN_S]."""
    from interagent.rules import MAX_LEAD_IN_S

    seconds = float(seconds)
    if not (np.isfinite(seconds) and 0.0 <= seconds <= MAX_LEAD_IN_S):
        raise ValueError(f"the lead-in must last between 0 and {MAX_LEAD_IN_S:g} s, got {seconds}")
    return seconds
