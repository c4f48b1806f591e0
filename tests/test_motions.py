"""The procedural motion library: kinds, texts, splits, physical checks, the on-disk format."""

import json

import numpy as np
import pytest

from interagent.cli import main
from interagent.motion import generator as G
from interagent.motion import rig
from interagent.motion.clip import MotionClip, MotionFormatError
from interagent.motion.library import MotionLibrary, build_dataset, split_of
from interagent.motion.texts import HELD_OUT, TRAIN
from interagent.motion.validate import PENETRATION_TOL, ClipChecker
from interagent.sim.kinematics import skeleton

N_SMALL = 2 * len(G.KINDS)


@pytest.fixture(scope="module")
def small_lib(tmp_path_factory):
    out = tmp_path_factory.mktemp("lib") / "v1"
    build_dataset(out, n_clips=N_SMALL, seed=3, workers=1, progress=False)
    return MotionLibrary.open(out)


def test_at_least_15_kinds_each_with_texts_and_paraphrases():
    assert len(G.KINDS) >= 15
    train = {t for v in TRAIN.values() for t in v}
    for kind in G.KINDS:
        assert len(TRAIN[kind]) >= 3 and len(HELD_OUT[kind]) >= 1
        assert not set(HELD_OUT[kind]) & train


def test_library_layout_counts_and_texts(small_lib):
    summary = small_lib.summary()
    assert summary["clips"] == N_SMALL
    assert sum(summary["splits"].values()) == N_SMALL
    assert set(summary["kinds"]) == set(G.KINDS)
    for cid in small_lib.clip_ids():
        clip = small_lib.get(cid)
        assert len(set(clip.texts)) >= 3
        assert clip.fps == 30 and clip.dof.shape == (clip.num_frames, 2, 28)
        index = int(cid.rsplit("_", 1)[1])
        assert small_lib.split(cid) == split_of(index)
    for kind in G.KINDS:  # a kind's clips, by split
        ids = small_lib.clip_ids("train", kind=kind)
        assert all(small_lib.get(c).kind == kind and small_lib.split(c) == "train" for c in ids)
    assert sum(len(small_lib.clip_ids(kind=k)) for k in G.KINDS) == N_SMALL


def test_held_out_paraphrases_never_appear_in_training_texts(small_lib):
    train_texts = set(small_lib.texts("train"))
    held = {t for v in small_lib.paraphrases["kinds"].values() for t in v}
    assert held and not held & train_texts
    assert set(small_lib.paraphrases["test_clips"]) == set(small_lib.clip_ids("test"))


def test_build_is_deterministic(tmp_path, small_lib):
    again = MotionLibrary.open(build_dataset(tmp_path / "v1", n_clips=N_SMALL, seed=3, workers=2, progress=False)["path"])
    assert again.clip_ids() == small_lib.clip_ids()
    for cid in small_lib.clip_ids()[::5]:
        np.testing.assert_array_equal(again.get(cid).dof, small_lib.get(cid).dof)
        assert again.get(cid).texts == small_lib.get(cid).texts


def test_clips_are_physically_sane(small_lib):
    """Feet on the floor, no interpenetration (checked anew with MuJoCo), joint limits kept."""
    checker = ClipChecker()
    lo, hi = skeleton().dof_range[:, 0], skeleton().dof_range[:, 1]
    for cid in small_lib.clip_ids():
        clip = small_lib.get(cid)
        soles = rig.sole_heights(clip.root_pos, clip.root_quat, clip.dof)  # (T, 2, 2)
        np.testing.assert_allclose(soles.min(-1), 0.0, atol=1e-3, err_msg=cid)  # one foot always down
        inter, floor = checker.contacts(clip.qpos())
        assert inter.max() <= PENETRATION_TOL + 1e-6, cid
        assert floor.max() < 0.01, cid
        assert np.all(clip.dof >= lo - 1e-5) and np.all(clip.dof <= hi + 1e-5), cid
        assert np.abs(np.diff(clip.dof, axis=0)).max() * 30 < 40, cid  # no branch flips of the IK
        np.testing.assert_allclose(np.linalg.norm(clip.root_quat, axis=-1), 1.0, atol=1e-5)


def test_one_text_is_never_one_fixed_motion():
    rng = np.random.default_rng(0)
    clips = []
    for i in range(2):
        p = G.sample_params("handshake", rng)
        clips.append(G.generate("handshake", p, f"h{i}", ["two people shake hands."])[0])
    assert clips[0].params["distance"] != clips[1].params["distance"]
    n = min(c.num_frames for c in clips)
    assert np.abs(clips[0].dof[:n] - clips[1].dof[:n]).max() > 0.05


def test_interactions_really_interact():
    """Hands meet in a handshake; the pushed agent ends up further away."""
    from interagent.sim import constants as C
    from interagent.sim.kinematics import forward

    rng = np.random.default_rng(1)
    p = dict(G.sample_params("handshake", rng), hand="right")
    clip, _ = G.generate("handshake", p, "h", [])
    bs = forward(clip.qpos())
    hand = C.BODY_INDEX["right_hand"]
    gap = np.linalg.norm((bs.pos[:, 0, hand] - bs.pos[:, 1, hand]).numpy(), axis=-1)
    assert gap.min() < 0.15 and gap[0] > 0.4
    clip, _ = G.generate("push", G.sample_params("push", rng), "p", [])
    d = np.linalg.norm(clip.root_pos[:, 0, :2] - clip.root_pos[:, 1, :2], axis=-1)
    assert d[-1] > d[0] + 0.2


def test_generator_version_2_changes_the_approach_walk_only():
    """Version 2 walks with double support, sway and at walking pace; every other kind is the
    same clip as in version 1 (the library the shipped Inter-DiT rollouts came from)."""
    for kind in ("handshake", "circle", "kick"):
        p = G.sample_params(kind, np.random.default_rng(4))
        old, new = (G.generate(kind, p, "c", [], version=v)[0] for v in (1, 2))
        np.testing.assert_array_equal(old.dof, new.dof)
        np.testing.assert_array_equal(old.root_pos, new.root_pos)
    p = G.sample_params("approach", np.random.default_rng(4))
    gait = {}
    for v in (1, 2):
        clip, diag = G.generate("approach", p, "a", [], version=v)
        planted = diag["planted"][:, 0]  # (T, 2 feet) of agent 0
        speed = np.linalg.norm(np.diff(clip.root_pos[:, 0, :2], axis=0), axis=-1) * clip.fps
        swings = np.flatnonzero(np.diff((~planted).any(1).astype(int)) == 1)  # frames a swing starts
        walked = np.linalg.norm(clip.root_pos[-1, 0, :2] - clip.root_pos[0, 0, :2])
        gait[v] = dict(peak=speed.max(), swings=len(swings), walked=walked, both=planted.all(1)[swings[0] : swings[-1]].sum())
    assert gait[1]["both"] == 0 and gait[2]["both"] >= (gait[2]["swings"] - 1) * 4  # 0.15 s = 4.5 frames each
    assert gait[2]["peak"] < 1.0 < gait[1]["peak"]
    assert 0.4 < gait[2]["walked"] < gait[1]["walked"]
    with pytest.raises(ValueError, match="generator version 7"):
        G.generate("approach", p, "a", [], version=7)


def test_generator_version_3_walks_as_a_balanced_pendulum_can():
    """The centre of pressure that a linear inverted pendulum of the pelvis height needs for
    the pelvis's path, p = x - x'' h / g (in the clip's own seconds), must lie under the feet.
    Version 3's approach walk keeps it between the rearmost and the foremost planted ankle
    along the walk and within the stance ankle across it. Version 2's path needs it up to
    0.15 m behind the rear heel (to start walking at once) and 0.4 m out to the side (its
    sway). Every other kind is the same clip as in version 2."""
    from interagent.sim import constants as C
    from interagent.tracking.reference import ReferenceBank

    p = G.sample_params("approach", np.random.default_rng(4))
    outside = {}
    for v in (2, 3):
        clip, _ = G.generate("approach", p, "a", [], version=v)
        bank = ReferenceBank.from_clips([clip])
        pelvis = bank.body_pos[:, 0, 0, :2].astype(float)
        ankles = bank.body_pos[:, 0, [C.BODY_INDEX["right_foot"], C.BODY_INDEX["left_foot"]], :2].astype(float)
        along = (pelvis[-1] - pelvis[0]) / np.linalg.norm(pelvis[-1] - pelvis[0])
        across = np.array([-along[1], along[0]])
        x = pelvis - pelvis[0]
        cop = x[1:-1] - (x[2:] - 2 * x[1:-1] + x[:-2]) * clip.fps**2 * clip.root_pos[:, 0, 2].mean() / 9.81
        feet = ((ankles - pelvis[0]) @ along)[1:-1]
        behind, ahead = feet.min(1) - cop @ along, cop @ along - feet.max(1)
        outside[v] = (behind.max(), ahead.max(), np.abs(cop @ across).max())
        assert np.ptp(x @ across) > 0.05 and (x @ along)[-1] > 0.4  # both sway and walk
    assert max(outside[3][:2]) < 0.005 and outside[3][2] < 0.101  # the stance ankle is 0.1 m out from the path
    assert outside[2][0] > 0.1 and outside[2][2] > 0.3
    for kind in ("handshake", "dance"):
        q = G.sample_params(kind, np.random.default_rng(5))
        old, new = (G.generate(kind, q, "c", [], version=v)[0] for v in (2, 3))
        np.testing.assert_array_equal(old.dof, new.dof)


def test_unknown_kind_and_clip_are_named():
    with pytest.raises(KeyError, match="dragon_dance"):
        G.sample_params("dragon_dance", np.random.default_rng(0))


def test_unknown_clip_missing_and_corrupt_library(small_lib, tmp_path):
    with pytest.raises(KeyError, match="nope_0001"):
        small_lib.get("nope_0001")
    with pytest.raises(FileNotFoundError, match="interagent motions build"):
        MotionLibrary.open(tmp_path / "missing")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "manifest.json").write_text("{not json")
    with pytest.raises(MotionFormatError, match="corrupt"):
        MotionLibrary.open(broken)


def test_clip_file_round_trip_and_errors(small_lib, tmp_path):
    clip = small_lib.get(small_lib.clip_ids()[0])
    clip.save(tmp_path / "c.npz")
    back = MotionClip.load(tmp_path / "c.npz")
    np.testing.assert_array_equal(back.dof, clip.dof)
    assert back.texts == clip.texts and back.kind == clip.kind
    (tmp_path / "bad.npz").write_bytes(b"garbage")
    with pytest.raises(MotionFormatError, match="bad.npz"):
        MotionClip.load(tmp_path / "bad.npz")
    with pytest.raises(FileNotFoundError, match="absent.npz"):
        MotionClip.load(tmp_path / "absent.npz")
    with pytest.raises(MotionFormatError, match="shape"):
        MotionClip("x", "k", [], np.zeros((5, 2, 3)), np.zeros((5, 2, 4)), np.zeros((5, 2, 27)))


def test_motions_list_json(small_lib, capsys):
    assert main(["motions", "list", "--path", str(small_lib.path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out["kinds"]) == set(G.KINDS)
    assert sum(sum(v.values()) for v in out["kinds"].values()) == N_SMALL
    assert main(["motions", "show", "bogus_0000", "--path", str(small_lib.path)]) == 2
    assert "bogus_0000" in capsys.readouterr().err


@pytest.mark.slow
def test_default_build_has_over_1000_clips(tmp_path):
    manifest = build_dataset(tmp_path / "v1", n_clips=1200, seed=0, workers=2, progress=False)
    assert manifest["clips"] >= 1000
    assert manifest["quality"]["clips_still_penetrating"] == 0
    for kind, counts in manifest["kinds"].items():
        assert counts["train"] > 0 and counts["val"] > 0 and counts["test"] > 0, kind
