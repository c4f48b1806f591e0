"""The interaction tests: each kind's test passes on a clip of that kind made by the library's
generator, and fails on a pair standing still at the kind's start gap; hand-built pairs check
the rules at their edges (a hand meeting too briefly, a gap that closes too little)."""

import numpy as np
import pytest

from interagent.evaluation import interaction as I
from interagent.evaluation.closed_loop import summarise
from interagent.metrics import body_positions_from_qpos
from interagent.motion import generator as G
from interagent.motion.rest_pose import rest_pair_qpos
from interagent.sim import constants as C


def _clip_positions(kind: str, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    params = G.sample_params(kind, rng)
    clip, _ = G.generate(kind, params, f"{kind}_test", ["a text."])
    return body_positions_from_qpos(clip.qpos())


def _still(gap: float, seconds: float = 4.0) -> np.ndarray:
    q = rest_pair_qpos(gap)
    return body_positions_from_qpos(np.repeat(q[None], int(seconds * C.CONTROL_HZ), 0))


@pytest.fixture(scope="module")
def still_positions():
    return {gap: _still(gap) for gap in (0.5, 0.9, 1.5, 2.7)}


def test_there_is_one_test_per_kind_of_the_library():
    assert set(I.TESTS) == set(G.KINDS)


@pytest.mark.parametrize("kind", list(G.KINDS))
def test_a_generated_clip_of_the_kind_passes_and_a_pair_standing_still_fails(kind, still_positions):
    assert I.acted_out(kind, _clip_positions(kind))
    for gap, pos in still_positions.items():
        assert not I.acted_out(kind, pos), f"{kind} passes a pair standing still {gap} m apart"


def test_the_tests_do_not_care_which_agent_acts():
    pos = _clip_positions("punch")
    assert I.acted_out("punch", pos) and I.acted_out("punch", pos[:, ::-1])


def _meeting_hands(frames_together: int, height: float = 1.0) -> np.ndarray:
    """A still pair 0.9 m apart whose right hands meet at `height` for some frames."""
    pos = _still(0.9, 2.0).copy()
    meet = np.array([0.0, 0.0, height])
    rh = C.BODY_INDEX["right_hand"]
    for t in range(10, 10 + frames_together):
        pos[t, 0, rh] = meet + [-0.04, 0, 0]
        pos[t, 1, rh] = meet + [0.04, 0, 0]
    return pos


def test_a_handshake_needs_the_hands_held_together_for_half_a_second():
    assert I.handshake(_meeting_hands(20))  # 0.67 s
    assert not I.handshake(_meeting_hands(10))  # 0.33 s: a touch, not a shake
    assert I.fist_bump(_meeting_hands(5))
    assert not I.handshake(_meeting_hands(20, height=1.6))  # up high: a high five
    assert I.high_five(_meeting_hands(5, height=1.6))


def test_an_approach_needs_the_gap_to_close():
    def walking(start: float, end: float) -> np.ndarray:
        gaps = np.linspace(start, end, 90)
        return np.stack([body_positions_from_qpos(rest_pair_qpos(g)[None])[0] for g in gaps])

    assert I.approach(walking(2.7, 1.0))
    assert not I.approach(walking(2.7, 2.2))  # 0.5 m closer: not up to each other
    assert not I.approach(walking(1.2, 1.0))  # already close


def test_bad_body_positions_are_refused_or_fail():
    with pytest.raises(KeyError, match="no interaction test for kind 'moonwalk'"):
        I.acted_out("moonwalk", _still(1.0))
    with pytest.raises(ValueError, match=r"shape \(T, 2, 15, 3\)"):
        I.acted_out("hug", np.zeros((10, 15, 3)))
    blown_up = _meeting_hands(20)
    blown_up[5] = np.nan
    assert not I.acted_out("handshake", blown_up)  # a simulation that blew up acted nothing out
    assert I.acted_out_and_standing("handshake", _meeting_hands(20), fell=False)
    assert not I.acted_out_and_standing("handshake", _meeting_hands(20), fell=True)


def test_the_summary_counts_acted_out_and_standing_per_kind():
    row = lambda kind, acted, fell: {"kind": kind, "acted_out": acted, "acted_out_and_standing": acted and not fell, "fell": fell,  # noqa: E731
                                     "unstable": False, "fell_at_s": 1.0 if fell else None, "extent_vs_data": 1.0, "extent_rad": 1.0,
                                     "rtf": 1.0, "floating_mm": 0.0, "skating_mm": 0.0, "jerk": 0.0, "penetration_mm": 0.0}  # fmt: skip
    s = summarise([row("hug", True, False), row("hug", True, True), row("wave", False, False), row("wave", True, False)])
    assert s["acted_out_and_standing"] == 0.5 and s["acted_out"] == 0.75 and s["no_fall_rate"] == 0.75
    assert s["per_kind"]["hug"] == {"episodes": 2, "acted_out_and_standing": 0.5, "acted_out": 1.0, "no_fall_rate": 0.5}
    assert s["per_kind"]["wave"]["acted_out_and_standing"] == 0.5
