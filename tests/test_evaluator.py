"""The text-motion evaluator (features, loss, checkpoints) and the evaluation tables end to end
on a tiny library, a tiny evaluator and a tiny Inter-DiT."""

import json

import numpy as np
import pytest
import torch

from interagent.evaluation import evaluator as E
from interagent.metrics import body_positions_from_qpos
from interagent.motion import generator as G


def _clip_pos(kind="handshake", seed=0):
    clip, _ = G.generate(kind, G.sample_params(kind, np.random.default_rng(seed)), "c", ["t."])
    return body_positions_from_qpos(clip.qpos())


def _turn(pos, yaw, shift):
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return pos @ rot.T + shift


def test_pair_features_are_the_same_wherever_the_pair_stands_and_hold_the_last_frame():
    pos = _clip_pos()
    f = E.pair_features(pos)
    assert f.shape == (E.TOKENS, E.FEATURES) == (50, 180)
    np.testing.assert_allclose(E.pair_features(_turn(pos, 1.1, np.array([3.0, -2.0, 0.0]))), f, atol=1e-4)
    np.testing.assert_allclose(E.pair_features(pos[:, ::-1]), E.pair_features(pos, swap=True), atol=1e-6)
    held = E.fixed_length(pos)
    assert len(held) == E.FRAMES and np.all(held[len(pos):] == held[len(pos) - 1])
    assert len(E.fixed_length(np.repeat(pos, 3, 0))) == E.FRAMES  # a long motion is cut


def test_info_nce_is_lower_for_matching_pairs_and_counts_equal_texts_as_positives():
    torch.manual_seed(0)
    m = torch.nn.functional.normalize(torch.randn(8, 16), dim=-1)
    scale = torch.tensor(np.log(1 / 0.07))
    eye = torch.eye(8, dtype=torch.bool)
    matched = E.info_nce(m, m, eye, scale)
    shuffled = E.info_nce(m, m[torch.randperm(8)], eye, scale)
    assert matched < shuffled
    # two motions with the same text, both mapped onto it: each row's target spreads over
    # both, so the loss is at its floor, the target's entropy (2 of 8 rows at log 2)
    same = eye.clone()
    same[0, 1] = same[1, 0] = True
    dup = m.clone()
    dup[1] = dup[0]
    assert float(E.info_nce(dup, dup, same, torch.tensor(np.log(100.0)))) == pytest.approx(np.log(2) / 4, abs=1e-3)


class _Text:
    """A stand-in for the frozen sentence encoder: a fixed random vector per text."""

    def encode(self, texts):
        out = []
        for t in texts:
            g = torch.Generator().manual_seed(sum(map(ord, t)))
            out.append(torch.nn.functional.normalize(torch.randn(384, generator=g), dim=0))
        return torch.stack(out)


def _tiny_sets():
    kinds = ["handshake", "wave", "bow", "approach"]
    items = [(f"{k}{s}", k, [f"people {k} {s % 2}."], _clip_pos(k, s)) for k in kinds for s in range(4)]
    return E.MotionSet.from_positions(items), kinds


def test_a_trained_evaluator_round_trips_through_its_checkpoint(tmp_path):
    data, _ = _tiny_sets()
    cfg = E.EvaluatorConfig(width=32, layers=1, heads=2, embed=16)
    model, info = E.train_evaluator(data, data, _Text(), cfg, steps=4, batch=8, eval_every=2, log=lambda *_: None)
    assert [h["step"] for h in info["history"]] == [2, 4] and any(h.get("best") for h in info["history"])
    E.save_evaluator(tmp_path / "ev.safetensors", model, {"steps": 4})
    emb, meta = E.load_evaluator(tmp_path / "ev.safetensors")
    emb.text_encoder = _Text()
    got = emb.motions(data.feats)
    want = E.Embedder(model, _Text()).motions(data.feats)
    np.testing.assert_allclose(got, want, atol=5e-3)  # weights stored in float16
    assert np.allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-5) and meta["steps"] == 4


def test_a_missing_or_foreign_evaluator_checkpoint_is_refused_by_name(tmp_path):
    from interagent import checkpoint

    with pytest.raises(FileNotFoundError, match="make it with `interagent evaluator train`"):
        E.load_evaluator(tmp_path / "none.safetensors")
    checkpoint.save(tmp_path / "other.safetensors", {"x": torch.zeros(1)}, {"kind": "inter_dit"})
    with pytest.raises(checkpoint.CheckpointError, match="holds a 'inter_dit', not a 'text_motion_evaluator'"):
        E.load_evaluator(tmp_path / "other.safetensors")


def test_the_duplicate_cap_is_one_for_distinct_texts_and_falls_with_repeats():
    data, _ = _tiny_sets()
    distinct = E.MotionSet(data.feats, [[f"text {i}"] for i in range(len(data))], data.kinds, data.ids)
    assert E.duplicate_cap(distinct, batch=8) == [1.0, 1.0, 1.0]
    cap = E.duplicate_cap(data, batch=8)  # 16 motions, 8 distinct texts, each twice
    assert cap[0] < 1.0 and cap[2] == 1.0


@pytest.mark.slow
def test_the_tables_end_to_end_on_a_tiny_library_and_models(tmp_path, monkeypatch, capsys):
    from test_control import save_tiny_checkpoint

    from interagent.cli import main
    from interagent.evaluation.evaluator import (
        EvaluatorConfig,
        MotionSet,
        library_items,
        save_evaluator,
        train_evaluator,
    )
    from interagent.motion.library import MotionLibrary, build_dataset
    from interagent.tracking.collect import write_shard

    monkeypatch.setenv("INTERAGENT_DATA", str(tmp_path / "data"))
    build_dataset(tmp_path / "data" / "motions" / "v3", n_clips=4 * len(G.KINDS), seed=0, workers=1, progress=False)
    lib = MotionLibrary.open_default()
    # "Phys-GT": the clips' own kinematics stand in for the tracker's rollouts, one clip left out
    ids = [c for c in lib.clip_ids() if c != lib.clip_ids("test")[0]]
    rollouts = [{"qpos": lib.get(c).qpos().astype(np.float32), "qvel": np.zeros((lib.get(c).num_frames, 2, 34), np.float32),
                 "target": np.zeros((lib.get(c).num_frames, 2, 28), np.float32), "clip_id": c, "kind": lib.get(c).kind,
                 "texts": lib.get(c).texts, "rollout": 0, "try": 1} for c in ids]  # fmt: skip
    (tmp_path / "roll").mkdir()
    write_shard(tmp_path / "roll" / "shard_0000.npz", rollouts, {c: lib.split(c) for c in ids})
    train = MotionSet.from_positions(library_items(lib, "train"))
    model, _ = train_evaluator(train, train, _Text(), EvaluatorConfig(width=32, layers=1, heads=2, embed=16), steps=2, batch=16, eval_every=2,
                               log=lambda *_: None)  # fmt: skip
    save_evaluator(tmp_path / "ev.safetensors", model, {"steps": 2, "data": "tiny"})
    monkeypatch.setattr("interagent.model.text.make_text_encoder", lambda name="minilm", **kw: _Text())
    save_tiny_checkpoint(tmp_path / "tiny.safetensors")
    common = ["--evaluator", str(tmp_path / "ev.safetensors"), "--rollouts", str(tmp_path / "roll"), "--variants", str(tmp_path / "tiny.safetensors"),
              "--batch", "8", "--seconds", "0.2", "--pairs", "4", "--mm-texts", "2", "--mm-repeats", "2", "--out", str(tmp_path / "results"), "--json"]  # fmt: skip
    assert main(["eval", "--table", "main", *common]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = {(r["method"], r["texts"]): r for r in res["rows"]}
    assert set(rows) == {("GT", "train"), ("Phys-GT", "train"), ("tiny", "train"), ("tiny", "held-out")}
    assert rows[("Phys-GT", "train")]["missing"] == 1 and rows[("GT", "train")]["acted_out_and_standing"] == 1.0
    tiny = rows[("tiny", "train")]
    assert np.isfinite(tiny["fid"]["mean"]) and len(tiny["r_precision"]["mean"]) == 3 and np.isfinite(tiny["multimodality"]["mean"])
    assert tiny["acted_out_and_standing"] == 0.0  # 0.2 s episodes of an untrained model act nothing out
    assert tiny["rtf"] > 0 and rows[("tiny", "held-out")]["rtf"] == tiny["rtf"]  # one pair alone, measured once for the method
    assert len(json.loads(next((tmp_path / "data" / "generations").rglob("rtf.json")).read_text())) == 1
    md = (tmp_path / "results" / "main.md").read_text()
    assert "| GT | train |" in md and (tmp_path / "results" / "main.csv").is_file() and (tmp_path / "results" / "main_acted_out.png").is_file()
    cached = sorted((tmp_path / "data" / "generations").rglob("*.npz"))
    assert len(cached) == 2 * 17 + 2 * (2 - 1)  # both text sets per test clip; multimodality adds seeds 1.. (seed 0 is the main episode)
    stamp = [p.stat().st_mtime_ns for p in cached]
    assert main(["eval", "--table", "physics", *common]) == 0  # the same episodes, from the cache
    assert [p.stat().st_mtime_ns for p in cached] == stamp
    phys = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {r["method"] for r in phys["rows"]} == {"GT", "Phys-GT", "tiny"} and all(r["interpenetration_mm"] >= 0 for r in phys["rows"])
    assert main(["eval", "--table", "interactions", *common]) == 0
    inter = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert inter["all"]["Passes"] == 1.0 and inter["all"]["Standing still passes"] == 0.0
    assert main(["eval", "--table", "reactive", *common]) == 0
    reactive = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [r["method"] for r in reactive["rows"]] == ["GT", "tiny"] and all(0.0 <= r["reacted"] <= 1.0 for r in reactive["rows"])
    pinned = [json.loads(bytes(np.load(p)["info"]).decode())["pin"] for p in sorted((tmp_path / "data" / "generations").rglob("*.npz"))]
    assert sum(p is not None for p in pinned) == 17  # one reactive episode per test clip, the actor pinned
    assert main(["eval", "--table", "evaluator", *common]) == 0
    ev = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert ev["rows"]["GT test clips"]["motions"] == 17 and len(ev["duplicate_cap"]) == 3
    assert main(["eval", "--table", "main", *common[:-1], "--batch", "96", "--json"]) != 0
    assert "R-precision needs a batch of 96" in capsys.readouterr().err
    assert main(["eval", "--table", "main", "--variants", "nosuch", *common[:4]]) != 0
    err = capsys.readouterr().err
    assert "no checkpoint" in err and "retrieval" in err  # the message lists the variants, the baseline among them
    # the retrieval + tracker baseline as a row of its own: the shipped tracker on the nearest text's train clip
    assert main(["eval", "--table", "main", *common[:4], "--variants", "retrieval", *common[6:]]) == 0
    base = {(r["method"], r["texts"]): r for r in json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"]}
    assert {("retrieval", "train"), ("retrieval", "held-out")} <= set(base) and base[("retrieval", "train")]["multimodality"]["mean"] == 0.0
    assert "retrieval: the train clip whose text is nearest" in (tmp_path / "results" / "main.md").read_text()
    # an Inter-DiT with the blended execution (the shipped tracker on its legs): a row of its own, its episodes cached apart
    assert main(["eval", "--table", "main", *common[:4], "--variants", f"{tmp_path / 'tiny.safetensors'}+blended", *common[6:]]) == 0
    blended = {(r["method"], r["texts"]) for r in json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"]}
    assert {("tiny+blended", "train"), ("tiny+blended", "held-out")} <= blended
    assert len(list(next((tmp_path / "data" / "generations").glob("tiny+blended-*")).glob("*.npz"))) == len(cached)
    # the ablation and sparsity tables: their variants from one folder, the missing ones named
    for name in ("fig3", "sig3_1of4", "sig3_joint_1of2"):
        save_tiny_checkpoint(tmp_path / "table" / f"inter_dit_{name}.safetensors", name=name)
    table = [*common[:4], *common[6:], "--table-variants", str(tmp_path / "table")]
    assert main(["eval", "--table", "sparsity", *table]) == 0
    sp = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    got = {r["method"]: (r["ig_attention"], r["ratio"]) for r in sp["rows"]}
    assert got == {"GT": ("-", None), "Phys-GT": ("-", None), "fig3": ("non-sparse", 1.0), "sig3_1of4": ("edge-based", 0.25),
                   "sig3_joint_1of2": ("joint-based", 0.5)}  # fmt: skip
    assert "sig3_1of8" in sp["missing"] and "fig3" not in sp["missing"] and (tmp_path / "results" / "sparsity.png").is_file()
    tf = {r["method"]: r["teacher_forced"] for r in sp["rows"]}
    assert tf["GT"] is None and tf["Phys-GT"] is None and all(tf[n] > 0 for n in ("fig3", "sig3_1of4", "sig3_joint_1of2"))
    md = (tmp_path / "results" / "sparsity.md").read_text()
    assert "| sig3_1of4 | edge-based | 1/4 |" in md and "Not in the table" in md
    assert main(["eval", "--table", "ablation", *table]) == 0
    ab = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [r["method"] for r in ab["rows"]] == ["GT", "Phys-GT", "fig3"] and set(ab["missing"]) == {"rs3", "fig1", "fig2", "sig3"}
    assert "| fig3 | FIG | 3 |" in (tmp_path / "results" / "ablation.md").read_text()
    # the folder's variants executed blended: rows of their own, named so, the execution said in the notes
    assert main(["eval", "--table", "ablation", *table, "--execution", "blended"]) == 0
    ab = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [r["method"] for r in ab["rows"]] == ["GT", "Phys-GT", "fig3+blended"]
    assert next((tmp_path / "data" / "generations").glob("inter_dit_fig3+blended-*")).is_dir()
    md = (tmp_path / "results" / "ablation.md").read_text()
    assert "| fig3+blended | FIG | 3 |" in md and "executes its windows blended" in md
    assert main(["eval", "--table", "ablation", *table[:-1], str(tmp_path / "none")]) != 0
    assert "none of the variants" in capsys.readouterr().err


def test_the_information_cap_counts_the_texts_a_motion_cannot_tell_apart():
    # 8 motions: two kinds, four each; the hand-free texts of a kind are indistinguishable
    kinds = ["hug"] * 4 + ["wave"] * 4
    hands = ["right", "left"] * 4
    texts = ["two people hug."] * 4 + ["one waves a right hand.", "one waves a left hand."] * 2
    cap = E.information_cap(kinds, hands, texts, batch=8)
    # a hug ranks among 4 hug texts: 1/4, 2/4, 3/4; a wave among the 2 texts naming its hand
    assert cap == pytest.approx([(0.25 + 0.5) / 2, (0.5 + 1.0) / 2, (0.75 + 1.0) / 2])
