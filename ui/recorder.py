"""The studio's Record button: the live episode as an MP4, rendered offscreen by
`interagent render` in a child process (its own OpenGL context and CPU time, so the live
display keeps its pace), with a message in the page when the video is written or fails."""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path


class Recorder:
    def __init__(self, folder: Path, say: Callable[..., None]):
        self.folder, self.say = Path(folder), say
        self.proc: subprocess.Popen | None = None
        self.last: Path | None = None

    @property
    def busy(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def record(self, episode: Path, edges: bool = False, camera: str = "side") -> Path | None:
        """Start rendering the saved `episode`; None (and a message) while a video is still being made."""
        if self.busy:
            self.say(f"A video is still being made (`{self.last}`); wait for it to finish.", error=True)
            return None
        self.folder.mkdir(parents=True, exist_ok=True)
        out = self.folder / (Path(episode).stem + ".mp4")
        cmd = [sys.executable, "-m", "interagent", "render", str(episode), "--out", str(out), "--camera", camera, "--json"]
        self.proc = subprocess.Popen(cmd + (["--edges"] if edges else []), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.last = out
        threading.Thread(target=self._wait, args=(self.proc, out), name="studio-recorder", daemon=True).start()
        return out

    def _wait(self, proc: subprocess.Popen, out: Path) -> None:
        _, err = proc.communicate()
        if proc.returncode == 0 and out.is_file():
            self.say(f"Video written: `{out}`")
        elif proc.returncode is not None and proc.returncode < 0:
            return  # stopped with the studio
        else:
            tail = (err or "").strip().splitlines()[-1:] or ["no message"]
            self.say(f"**The video failed:** {tail[0]}", error=True)

    def wait(self, timeout: float | None = None) -> int | None:
        """Block until the running video is done; its exit status (None: none ran)."""
        return None if self.proc is None else self.proc.wait(timeout)

    def close(self) -> None:
        if self.busy:
            self.proc.terminate()
