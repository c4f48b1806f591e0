"""Episodes as pictures people can share: an offscreen MP4 (with the SIG edges drawn), GLB
meshes per frame that trimesh reads back, and a run's training curves as a PNG.

Rendering runs in a child process here, as `interagent render` and the studio's Record run it:
Mesa's software EGL brings its own LLVM, and a process that has loaded it crashes when it later
loads torch.compile's Triton (another LLVM)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from interagent.control import Episode
from interagent.motion.rest_pose import rest_qpos
from interagent.rules import REST_GAP


def _episode(steps=12, heads=4):
    rng = np.random.default_rng(0)
    q = rest_qpos(REST_GAP)
    qpos = [q + np.r_[0.01 * t, np.zeros(69)].reshape(2, 35) for t in range(steps)]  # agent 0 walks along x
    att = [rng.random((2, 2, heads, 15, 15)).astype(np.float16) for _ in range(steps)]
    return Episode(qpos=qpos, qvel=[np.zeros((2, 34))] * steps, actions=[q[:, 7:]] * steps, attention=att,
                   prompts=[(0, "two people shake hands."), (6, "two people hug.")])  # fmt: skip


def _render(*args) -> dict:
    """`interagent render ... --json` in a child process; its JSON result."""
    done = subprocess.run([sys.executable, "-m", "interagent", "render", *map(str, args), "--json"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_an_episode_renders_to_an_mp4_with_every_frame_and_edges(tmp_path):
    import imageio.v3 as iio

    from interagent.render import captions

    path = tmp_path / "ep.npz"
    _episode().save(path)
    out = tmp_path / "videos" / "ep.mp4"
    res = _render(path, "--out", out, "--width", 96, "--height", 64, "--edges")
    assert res["frames"] == 12 and res["fps"] == 30 and res["edges"] and out.is_file() and not list(out.parent.glob("*.part*"))
    frames = iio.imread(out)
    assert frames.shape == (12, 64, 96, 3) and frames.std() > 5  # a picture, not a blank
    plain = _render(path, "--out", tmp_path / "plain.mp4", "--width", 96, "--height", 64, "--every", 3, "--no-captions")
    assert plain["frames"] == 4 and plain["fps"] == 10
    assert captions(_episode())[7].endswith("two people hug.") and captions(_episode())[0].startswith("  0.0 s")


def test_edges_change_the_picture(tmp_path):
    import imageio.v3 as iio

    path = tmp_path / "ep.npz"
    _episode(steps=1).save(path)
    _render(path, "--out", tmp_path / "edges.mp4", "--width", 96, "--height", 64, "--edges", "--no-captions")
    _render(path, "--out", tmp_path / "plain.mp4", "--width", 96, "--height", 64, "--no-captions")
    a, b = (iio.imread(tmp_path / f"{n}.mp4")[0].astype(int) for n in ("edges", "plain"))
    assert np.abs(a - b).sum() > 1000


@pytest.mark.parametrize("bad, match", [(dict(camera="moon"), "unknown camera"), (dict(width=100), "multiples of 8"),
                                        (dict(every=0), "every"), (dict(height=8), "video size")])  # fmt: skip
def test_bad_render_options_are_named(bad, match):
    from interagent.render import RenderOptions

    with pytest.raises(ValueError, match=match):
        RenderOptions(**bad)


def test_a_missing_gl_backend_says_what_to_install(monkeypatch):
    import mujoco.egl

    from interagent import render

    def broken(*args):
        raise OSError("libEGL.so.1: cannot open shared object file")

    monkeypatch.setattr(mujoco.egl, "GLContext", broken)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    with pytest.raises(render.RenderError, match="libegl1 libgl1-mesa-dri"):
        render.gl_context(64, 64)


def test_render_refuses_what_is_not_an_episode_or_an_mp4(tmp_path):
    from interagent.render import render_episode

    (tmp_path / "x.npz").write_bytes(b"not an episode")
    with pytest.raises(ValueError, match="not an episode file"):
        render_episode(tmp_path / "x.npz", tmp_path / "x.mp4", progress=False)
    with pytest.raises(ValueError, match=r"\.mp4"):
        render_episode(_episode(), tmp_path / "x.avi", progress=False)


def test_meshes_per_frame_read_back_with_both_bodies(tmp_path):
    import trimesh

    from interagent.mesh_export import export_episode
    from interagent.sim import constants as C

    ep = _episode(steps=9)
    res = export_episode(ep, tmp_path / "meshes", every=2, progress=False)
    files = sorted((tmp_path / "meshes").glob("frame_*.glb"))
    assert res["frames"] == len(files) == 5 and res["nodes"] == 2 * C.N_BODIES
    info = json.loads((tmp_path / "meshes" / "frames.json").read_text())
    assert info["steps"] == [0, 2, 4, 6, 8] and info["fps"] == 15
    first, last = trimesh.load(files[0]), trimesh.load(files[-1])
    assert len(first.graph.nodes_geometry) == 2 * C.N_BODIES
    assert "agent0/pelvis" in first.graph.nodes and "agent1/head" in first.graph.nodes
    # agent 0 moved 8 cm along x between step 0 and step 8; the partner stayed
    t0, _ = first.graph["agent0/pelvis"]
    t8, _ = last.graph["agent0/pelvis"]
    np.testing.assert_allclose(t8[:3, 3] - t0[:3, 3], [0.08, 0, 0], atol=1e-6)
    np.testing.assert_allclose(last.graph["agent1/pelvis"][0], first.graph["agent1/pelvis"][0], atol=1e-9)
    np.testing.assert_allclose(t0[:3, 3], ep.qpos[0][0, :3], atol=1e-6)
    assert first.bounds[1, 2] > 1.4  # standing people, z up


def test_a_run_plots_its_curves_and_a_torn_last_line_is_skipped(tmp_path):
    from interagent.plot import curves, plot_run, read_log, smooth

    run = tmp_path / "run"
    run.mkdir()
    recs = [{"iteration": i, "env_steps": 1000 * i, "charts/reward": 0.1 * i, "charts/fail_rate": 0.5 / i, "charts/sps": 900} for i in range(1, 30)]
    (run / "log.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + '\n{"iteration": 30, "env')
    assert len(read_log(run)) == 29
    xkey, cs = curves(read_log(run))
    assert xkey == "env_steps" and "charts/sps" not in cs
    np.testing.assert_allclose(cs["charts/success_rate"][1], 1 - np.array([r["charts/fail_rate"] for r in recs]))
    res = plot_run(run, tmp_path / "curves.png")
    assert (tmp_path / "curves.png").stat().st_size > 5000 and res["records"] == 29
    np.testing.assert_allclose(smooth(np.array([1.0, 3.0, 5.0]), 2), [1.0, 2.0, 4.0])
    with pytest.raises(ValueError, match="no curve named loss"):
        curves(read_log(run), ["loss"])
    with pytest.raises(FileNotFoundError, match="log.jsonl"):
        read_log(tmp_path / "nowhere")


def test_the_commands_export_and_plot_and_renders_refusals(tmp_path, capsys):
    from interagent.cli import main

    path = tmp_path / "ep.npz"
    _episode(steps=6).save(path)
    assert main(["export", str(path), "--out", str(tmp_path / "glb"), "--every", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["frames"] == 2
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "log.jsonl").write_text("\n".join(json.dumps({"step": s, "loss": 1.0 / s}) for s in range(1, 9)))
    assert main(["plot", str(tmp_path / "run"), "--out", str(tmp_path / "c.png"), "--json"]) == 0
    assert (tmp_path / "c.png").is_file()
    assert main(["render", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "m.mp4")]) == 2
    assert "episode file not found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        main(["render", str(path), "--out", str(tmp_path / "x.mp4"), "--every", "0"])
    assert stop.value.code == 2 and "--every" in capsys.readouterr().err
