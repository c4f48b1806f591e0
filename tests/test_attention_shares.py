"""The share of the kept IG weight on the partner's torso, arms and legs: the studio's plot and
`interagent dit attention`, which reports it per kind of prompt."""

import json

import numpy as np
import pytest

from interagent.cli import main
from interagent.evaluation.attention import episode_shares, per_second
from interagent.motion import generator as G
from interagent.sig_edges import BODY_PARTS, UNIFORM_SHARES, part_shares
from interagent.sim import constants as C


def test_body_parts_cover_every_body_once_and_uniform_attention_gives_their_sizes():
    bodies = sorted(b for part in BODY_PARTS.values() for b in part)
    assert bodies == list(range(C.N_BODIES))
    assert UNIFORM_SHARES == pytest.approx({"torso": 0.2, "arms": 0.4, "legs": 0.4})
    frames = np.full((3, 2, 2, 4, 15, 15), 1.0 / 225)  # (frames, layers, agents, heads, own, other)
    np.testing.assert_allclose(part_shares(frames), [[0.2, 0.4, 0.4]] * 3, atol=1e-6)


def test_part_shares_follow_the_kept_weight_of_the_asked_layer_and_agents():
    att = np.zeros((2, 2, 2, 4, 15, 15), np.float32)
    att[0, 0, 0, :, :, 4] = 1.0  # frame 0, window layer, agent 0: all on the partner's body 4 (an arm)
    att[0, 1, :, :, :, 10] = 1.0  # the history layer: on a leg
    att[1, 0, 1, :, 2, 0] = 1.0  # frame 1, agent 1 only: on the partner's pelvis
    np.testing.assert_allclose(part_shares(att, layer=0), [[0, 1, 0], [1, 0, 0]], atol=1e-6)
    np.testing.assert_allclose(part_shares(att, layer=1)[0], [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(part_shares(att, layer=0, agents=(1,)), [[0, 0, 0], [1, 0, 0]], atol=1e-6)  # no weight: zeros


def test_held_steps_are_left_out_of_the_per_second_course():
    att = np.full((2 * C.CONTROL_HZ, 2, 2, 4, 15, 15), 1.0 / 225, np.float32)
    att[C.CONTROL_HZ :] = 0.0  # the second second held by the tracker: no attention recorded
    att[: C.CONTROL_HZ // 2, 0, :, :, :, 3] += 1.0  # half the first second leans on an arm
    shares, sampled = episode_shares(list(att), layer=0)
    assert sampled.tolist() == [True] * C.CONTROL_HZ + [False] * C.CONTROL_HZ
    course = per_second(shares, sampled, 2.0)
    assert course[1] is None
    assert course[0]["arms"] > 0.6 and sum(course[0].values()) == pytest.approx(1.0, abs=2e-3)


def test_the_attention_command_reports_each_kinds_shares_lift_and_contrast(tmp_path, monkeypatch, capsys):
    from test_control import save_tiny_checkpoint

    from interagent.motion.library import build_dataset

    monkeypatch.setenv("INTERAGENT_DATA", str(tmp_path / "data"))
    build_dataset(tmp_path / "data" / "motions" / "v3", n_clips=4 * len(G.KINDS), seed=0, workers=1, progress=False)
    save_tiny_checkpoint(tmp_path / "tiny.safetensors")
    assert main(["dit", "attention", "--checkpoint", str(tmp_path / "tiny.safetensors"), "--kinds", "handshake", "kick",
                 "--texts", "train", "--per-kind", "1", "--seconds", "1", "--threads", "1", "--json"]) == 0  # fmt: skip
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(res["layers"]) == {"window", "history"}
    for layer in res["layers"].values():
        assert set(layer) == {"handshake", "kick"}
        for kind in layer.values():
            assert kind["episodes"] == 1 and len(kind["per_second"]) == 1
            assert sum(kind["shares"].values()) == pytest.approx(1.0, abs=2e-3)
            for part, share in kind["shares"].items():
                assert kind["lift"][part] == pytest.approx(share / UNIFORM_SHARES[part], abs=2e-3)
        for part in BODY_PARTS:  # contrast: against the mean over the kinds measured
            assert layer["handshake"]["contrast"][part] + layer["kick"]["contrast"][part] == pytest.approx(0.0, abs=2e-3)
    assert main(["dit", "attention", "--checkpoint", str(tmp_path / "tiny.safetensors"), "--kinds", "juggling", "--json"]) == 2
    assert "juggling" in capsys.readouterr().err


def test_the_studio_plot_leaves_out_the_steps_the_tracker_held():
    from ui.live import plot_series

    choice = {"layer": 0, "head": None, "agents": (0, 1)}
    att = np.full((6, 2, 2, 4, 15, 15), 1.0 / 225, np.float32)
    att[4:] = 0.0  # the clock ran out: held, no attention
    t, torso, arms, legs = plot_series(30, list(att), choice)
    np.testing.assert_allclose(t, np.arange(30, 34) / C.CONTROL_HZ)
    np.testing.assert_allclose(np.stack([torso, arms, legs], 1), [[0.2, 0.4, 0.4]] * 4, atol=1e-6)
    assert plot_series(0, list(att[3:]), choice) is None  # one sampled step: nothing to draw yet
    assert plot_series(0, list(att[:1]), choice) is None
