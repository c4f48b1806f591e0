"""N simulated pairs driven by Inter-DiT at once: one model call for all pairs per denoising
step, one `mujoco.batch.Batch` step for all their physics (the evaluation tables, `dit eval`,
the closed-loop data of DAgger).

Each pair follows the single `control.Controller` step for step: the same history buffer,
the same sampler with its own seed's noise (drawn from its own generator, in the single
controller's order), the same inpainting of a pinned agent, the same decoding of actions and
the same fall rule, so a pair's episode is the single controller's episode with that seed to
float tolerance. What differs is only batching: a pair whose simulation turns non-finite
stops being recorded there (as `control.run_episode` stops), the others go on.

Shapes: N pairs, h history frames, L = 16 history tokens, m predicted frames.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import mujoco
import mujoco.batch
import numpy as np
import torch

from interagent.control import (
    DEFAULT_EXECUTE,
    HEAD,
    _limits,
    actor_slot,
    checked_guard,
    checked_lead_in,
    checkpoint_parts,
    decode_actions,
    decode_states,
    is_snapping,
    normalised_features,
    pin_overwrite,
    reading,
    replay_window,  # fmt: skip
    sampler_at,
    sampling_settings,
    window_shapes,
    with_follower,
    with_guard,
    with_lead_in,
)
from interagent.diffusion import CosineSchedule, sample
from interagent.model.fused import fused_or_model
from interagent.motion.clip import MotionClip, clip_qvel
from interagent.motion.rest_pose import rest_qpos
from interagent.plan_tracking import blend_targets, hold_step
from interagent.rules import REST_GAP, checked_gap, fell_from_heights
from interagent.sim import constants as C
from interagent.sim.kinematics import BodyState
from interagent.sim.scene import WorldConfig, build_world
from interagent.tracking.env import body_index, body_states


@dataclass
class Job:
    """One episode of a batch: the prompt, where it starts, its seed, an optional pinned agent
    (agent, clip: reactive mode, both agents start at the clip's first frame) and pushes as
    (control step, agent, velocity (3,) m/s added to the pelvis)."""

    text: str
    start_gap: float = REST_GAP
    seed: int = 0
    pin: tuple[int, MotionClip] | None = None
    pushes: list = field(default_factory=list)


class Planner:
    """Inter-DiT's sampling for N rows at once, each with its own history ring, text, seed,
    plan and (optionally) pinned agent: what every batched closed loop shares (this module's
    BatchedController, and the closed-loop data of `tracking.collect`).

    The rings share one write position, so a row that starts again (`reset_rows`) fills its
    whole ring with its first state, as the single controller's fresh buffer does. Beside the
    states the rings keep each frame's normalised features, computed when a sampling first
    reads the frame: a frame's features are its own (the history's 16 frames are each read by
    many samplings), so a sampling computes those of the frames remembered since the last one,
    all rows in one call, not all 16 of every row."""

    def __init__(self, model, norms: dict, text_encoder, rows: int, steps: int | None = None, guidance: float | None = None,
                 execute: int = DEFAULT_EXECUTE, rescale: float | None = None, guidance_interval: tuple[float, float] | None = None,
                 follower=None, temperature: float = 1.0, weights: np.ndarray | None = None, last_level: float | None = None,
                 guard=None, onset: tuple | None = None, lead_in=None):  # fmt: skip
        cfg = model.cfg
        self.follower = follower  # plan_tracking.StateFollower: the tracked or blended execution (targets need the rows' body states)
        # per hinge, the tracker's share of the executed target (plan_tracking.execution_weights); none given: the actions alone
        self.weights = np.zeros(C.N_DOF) if weights is None else np.asarray(weights, np.float64)
        if self.weights.any() and follower is None:
            raise ValueError("the tracker's share of the targets needs the tracker (a plan_tracking.StateFollower)")
        self.guard = guard  # guard.BalanceGuard of `rows` rows: an agent about to fall is held standing by the balance policy
        self.lead_in = checked_lead_in(lead_in, rows)  # lead_in.LeadIn of `rows` rows: a prompt's first seconds tracked from a training clip
        self.model, self.norms, self.text_encoder, self.cfg, self.n = model, norms, text_encoder, cfg, rows
        self.net = fused_or_model(model)  # the fast inference path (model/fused.py)
        self.settings = sampling_settings(cfg, steps, guidance, execute, rescale, guidance_interval, temperature, last_level, onset)
        for k, v in self.settings.items():
            setattr(self, k, v)
        self.sched = CosineSchedule(cfg.train_timesteps)
        self.offsets = np.array(cfg.history_offsets())
        self.hist_q = np.zeros((rows, cfg.history, 2, C.QPOS_PER_AGENT))
        self.hist_v = np.zeros((rows, cfg.history, 2, C.QVEL_PER_AGENT))
        self.feats = {"p": np.zeros((rows, cfg.history, 2, C.PROPRIO_DIM), np.float32), "e": np.zeros((rows, cfg.history, 2, cfg.extero_dim), np.float32)}
        self.featured = np.zeros((rows, cfg.history), bool)  # per row and slot: its features are the slot's state's
        self.slot = 0  # the rings' newest frame
        self.frames = np.zeros(rows, np.int64)  # per row, states remembered since it started: the prompt's clock in frames
        self.text = torch.zeros(rows, cfg.text_dim)
        self.generators = [torch.Generator() for _ in range(rows)]
        self.plan = np.zeros((rows, self.execute, 2, C.N_DOF))
        self.plan_pos = np.full(rows, self.execute)  # execute: empty
        # Past the prompt's clock the tracker holds a row standing (rules.HOLD_AFTER_CLOCK); None: never.
        self.hold_from = hold_step(cfg, follower is not None)
        self.holding = np.zeros(rows, bool)
        self.pins: list = [None] * rows
        self.actors = np.zeros(rows, np.int64)  # per row, the agent who acts (config.agent_roles; control.actor_slot)
        self.caught: list[list[tuple[int, int]]] = [[] for _ in range(rows)]  # per row, (agent, control step) of each take by the guard
        self.timing = {"features_s": 0.0, "sampling_s": 0.0}

    def reset_rows(self, ids, qpos: np.ndarray, qvel: np.ndarray, texts: list[str], seeds: list[int], pins: list | None = None,
                   leads: list | None = None) -> None:  # fmt: skip
        """Rows `ids` start afresh from states qpos (k, 2, 35) / qvel (k, 2, 34) with these
        prompts and seeds; pins: per row None or (agent, clip, clip qvel); leads: per row None
        or the clip its lead-in follows, the pair standing at its first frame."""
        ids = np.asarray(ids)
        self.hist_q[ids] = np.asarray(qpos)[:, None]
        self.hist_v[ids] = np.asarray(qvel)[:, None]
        first = normalised_features(np.asarray(qpos), np.asarray(qvel), self.cfg, self.norms)  # the first state's features fill the rings too
        for key, v in first.items():
            self.feats[key][ids] = v.numpy()[:, None]
        self.featured[ids] = True
        self.text[ids] = self.text_encoder.encode([t.strip() for t in texts]).float()
        for i, seed, pin in zip(ids, seeds, pins or [None] * len(ids)):
            self.generators[i].manual_seed(int(seed))
            self.pins[i] = pin
            self.actors[i] = actor_slot(pin, self.cfg)
        self.plan_pos[ids] = self.execute
        self.frames[ids] = 0
        self.holding[ids] = False
        if self.guard is not None:
            self.guard.reset(ids)
            for i in ids:
                self.caught[i] = []
        if self.lead_in is not None:
            leads = leads or [None] * len(ids)
            self.lead_in.stop(ids)
            led = [k for k, c in enumerate(leads) if c is not None]
            if led:
                self.lead_in.start(ids[led], [leads[k] for k in led])

    def remember(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Every row's newest state, (N, 2, 35) / (N, 2, 34)."""
        self.slot = (self.slot + 1) % self.cfg.history
        self.hist_q[:, self.slot], self.hist_v[:, self.slot] = qpos, qvel
        self.featured[:, self.slot] = False
        self.frames += 1

    def targets(self, ids, step: int, me=None) -> np.ndarray:
        """The next PD targets (k, 2, 28) of rows `ids` (unclipped); rows whose plan is spent
        are sampled anew, all in one model call. `step` is the control step (a pinned
        agent's replay is read from it); `me`, the rows' simulated body states (k, 2, 15, ·),
        is what the tracked execution's tracker, the balance guard and the lead-in read. Rows in
        their lead-in follow its clip (nothing sampled, the guard not watching)."""
        ids = np.asarray(ids)
        leading = self.lead_in.active(ids, self.frames[ids]) if self.lead_in is not None else np.zeros(len(ids), bool)
        if not leading.any():
            return self._model_targets(ids, step, me)
        if me is None:
            raise ValueError("the lead-in needs the rows' simulated body states")
        out = np.zeros((len(ids), 2, C.N_DOF))
        out[leading] = self.lead_in.targets(me.rows(leading), ids[leading], self.frames[ids[leading]])
        if (~leading).any():
            out[~leading] = self._model_targets(ids[~leading], step, me.rows(~leading))
        return out

    def _model_targets(self, ids: np.ndarray, step: int, me=None) -> np.ndarray:
        """`targets` of rows the model drives."""
        if self.hold_from is not None:  # rows whose prompt's clock ran out: the tracker holds them standing
            late = ids[(self.frames[ids] >= self.hold_from) & ~self.holding[ids]]
            if len(late):
                self.follower.hold(late, self.hist_q[late, self.slot], self.n)
                self.holding[late] = True
        held = self.holding[ids]
        need = ids[(self.plan_pos[ids] >= self.execute) & ~held]
        if len(need):
            self._sample(need, step)
        k = np.where(held, 0, self.plan_pos[ids])
        out = self.plan[ids, k]
        if self.weights.any():
            if me is None:
                raise ValueError("the tracked and blended executions need the rows' simulated body states")
            tracker = self.follower.targets(me, ids, k)
            out = np.where(held[:, None, None], tracker, blend_targets(out, tracker, self.weights))
        if self.guard is not None:
            out = self._guarded(ids, me, held, out, step)
        self.plan_pos[ids] = np.where(held, self.plan_pos[ids], self.plan_pos[ids] + 1)
        return out

    def _guarded(self, ids: np.ndarray, me, held: np.ndarray, out: np.ndarray, step: int) -> np.ndarray:
        """`out` with the agents the balance guard holds this step given its policy's targets;
        a replayed agent is never taken. From a row the tracker holds (`held`: its prompt's
        clock run out) the guard takes a shoved agent, and the row's hold starts again where
        the pair stands once the guard hands it back (as `control.Controller._guarded`). Each
        take is kept in `caught` with the control `step` it was decided at."""
        if me is None:
            raise ValueError("the balance guard needs the rows' simulated body states")
        free = np.array([[self.pins[i] is None or self.pins[i][0] != a for a in (0, 1)] for i in ids])
        before = self.guard.on[ids].copy()
        out, kept = self.guard.step(ids, me, self.hist_q[ids, self.slot], free, out)
        for r, agent in zip(*np.nonzero(kept & ~before)):
            self.caught[ids[r]].append((int(agent), int(step)))
        again = ids[held & (before & ~kept).any(1)]
        if len(again):
            self.follower.hold(again, self.hist_q[again, self.slot], self.n)
        return out

    def _sample(self, rows: np.ndarray, step: int) -> None:
        """Sample the rows' next windows: one model call per denoising step for the rows whose
        sampler is alike (in a prompt's onset or past it, `control.sampler_at`)."""
        samplers = [sampler_at(self, f / C.CONTROL_HZ) for f in self.frames[rows]]
        for sampler in dict.fromkeys(samplers):
            self._sample_rows(rows[[s == sampler for s in samplers]], step, *sampler)

    def _sample_rows(self, rows: np.ndarray, step: int, steps: int, guidance: float) -> None:
        t0 = time.perf_counter()
        hist = self._history(rows)
        shapes = window_shapes(self.cfg)
        per = [{k: torch.randn((1, *sh), generator=self.generators[i]) for k, sh in shapes.items()} for i in rows]
        noise = {k: self.temperature * torch.cat([x[k] for x in per]) for k in shapes}  # each row's x_T from its own generator, in the single controller's order
        t1 = time.perf_counter()
        with torch.inference_mode():
            x0 = sample(self.net, self.sched, self.text[rows], hist, shapes, steps=steps, guidance=guidance,
                        inpaint=self._inpaint(rows, step), rescale=self.rescale, guidance_interval=self.guidance_interval, noise=noise,
                        last_level=self.last_level)  # fmt: skip
        self.timing["features_s"] += t1 - t0
        self.timing["sampling_s"] += time.perf_counter() - t1
        if self.weights.any():  # the window's states become the tracker's reference
            now = self.hist_q[rows, self.slot], self.hist_v[rows, self.slot]
            self.follower.plan(rows, decode_states(x0["p"], hist["p"], self.norms, self.cfg), *now, self.n)
        actions = decode_actions(x0["a"], self.norms, self.cfg, self.hist_q[rows, self.slot])  # (k, 2, m, 28)
        self.plan[rows] = actions[:, :, : self.execute].transpose(0, 2, 1, 3)
        self.plan_pos[rows] = 0

    def _history(self, rows: np.ndarray) -> dict:
        """The rows' history window, as `control.history_window` computes it from their states."""
        slots = (self.slot + self.offsets) % self.cfg.history  # offsets <= 0 from the newest frame
        r, k = np.nonzero(~self.featured[rows[:, None], slots])
        if len(r):  # the frames no sampling has read yet, every row's in one call
            rr, ss = rows[r], slots[k]
            for key, v in normalised_features(self.hist_q[rr, ss], self.hist_v[rr, ss], self.cfg, self.norms).items():
                self.feats[key][rr, ss] = v.numpy()
            self.featured[rr, ss] = True
        hist = {key: torch.from_numpy(np.ascontiguousarray(f[rows[:, None], slots].transpose(0, 2, 1, 3))) for key, f in self.feats.items()}
        if self.cfg.clock_s > 0:
            hist["clock"] = torch.from_numpy((self.frames[rows] / C.CONTROL_HZ).astype(np.float32))
        if self.cfg.agent_roles:
            hist["actor"] = torch.from_numpy(self.actors[rows])
        return hist

    def _inpaint(self, rows: np.ndarray, step: int):
        pins = [self.pins[i] for i in rows]
        if all(p is None for p in pins):
            return None
        mask = np.zeros((len(rows), 2), bool)
        replay = torch.zeros(len(rows), 1, self.cfg.horizon, C.PROPRIO_DIM)
        for r, p in enumerate(pins):
            if p is not None:
                mask[r, p[0]] = True
                replay[r, 0] = replay_window(p[1], p[2], p[0], step, self.cfg, self.norms)
        return pin_overwrite(mask, replay)


class BatchedController:
    def __init__(self, model, norms: dict, text_encoder, pairs: int, steps: int | None = None, guidance: float | None = None,
                 execute: int = DEFAULT_EXECUTE, rescale: float | None = None, guidance_interval: tuple[float, float] | None = None,
                 threads: int = 2, world_config: WorldConfig | None = None, execution: str = "actions", follower=None, temperature: float = 1.0,
                 follow_share: float | None = None, last_level: float | None = None, text_snap: bool = False, guard=None,
                 onset: tuple | None = None, lead_in=None):  # fmt: skip
        from interagent.plan_tracking import checked_execution, execution_weights

        if pairs < 1:
            raise ValueError(f"a batch needs at least one pair, got {pairs}")
        self.execution = checked_execution(execution, follower)
        follow_share = model.cfg.follow_share if follow_share is None else follow_share  # None: the model's own
        self.follow_share = float(follow_share)
        self.planner = Planner(model, norms, reading(text_encoder, text_snap), pairs, steps, guidance, execute, rescale, guidance_interval,
                               follower if execution != "actions" else None, temperature, execution_weights(execution, follow_share), last_level,
                               checked_guard(guard, pairs), onset, lead_in)  # fmt: skip
        self.model, self.cfg, self.n = model, model.cfg, pairs
        for k, v in self.planner.settings.items():  # the same sampler settings, read by dit eval and the bench
            setattr(self, k, v)
        self.world = build_world(world_config)
        m = self.world.model
        self.batch = mujoco.batch.Batch(m, pairs, nthread=threads, persistent=True)
        self.qpos, self.qvel, self.ctrl, self.time = (self.batch.bind(k) for k in ("qpos", "qvel", "ctrl", "time"))
        self.xpos = self.batch.bind("xpos")
        self._raw = [self.batch.bind(k) for k in ("xmat", "cvel", "subtree_com")]  # with xpos: the body states the tracked execution reads
        self._body_index = body_index(self.world)
        agents = self.world.agents
        self.qpos_idx = np.stack([np.r_[a.qpos] for a in agents])  # (2, 35)
        self.qvel_idx = np.stack([np.r_[a.qvel] for a in agents])  # (2, 34)
        self.ctrl_idx = np.stack([np.r_[a.ctrl] for a in agents])  # (2, 28)
        self.pelvis = np.array([a.body_ids[0] for a in agents])
        self.head = np.array([a.body_ids[HEAD] for a in agents])
        self.lo, self.hi = _limits()
        self._dt = C.SUBSTEPS * m.opt.timestep
        self.checkpoint_meta: dict = {}  # the metadata of the checkpoint it was built from

    @property
    def lead_in(self):
        """The planner's `lead_in.LeadIn` (None: none)."""
        return self.planner.lead_in

    @property
    def text_snap(self) -> bool:
        """Whether prompts are read as the nearest training phrasing (its planner's encoder says so)."""
        return is_snapping(self.planner.text_encoder)

    @classmethod
    def from_checkpoint(cls, path, /, *, pairs: int, cache=None, **settings) -> BatchedController:
        """`pairs` pairs driven by the Inter-DiT checkpoint at `path`, with the constructor's
        `settings` (steps, guidance, execute, threads, ...), as `Controller.from_checkpoint`."""
        model, norms, meta, encoder = checkpoint_parts(path, cache=cache)
        settings = with_lead_in(path, with_guard(path, with_follower(path, settings), rows=pairs), model.cfg, encoder, rows=pairs)
        controller = cls(model, norms, encoder, pairs=pairs, **settings)
        controller.checkpoint_meta = meta
        return controller

    # ---- one batch of episodes -------------------------------------------------------------
    def reset(self, jobs: list[Job]) -> None:
        if len(jobs) != self.n:
            raise ValueError(f"this batch runs {self.n} pairs, got {len(jobs)} jobs")
        self.jobs = jobs
        self.pins = [(j.pin[0], j.pin[1], clip_qvel(j.pin[1])) if j.pin is not None else None for j in jobs]
        lead = self.planner.lead_in
        chosen = [lead.choose(j.text, j.seed) if lead is not None and lead.seconds > 0 and j.pin is None else None for j in jobs]
        self.leads = [c[1] if c is not None else None for c in chosen]  # per job, the record of its lead-in's clip
        # where each pair starts: a pinned clip's first frame, its lead-in clip's, else the rest pose at the job's gap
        start = np.stack([p[1].qpos()[0] if p is not None else c[0].qpos()[0] if c is not None else rest_qpos(checked_gap(j.start_gap))
                          for j, p, c in zip(jobs, self.pins, chosen)])  # fmt: skip
        self.batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        qpos, ctrl = self.qpos.copy(), self.ctrl.copy()
        qpos[:, self.qpos_idx] = start
        ctrl[:] = 0.0
        ctrl[:, self.ctrl_idx] = start[:, :, 7:]
        self.qpos[:], self.ctrl[:] = qpos, ctrl
        self.qvel[:] = 0.0
        self.batch.forward()
        self.step_count = 0
        self.alive = np.ones(self.n, bool)  # not yet blown up: still recorded
        self.fell_at = np.full((self.n, 2), -1)
        self.unstable = np.zeros(self.n, bool)
        self.length = np.full(self.n, -1)  # control steps recorded by a pair that blew up
        self._apply_pins()
        q, v = self._state()
        self.planner.reset_rows(np.arange(self.n), q, v, [j.text for j in jobs], [j.seed for j in jobs], self.pins, [c and c[0] for c in chosen])
        self.record = {"qpos": [], "qvel": [], "actions": []}
        self.physics_s = 0.0

    @property
    def timing(self) -> dict:
        return {**self.planner.timing, "physics_s": self.physics_s}

    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.qpos[:, self.qpos_idx].copy(), self.qvel[:, self.qvel_idx].copy()

    def _body_states(self):
        """Every pair's simulated body states (N, 2, 15, ·) float32 (stepping ends with the
        velocity stage: they are the current state's)."""
        raw = [torch.from_numpy(np.array(x)) for x in (self.xpos, *self._raw)]
        return BodyState(*body_states(*raw, *self._body_index))

    def _apply_pins(self) -> None:
        ids = [i for i, p in enumerate(self.pins) if p is not None]
        if not ids:
            return
        qpos, qvel = self.qpos[ids], self.qvel[ids]
        for row, i in enumerate(ids):
            agent, clip, cq = self.pins[i]
            f = min(self.step_count, clip.num_frames - 1)
            qpos[row, self.qpos_idx[agent]] = clip.qpos()[f, agent]
            qvel[row, self.qvel_idx[agent]] = cq[f, agent]
        self.qpos[ids], self.qvel[ids] = qpos, qvel
        self.batch.forward(np.array(ids))

    def step(self) -> None:
        """One control step of every pair."""
        shoved = self._push()  # a shove lands before this step's targets, as the single controller's push() between steps
        reads = self.planner.weights.any() or self.planner.guard is not None or self.planner.lead_in is not None
        if reads and len(shoved):
            self.batch.forward(shoved)  # the shoved pairs' body velocities, for the tracker and the guard to read
        target = self.planner.targets(np.arange(self.n), self.step_count, self._body_states() if reads else None)  # (N, 2, 28)
        sane = np.isfinite(target).all((1, 2))  # a non-finite sampled window is not executed: its pair is unstable
        target = np.clip(np.where(sane[:, None, None], target, self.ctrl[:, self.ctrl_idx]), self.lo, self.hi)
        t0 = time.perf_counter()
        ctrl = self.ctrl.copy()
        ctrl[:, self.ctrl_idx] = target
        self.ctrl[:] = ctrl
        clock = self.time.copy()
        self.batch.step(nstep=C.SUBSTEPS, stage=mujoco.mjtStage.mjSTAGE_VEL)
        self.step_count += 1
        self._apply_pins()
        self.physics_s += time.perf_counter() - t0
        q, v = self._state()
        finite = np.isfinite(q).all((1, 2)) & np.isfinite(v).all((1, 2)) & (self.time > clock + 0.5 * self._dt) & sane
        z = self.xpos[:, :, 2]
        fell = fell_from_heights(z[:, self.pelvis], z[:, self.head])  # (N, 2)
        for i, p in enumerate(self.pins):
            if p is not None:
                fell[i, p[0]] = False  # a replayed agent cannot fall
        newly = self.alive & ~finite
        self.unstable |= newly
        self.length[newly] = self.step_count
        first = fell & (self.fell_at < 0) & self.alive[:, None]
        self.fell_at[first] = self.step_count - 1
        for k, x in (("qpos", q), ("qvel", v), ("actions", target)):
            self.record[k].append(np.where(self.alive[:, None, None], x, np.nan))
        self.alive &= finite
        if newly.any():  # park a blown-up simulation in its last good state
            bad = np.flatnonzero(newly)
            last = self.planner.hist_q[bad, self.planner.slot]
            qpos, qvel = self.qpos[bad], self.qvel[bad]
            qpos[:, self.qpos_idx] = last
            qvel[:] = 0.0
            self.qpos[bad], self.qvel[bad] = qpos, qvel
            self.batch.forward(bad)
            q[bad], v[bad] = last, 0.0
        self.planner.remember(q, v)

    def _push(self) -> np.ndarray:
        """This step's shoves of every job; the rows shoved."""
        rows = []
        for i, job in enumerate(self.jobs):
            for step, agent, velocity in job.pushes:
                if step == self.step_count:
                    qvel = self.qvel[i]
                    qvel[self.qvel_idx[agent][:3]] += np.asarray(velocity, dtype=np.float64)
                    self.qvel[i] = qvel
                    rows.append(i)
        return np.unique(np.array(rows, np.int64))

    def run(self, jobs: list[Job], seconds: float) -> list[dict]:
        """Run one batch of episodes for `seconds`; per job: qpos (T, 2, 35), qvel, actions
        (T, 2, 28) up to where it blew up (if it did), `fell`, `fell_at_step` per agent,
        `unstable`, `rtf` (an episode's simulated seconds per wall second) and `batch_rtf`
        (all pairs' simulated seconds per wall second) and, with the balance guard, `guard_taken`
        (per agent, how often the guard took it) and `guard_caught`: (agent, control step) of each
        take, decided on the state qpos[step - 1] (the start's for step 0)."""
        self.reset(jobs)
        steps = max(1, int(round(seconds * C.CONTROL_HZ)))
        start = time.perf_counter()
        for _ in range(steps):
            self.step()
        wall = time.perf_counter() - start
        rec = {k: np.stack(v, axis=1) for k, v in self.record.items()}  # (N, T, 2, ·)
        out = []
        for i in range(self.n):
            length = steps if self.length[i] < 0 else int(self.length[i])
            fell_at = [int(f) if f >= 0 else None for f in self.fell_at[i]]
            out.append({"qpos": rec["qpos"][i, :length], "qvel": rec["qvel"][i, :length], "actions": rec["actions"][i, :length],
                        "fell": any(f is not None for f in fell_at), "fell_at_step": fell_at, "unstable": bool(self.unstable[i]),
                        "steps": length, "rtf": round(steps / C.CONTROL_HZ / wall, 3), "batch_rtf": round(self.n * steps / C.CONTROL_HZ / wall, 3),
                        "wall_s": round(wall, 3), "guard_taken": self.planner.guard.taken[i].tolist() if self.planner.guard is not None else None,
                        "guard_caught": list(self.planner.caught[i]) if self.planner.guard is not None else None,
                        "lead_in": self.leads[i]})  # fmt: skip
        return out


def run_jobs(controller: BatchedController, jobs: list[Job], seconds: float, on_done=None, progress: bool = False, desc: str = "episodes") -> list[dict]:
    """Every job's episode (`BatchedController.run`), `controller.n` at a time; the last
    batch is filled up with copies of its last job, whose episodes are dropped.
    `on_done(index, result)` is called as each batch finishes (to save it)."""
    from tqdm import tqdm

    out = []
    bar = tqdm(total=len(jobs), desc=desc, disable=not progress)
    for start in range(0, len(jobs), controller.n):
        chunk = jobs[start : start + controller.n]
        results = controller.run(chunk + [chunk[-1]] * (controller.n - len(chunk)), seconds)[: len(chunk)]
        for k, res in enumerate(results):
            if on_done is not None:
                on_done(start + k, res)
        out.extend(results)
        bar.update(len(chunk))
    bar.close()
    return out
