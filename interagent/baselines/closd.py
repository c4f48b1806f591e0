"""CLoSD for two agents: a kinematic diffusion planner in closed loop with the tracker (after
Tevet et al. 2025, "CLoSD: Closing the loop between simulation and diffusion for multi-task
character control", extended to a pair).

The planner is InterGen++'s denoiser (`kinematic.ClipGenerator`). At the prompt it plans the
whole motion, as InterGen++ does; then every `replan_s` seconds it plans again from the
simulation: the motion since the prompt began, as the pair really moved it, is inpainted into
the plan's first frames (the clean window's known frames overwritten at every denoising step,
`diffusion.sample(inpaint=...)`), and the tracker follows the new plan's future from where it
stands. The plan stays on the prompt's timeline (frame 0 is the prompt's start, as in the
clips the planner learnt from), so a replan sees how far the interaction has come.

Deviations from CLoSD, stated: its planner (DiP) is trained to continue a motion prefix; ours
is trained on whole clips and continues a prefix by inpainting; the tracker is ours, not
PHC; replanning every second (CLoSD: every 2 of 40 planned frames at 20 Hz) with fewer DDIM
steps keeps its cost on two CPU cores bearable.
"""

from __future__ import annotations

import time

import numpy as np

from interagent.baselines import CLOSD
from interagent.baselines.retrieval import TrackedClipController
from interagent.control import StepInfo
from interagent.sim import constants as C


class CLoSDController(TrackedClipController):
    """`TrackedClipController` whose clip is replanned from the simulated motion every
    `replan_s` seconds (`source` must offer `plan`, as `kinematic.ClipGenerator` does)."""

    def __init__(self, tracker, env_cfg, source, meta: dict | None = None, replan_s: float = 1.0, replan_steps: int | None = 10, **settings):
        if replan_s <= 0:
            raise ValueError(f"replan_s must be > 0, got {replan_s}")
        self.replan_every = max(1, int(round(replan_s * C.CONTROL_HZ)))
        self.replan_steps = replan_steps
        self.prompt: str | None = None
        super().__init__(tracker, env_cfg, source, meta, **settings)

    @property
    def horizon(self) -> int:
        """Control frames the planner's window spans (past it, the last plan holds)."""
        return self.bank.length[0]

    def reset(self, qpos: np.ndarray | None = None, start_gap: float | None = None) -> None:
        super().reset(qpos, start_gap)
        self.episode.meta["variant"] = CLOSD
        self.replans, self.prompt_step, self.prompt_qpos = 0, 0, self._state()[0]

    def set_prompt(self, text: str) -> None:
        super().set_prompt(text)
        self.prompt = self.followed[-1]["prompt"]
        self.prompt_step, self.prompt_qpos = self.step_count, self._state()[0]

    def past(self) -> np.ndarray:
        """The pair's qpos (T, 2, 35) from the prompt's start to now, in the world frame."""
        since = self.episode.qpos[self.prompt_step :]
        return np.concatenate([self.prompt_qpos[None], np.asarray(since)]) if since else self.prompt_qpos[None]

    def step(self) -> StepInfo:
        plan_s = 0.0
        if self.prompt is not None and self.t > 0 and self.t % self.replan_every == 0 and self.t + 1 < self.horizon:
            start = time.perf_counter()
            self._follow(self.source.plan(self.prompt, self.seed, self.past(), steps=self.replan_steps))
            self.replans += 1
            self.followed[-1]["replans"] = self.replans
            plan_s = time.perf_counter() - start
        info = super().step()
        if plan_s:
            info.timings["plan_s"] = plan_s
        return info
