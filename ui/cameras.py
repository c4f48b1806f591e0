"""The studio's cameras: a three-quarter view from the side of the first pair, framed on what is
shown. Every browser tab is framed when it connects and when the picture changes (a clip is
picked, a prompt goes live); in between each tab keeps its own camera, which follows a live pair
that walks or falls out of the middle of the view (`Cameras.follow`: moved along the floor,
its angle and zoom kept)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import viser

from interagent.motion.clip import MotionClip

CAMERA_OFFSET = (0.45, 1.0, 0.38)  # camera direction: along the pair axis, to its side, up
CAMERA_FOV = np.deg2rad(50.0)
FOLLOW_SLACK_M = 0.75
"""How far (m, on the floor) the pair's midpoint may move from where a camera looks before the
camera follows it."""


def frame_points(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera position and look-at point that keep root positions xy (T, pairs * 2, 2) in
    view: a three-quarter view from the side of the first pair, its agent 0 on the left."""
    lo, hi = xy.reshape(-1, 2).min(axis=0), xy.reshape(-1, 2).max(axis=0)
    look_at = np.array([*(lo + hi) / 2, 0.8])
    axis = (xy[:, 1] - xy[:, 0]).mean(axis=0)  # from agent 0 to agent 1
    axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-3 else np.array([1.0, 0.0])
    side = np.array([axis[1], -axis[0]])  # the camera stands here, looking back across the pair
    along, across, up = CAMERA_OFFSET
    direction = np.array([*(along * axis + across * side), up])
    distance = 2.6 + 1.1 * float(np.linalg.norm(hi - lo))
    return look_at + distance * direction / np.linalg.norm(direction), look_at


def frame_camera(clip: MotionClip) -> tuple[np.ndarray, np.ndarray]:
    return frame_points(clip.root_pos[..., :2])


def camera_ready(client: viser.ClientHandle) -> bool:
    try:  # viser asserts until the client's first camera message has arrived
        _ = client.camera.update_timestamp
        return True
    except AssertionError:
        return False


class Cameras:
    """Points the server's initial camera and every connected tab's camera at `root_xy()`, the
    root positions (T, pairs * 2, 2) of what is on screen."""

    def __init__(self, server: viser.ViserServer, root_xy: Callable[[], np.ndarray]):
        self.server, self.root_xy = server, root_xy

    def on_connect(self, client: viser.ClientHandle) -> None:
        """Per-client set-up: point this browser's camera at the pair."""
        deadline = time.monotonic() + 5.0
        while not camera_ready(client) and time.monotonic() < deadline:
            time.sleep(0.02)
        if camera_ready(client):
            self._frame(client, *frame_points(self.root_xy()))

    def frame_all(self) -> None:
        position, look_at = frame_points(self.root_xy())
        self.server.initial_camera.fov = CAMERA_FOV
        self.server.initial_camera.position = position
        self.server.initial_camera.look_at = look_at
        for client in self.server.get_clients().values():
            if camera_ready(client):
                self._frame(client, position, look_at)

    def follow(self, xy_now: np.ndarray, slack: float = FOLLOW_SLACK_M) -> int:
        """Keep the midpoint of the root positions `xy_now` (pairs * 2, 2) within `slack` m of
        where each tab's camera (and the initial camera) looks on the floor: a camera the pair has
        left moves along the floor by just enough, its angle and zoom kept. The tabs moved."""
        mid = np.asarray(xy_now, np.float64).reshape(-1, 2).mean(axis=0)
        _shifted(self.server.initial_camera, mid, slack)
        moved = 0
        for client in self.server.get_clients().values():
            if camera_ready(client):
                with client.atomic():
                    moved += _shifted(client.camera, mid, slack)
        return moved

    @staticmethod
    def _frame(client: viser.ClientHandle, position: np.ndarray, look_at: np.ndarray) -> None:
        with client.atomic():
            client.camera.fov = CAMERA_FOV
            client.camera.position = position
            client.camera.look_at = look_at


def _shifted(camera, mid: np.ndarray, slack: float) -> bool:
    """Move `camera` (position and look-at alike) along the floor until its look-at lies within
    `slack` m of `mid` (2,); whether it moved."""
    look_at = np.asarray(camera.look_at, np.float64)
    away = mid - look_at[:2]
    distance = float(np.linalg.norm(away))
    if distance <= slack:
        return False
    shift = np.array([*(away * (1.0 - slack / distance)), 0.0])
    camera.position = np.asarray(camera.position, np.float64) + shift
    camera.look_at = look_at + shift
    return True
