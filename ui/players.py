"""What plays on screen: one interface for a clip played back kinematically (ClipPlayer, here)
and the live session (LivePlayer, ui/live.py). The app calls the current player; what only
makes sense live (prompts, pushes, pins, saving) goes to the live player itself."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from interagent.motion.clip import MotionClip


class Player(Protocol):
    """A source of frames with a cursor that the display thread moves on."""

    mode: str
    """Either "clip" or "live"."""

    @property
    def frame(self) -> int:
        """The frame on screen."""
        ...

    @property
    def grey_agent(self) -> int | None:
        """The agent drawn grey (pinned to a clip), if any."""
        ...

    @property
    def halted(self) -> bool:
        """True when the player stopped by itself and has nothing more to show until told."""
        ...

    def pairs(self) -> list[tuple[np.ndarray, np.ndarray | None]]:
        """Per pair on screen, qpos (2, 35) and the kept-edge attention (or None) of the frame."""
        ...

    def root_xy(self) -> np.ndarray:
        """Root positions (T, pairs * 2, 2) the cameras frame."""
        ...

    def tick(self, dt: float, playing: bool, speed: float) -> bool:
        """Move on by dt wall seconds (when playing); True when the picture must be drawn again."""
        ...

    def seek(self, frame: int) -> None: ...

    def step(self) -> None:
        """One frame on (the caller has paused)."""
        ...

    def restart(self) -> bool:
        """Back to the first frame; True when the player then plays on by itself."""
        ...

    def set_running(self, running: bool) -> None:
        """Playing or paused, as the Play button says."""
        ...

    def leave(self) -> None:
        """Another player takes the screen."""
        ...


class ClipPlayer:
    """A clip (library clip or saved episode) played back in a loop at its own frame rate."""

    mode = "clip"
    grey_agent = None
    halted = False

    def __init__(self, clip: MotionClip):
        self.load(clip)

    def load(self, clip: MotionClip) -> None:
        self.clip, self.qpos = clip, clip.qpos()
        self.time, self.frame = 0.0, 0

    @property
    def clip_id(self) -> str:
        return self.clip.clip_id

    def pairs(self) -> list[tuple[np.ndarray, np.ndarray | None]]:
        attention = getattr(self.clip, "attention", None)
        return [(self.qpos[self.frame], None if attention is None else attention[min(self.frame, len(attention) - 1)])]

    def root_xy(self) -> np.ndarray:
        return self.clip.root_pos[..., :2]

    def tick(self, dt: float, playing: bool, speed: float) -> bool:
        """Move the clip clock on by dt wall seconds (looping); True if the frame changed."""
        if not playing:
            return False
        duration = self.clip.num_frames / self.clip.fps
        self.time = (self.time + dt * speed) % duration
        frame = min(int(self.time * self.clip.fps), self.clip.num_frames - 1)
        changed, self.frame = frame != self.frame, frame
        return changed

    def seek(self, frame: int) -> None:
        self.frame = int(np.clip(frame, 0, self.clip.num_frames - 1))
        self.time = self.frame / self.clip.fps

    def step(self) -> None:
        self.frame = (self.frame + 1) % self.clip.num_frames

    def restart(self) -> bool:
        self.seek(0)
        return False

    def set_running(self, running: bool) -> None:
        pass  # the display thread's clock is the clip's

    def leave(self) -> None:
        pass
