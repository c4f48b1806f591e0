from __future__ import annotations

import numpy as np
import pytest

from interagent.metrics import PhysicalMetrics, body_positions_from_qpos, foot_origin_height, physical_metrics
from interagent.sim import constants as C
from interagent.sim.scene import build_world

DT = 1.0 / C.CONTROL_HZ


@pytest.fixture(scope="module")
def standing() -> np.ndarray:
    """(2, 15, 3) body positions of the world's reset (standing) pose, through the batched FK."""
    world = build_world()
    pos = body_positions_from_qpos(world.get_qpos()[None])[0]
    np.testing.assert_allclose(pos, np.stack([world.data.xpos[a.body_ids] for a in world.agents]), atol=1e-12)
    return pos


def still(standing: np.ndarray, frames: int = 20) -> np.ndarray:
    return np.repeat(standing[None], frames, axis=0)


def test_foot_origin_height_matches_standing_pose(standing):
    assert 0.03 < foot_origin_height() < 0.15
    feet = standing[:, [C.BODY_INDEX["right_foot"], C.BODY_INDEX["left_foot"]], 2]
    np.testing.assert_allclose(feet, foot_origin_height(), atol=1e-9)  # the reset pose stands on the floor


def test_standing_still_is_plausible(standing):
    m = physical_metrics(still(standing))
    assert m["frames"] == 20
    assert m["floating_mm"] == pytest.approx(0.0, abs=1e-6)
    assert m["skating_mm"] == 0.0
    assert m["jerk"] == pytest.approx(0.0, abs=1e-6)
    assert m["penetration_mm"] == pytest.approx(0.0, abs=1e-6)


def test_lifted_pair_floats(standing):
    m = physical_metrics(still(standing) + [0.0, 0.0, 0.10])
    assert m["floating_mm"] == pytest.approx(95.0, abs=1e-6)
    assert m["penetration_mm"] == 0.0
    assert m["skating_mm"] == 0.0  # feet 10 cm up: not in contact


def test_lowered_pair_penetrates(standing):
    m = physical_metrics(still(standing) - [0.0, 0.0, 0.01])
    assert m["penetration_mm"] == pytest.approx(10.0, abs=1e-6)
    assert m["floating_mm"] == 0.0
    assert m["skating_mm"] == pytest.approx(0.0, abs=1e-9)


def test_sliding_pair_skates_without_jerk(standing):
    t = np.arange(30)[:, None, None, None]
    m = physical_metrics(still(standing, 30) + t * np.array([0.003, 0.0, 0.0]))
    assert m["skating_mm"] == pytest.approx(3.0, rel=1e-9)
    assert m["jerk"] == pytest.approx(0.0, abs=1e-6)
    assert m["floating_mm"] == pytest.approx(0.0, abs=1e-6)


def test_sinusoid_jerk_is_analytic(standing):
    amp, omega = 0.05, 2 * np.pi * 1.0  # 5 cm at 1 Hz; |jerk| = A w^3 |cos(wt)|, mean A w^3 2/pi
    t = np.arange(C.CONTROL_HZ * 2 + 3) * DT  # 2 periods of 4-frame windows
    seq = still(standing, len(t)) + (amp * np.sin(omega * t))[:, None, None, None] * np.array([0.0, 1.0, 0.0])
    assert physical_metrics(seq)["jerk"] == pytest.approx(amp * omega**3 * 2 / np.pi, rel=0.03)


def test_incremental_equals_batch(standing):
    rng = np.random.default_rng(0)
    seq = still(standing, 40) + np.cumsum(rng.normal(scale=0.004, size=(40, 2, 15, 3)), axis=0)
    seq[:, :, :, 2] += 0.015 * np.sin(np.arange(40) / 3.0)[:, None, None]  # feet in and out of contact, above and below
    batch = physical_metrics(seq)
    live = PhysicalMetrics()
    for frame in seq:
        live.add(frame)
    inc = live.summary()
    assert batch["skating_mm"] > 0 and batch["floating_mm"] > 0 and batch["penetration_mm"] > 0 and batch["jerk"] > 0
    assert inc.keys() == batch.keys() and inc["frames"] == batch["frames"] == 40
    for key in batch:
        assert inc[key] == pytest.approx(batch[key], rel=1e-9, abs=1e-12), key
    live.reset()
    assert live.summary() == physical_metrics(seq[:0])


def test_short_sequences(standing):
    live = PhysicalMetrics()
    assert live.summary()["frames"] == 0
    for n in range(1, 5):
        live.add(standing)
        assert live.summary() == pytest.approx(physical_metrics(still(standing, n)), abs=1e-9)


def test_shapes_are_validated(standing):
    with pytest.raises(ValueError, match=r"\(2, 15, 3\)"):
        PhysicalMetrics().add(standing[0])
    with pytest.raises(ValueError, match=r"\(T, 2, 15, 3\)"):
        physical_metrics(standing)
    with pytest.raises(ValueError, match=r"\(T, 2, 35\)"):
        body_positions_from_qpos(np.zeros((2, 35)))
    with pytest.raises(ValueError, match="dt"):
        PhysicalMetrics(dt=0.0)
    identity = np.zeros((3, 2, 35))
    identity[..., 3] = 1.0  # unit quaternion
    assert body_positions_from_qpos(identity).shape == (3, 2, 15, 3)


def test_motion_extent_is_zero_standing_and_the_swing_of_the_moving_joints():
    from interagent.metrics import motion_extent

    qpos = np.zeros((60, 2, C.QPOS_PER_AGENT))
    assert motion_extent(qpos) == 0.0
    t = np.linspace(0, 2 * np.pi, 60)
    qpos[:, 0, 7 + 3] = 0.8 * np.sin(t)  # agent 0 swings one joint by +-0.8 rad
    assert motion_extent(qpos) == pytest.approx(1.6 / 5 / 2, rel=1e-3)  # one of its top 5, half the pair
    with pytest.raises(ValueError, match="qpos must have shape"):
        motion_extent(np.zeros((10, 2, 28)))
