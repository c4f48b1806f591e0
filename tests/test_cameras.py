"""The studio's cameras follow a live pair that leaves the middle of the view: moved along the
floor by just enough, angle and zoom kept; a camera still on the pair stays put."""

import contextlib

import numpy as np

from ui.cameras import FOLLOW_SLACK_M, Cameras


class _Camera:
    def __init__(self, position, look_at):
        self.position, self.look_at, self.update_timestamp = np.array(position, float), np.array(look_at, float), 1.0


class _Client:
    def __init__(self, camera):
        self.camera = camera

    def atomic(self):
        return contextlib.nullcontext()


class _Server:
    def __init__(self, clients):
        self.initial_camera = _Camera((3.0, 3.0, 3.0), (0.0, 0.0, 0.8))
        self.clients = clients

    def get_clients(self):
        return dict(enumerate(self.clients))


def test_a_camera_follows_the_pair_along_the_floor_once_it_leaves_the_slack():
    far = _Client(_Camera((1.0, -4.0, 2.0), (0.0, 0.0, 0.8)))
    near = _Client(_Camera((5.0, -4.0, 2.0), (3.2, 0.0, 0.8)))
    server = _Server([far, near])
    cameras = Cameras(server, lambda: np.zeros((1, 2, 2)))
    pair = np.array([[2.5, 0.0], [3.5, 0.0]])  # the midpoint is 3 m along x
    offset = far.camera.position - far.camera.look_at
    assert cameras.follow(pair) == 1
    np.testing.assert_allclose(far.camera.look_at, [3.0 - FOLLOW_SLACK_M, 0.0, 0.8])  # just enough: the pair at the slack's edge
    np.testing.assert_allclose(far.camera.position - far.camera.look_at, offset)  # angle and zoom kept
    np.testing.assert_allclose(near.camera.look_at, [3.2, 0.0, 0.8])  # still within the slack: not moved
    np.testing.assert_allclose(server.initial_camera.look_at[:2], [3.0 - FOLLOW_SLACK_M, 0.0])
    assert cameras.follow(pair) == 0  # nothing more to do
