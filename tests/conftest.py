import mujoco
import numpy as np
import pytest

from interagent.sim.kinematics import skeleton
from interagent.sim.scene import build_world


def random_pair_state(world, rng, spread: float = 0.6):
    """Random in-range joint angles, random root poses and velocities for both agents."""
    sk = skeleton()
    m, d = world.model, world.data
    for k, a in enumerate(world.agents):
        q = d.qpos[a.qpos]
        q[:3] = [(-0.5 if k == 0 else 0.5) + rng.uniform(-0.2, 0.2), rng.uniform(-0.3, 0.3), rng.uniform(0.7, 1.0)]
        quat = np.array([1.0, 0, 0, 0]) + spread * rng.normal(size=4)
        q[3:7] = quat / np.linalg.norm(quat)
        q[7:] = rng.uniform(sk.dof_range[:, 0], sk.dof_range[:, 1])
    d.qvel[:] = rng.normal(size=m.nv)
    mujoco.mj_forward(m, d)


@pytest.fixture
def world():
    return build_world()


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def tiny_variants(tmp_path):
    """A variant store of two tiny untrained Inter-DiT checkpoints (sig3, fig3)."""
    from test_control import save_tiny_checkpoint

    from ui.variants import VariantStore

    save_tiny_checkpoint(tmp_path / "inter_dit_sig3.safetensors", "sig3")
    save_tiny_checkpoint(tmp_path / "inter_dit_fig3.safetensors", "fig3")
    return VariantStore(tmp_path)
