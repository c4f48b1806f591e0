"""Scene builder: two humanoids facing each other on a floor, assembled with MjSpec."""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from interagent.rules import REST_GAP
from interagent.sim import constants as C


@dataclass(frozen=True)
class WorldConfig:
    """How the two-humanoid world is built."""

    distance: float = REST_GAP
    """Initial distance between the two pelvises along x, metres."""
    physics_hz: int = C.PHYSICS_HZ
    """Physics rate; the control rate is fixed at C.CONTROL_HZ."""
    floor_friction: float = 1.0
    """Sliding friction of the floor."""
    self_collision: bool = False
    """Collisions between the bodies of one agent (off: faster, and the motion library keeps
    limbs clear of the own body)."""


@dataclass
class AgentIndex:
    """Where one agent lives inside the compiled model."""

    qpos: slice
    qvel: slice
    ctrl: slice
    body_ids: np.ndarray  # (15,) MuJoCo body ids in C.BODY_NAMES order
    geom_ids: np.ndarray  # geoms of this agent


@dataclass
class World:
    model: mujoco.MjModel
    data: mujoco.MjData
    agents: tuple[AgentIndex, AgentIndex]
    config: WorldConfig = field(default_factory=WorldConfig)

    @property
    def mass_per_agent(self) -> float:
        return float(self.model.body_subtreemass[self.agents[0].body_ids[0]])

    def facts(self) -> dict:
        """What `interagent world` prints: sizes, mass, rates, the distance and the contacts at rest."""
        m, first = self.model, self.agents[0]
        return {"agents": C.N_AGENTS, "bodies_per_agent": len(first.body_ids), "actuators_per_agent": first.ctrl.stop - first.ctrl.start,
                "dof_per_agent": C.N_DOF, "mass_kg": round(self.mass_per_agent, 3), "physics_hz": round(1.0 / m.opt.timestep),
                "control_hz": C.CONTROL_HZ, "distance_m": self.config.distance, "nq": m.nq, "nv": m.nv, "ngeom": m.ngeom,
                "contacts_at_rest": int(self.data.ncon)}  # fmt: skip

    def reset(self, qpos: np.ndarray | None = None) -> None:
        """Reset to the standing pose (or to `qpos`, shape (2, 35)) with zero velocity."""
        mujoco.mj_resetData(self.model, self.data)
        if qpos is not None:
            self.set_qpos(qpos)
        self.data.ctrl[:] = 0.0
        for a, agent in enumerate(self.agents):
            self.data.ctrl[agent.ctrl] = self.data.qpos[agent.qpos][7:]
        mujoco.mj_forward(self.model, self.data)

    def set_qpos(self, qpos: np.ndarray) -> None:
        qpos = np.asarray(qpos, dtype=np.float64).reshape(C.N_AGENTS, C.QPOS_PER_AGENT)
        for a, agent in enumerate(self.agents):
            self.data.qpos[agent.qpos] = qpos[a]

    def get_qpos(self) -> np.ndarray:
        return np.stack([self.data.qpos[a.qpos] for a in self.agents])

    def push(self, agent: int, velocity=(0.0, 1.2, 0.0)) -> str:
        """A short impulse: add `velocity` (m/s, world frame) to the agent's pelvis; returns the
        event as an episode records it."""
        if agent not in (0, 1):
            raise ValueError(f"push needs agent 0 or 1, not {agent!r}")
        a = self.agents[agent]
        start = a.qvel.start if isinstance(a.qvel, slice) else int(np.asarray(a.qvel)[0])
        self.data.qvel[start : start + 3] += np.asarray(velocity, dtype=np.float64)
        return f"push agent {agent} {tuple(round(float(v), 2) for v in velocity)} m/s"

    def step_control(self, targets: np.ndarray) -> None:
        """Apply PD targets (2, 28) for one control step (C.SUBSTEPS physics steps)."""
        targets = np.asarray(targets).reshape(C.N_AGENTS, C.N_DOF)
        for a, agent in enumerate(self.agents):
            self.data.ctrl[agent.ctrl] = targets[a]
        mujoco.mj_step(self.model, self.data, nstep=self.config.physics_hz // C.CONTROL_HZ)


def _agent_spec(agent: int, self_collision: bool) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(C.HUMANOID_XML))
    # Collision bits: floor = 1, agent 0 = 2, agent 1 = 4 (contype & conaffinity must meet).
    own, other = (2, 4) if agent == 0 else (4, 2)
    for geom in spec.geoms:
        geom.contype = own
        geom.conaffinity = 1 | other | (own if self_collision else 0)
        geom.rgba = C.AGENT_RGBA[agent]
    return spec


def build_world(config: WorldConfig | None = None) -> World:
    """Two humanoids facing each other: agent 0 at x = -d/2 facing +x, agent 1 at +d/2 facing -x."""
    config = config or WorldConfig()
    if config.physics_hz % C.CONTROL_HZ:
        raise ValueError(f"physics_hz={config.physics_hz} must be a multiple of {C.CONTROL_HZ}")
    world = mujoco.MjSpec()
    world.modelname = "interagent_pair"
    world.option.timestep = 1.0 / config.physics_hz
    world.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    world.compiler.degree = True
    world.visual.global_.offwidth = 640
    floor = world.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[20, 20, 0.1],
        friction=[config.floor_friction, 0.05, 0.01],
        rgba=[0.85, 0.85, 0.82, 1],
    )
    floor.contype = 1
    floor.conaffinity = 2 | 4
    world.worldbody.add_light(pos=[0, 0, 4], dir=[0, 0, -1], castshadow=True)
    for agent, prefix in enumerate(C.AGENT_PREFIXES):
        x = (-0.5 if agent == 0 else 0.5) * config.distance
        yaw = 0.0 if agent == 0 else 180.0
        frame = world.worldbody.add_frame(pos=[x, 0, 0], euler=[0, 0, yaw])
        child = _agent_spec(agent, config.self_collision)
        frame.attach_body(child.body("pelvis"), prefix, "")
    model = world.compile()
    data = mujoco.MjData(model)
    agents = tuple(_index_agent(model, prefix) for prefix in C.AGENT_PREFIXES)
    out = World(model=model, data=data, agents=agents, config=config)
    out.reset()
    return out


def _index_agent(model: mujoco.MjModel, prefix: str) -> AgentIndex:
    root = model.joint(prefix + "root")
    qadr, vadr = int(root.qposadr[0]), int(root.dofadr[0])
    body_ids = np.array([model.body(prefix + n).id for n in C.BODY_NAMES])
    act0 = model.actuator(prefix + C.DOF_NAMES[0]).id
    for i, name in enumerate(C.DOF_NAMES):  # actuators and hinges must follow DOF_NAMES
        assert model.actuator(prefix + name).id == act0 + i
        assert model.joint(prefix + name).qposadr[0] == qadr + 7 + i
    geom_ids = np.flatnonzero(np.isin(model.geom_bodyid, body_ids))
    return AgentIndex(
        qpos=slice(qadr, qadr + C.QPOS_PER_AGENT),
        qvel=slice(vadr, vadr + C.QVEL_PER_AGENT),
        ctrl=slice(act0, act0 + C.N_DOF),
        body_ids=body_ids,
        geom_ids=geom_ids,
    )
