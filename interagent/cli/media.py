"""Commands that turn runs into pictures: an episode as a video (`render`) or as meshes
(`export`), and a run's training curves (`plot`)."""

from __future__ import annotations

import argparse

from interagent.cli import flags
from interagent.cli.common import CliError, add_command


def cmd_render(args: argparse.Namespace) -> dict:
    from interagent.render import RenderError, RenderOptions, render_episode

    opts = RenderOptions(camera=args.camera, width=args.width, height=args.height, edges=args.edges, top_k=args.top_k,
                         layer=("window", "history").index(args.layer), every=args.every, captions=not args.no_captions)  # fmt: skip
    try:
        return render_episode(args.episode, args.out, opts, progress=not args.json)
    except RenderError as err:
        raise CliError(str(err)) from err


def cmd_export(args: argparse.Namespace) -> dict:
    from interagent.mesh_export import export_episode

    return export_episode(args.episode, args.out, every=args.every, progress=not args.json)


def cmd_plot(args: argparse.Namespace) -> dict:
    from interagent.plot import plot_run

    return plot_run(args.run, args.out, keys=args.keys, smooth_window=args.smooth)


def add_media_commands(sub) -> None:
    from interagent.render import CAMERAS

    sp = add_command(sub, "render", cmd_render, "an episode file as an MP4, rendered offscreen (EGL or OSMesa), SIG edges drawn with --edges")
    sp.add_argument("episode", help="an episode file (.npz) that generate or the studio saved")
    sp.add_argument("--out", required=True, help="the video file (.mp4)")
    sp.add_argument("--camera", choices=tuple(CAMERAS), default="side")
    sp.add_argument("--width", type=flags.whole(16, 3840), default=640)
    sp.add_argument("--height", type=flags.whole(16, 2160), default=368)
    sp.add_argument("--edges", action="store_true", help="draw the kept interaction-graph edges, coloured by attention weight")
    sp.add_argument("--top-k", type=flags.whole(1, 450), default=12, help="edges drawn per frame")
    sp.add_argument("--layer", choices=("window", "history"), default="window", help="the IG attention of the predicted window or of the history")
    sp.add_argument("--every", type=flags.whole(1, 30), default=1, help="render every n-th control step")
    sp.add_argument("--no-captions", action="store_true", help="leave out the prompt and time in the corner")
    sp = add_command(sub, "export", cmd_export, "an episode file as meshes: one GLB per frame (both bodies' geoms) plus frames.json")
    sp.add_argument("episode", help="an episode file (.npz)")
    sp.add_argument("--out", required=True, help="the folder to write")
    sp.add_argument("--every", type=flags.whole(1, 18000), default=1, help="export every n-th control step")
    sp = add_command(sub, "plot", cmd_plot, "a run's training curves (its log.jsonl: loss, reward, success, ...) as a PNG")
    sp.add_argument("run", help="a run folder (or its log.jsonl)")
    sp.add_argument("--out", required=True, help="the PNG file")
    sp.add_argument("--keys", nargs="+", default=None, help="only these curves (names as in the log)")
    sp.add_argument("--smooth", type=flags.whole(1, 10000), default=20, help="running mean over this many records")
