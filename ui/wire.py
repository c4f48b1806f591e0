"""A client of the studio's websocket that reads viser's wire format, as a browser tab would:
per message the decompressed and compressed sizes (8 bytes each, little-endian), then a zstd
msgpack bundle of messages. `frames` counts the pose updates of one scene node (the first
body batch): the frames delivered to this client after viser drops those it cannot take.

Like a tab, it first reports its camera (a msgpack `ViewerCameraMessage`): only then does the
server count it as a connected client, with its connect and disconnect callbacks."""

from __future__ import annotations

import time

import msgspec
import viser
import zstandard
from websockets.sync.client import connect

BODY_NODE = "/mujoco/batch0"
CAMERA = {"type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (3.0, -3.0, 1.5), "fov": 0.87, "near": 0.01, "far": 100.0,
          "image_height": 720, "image_width": 1280, "look_at": (0.0, 0.0, 0.8), "up_direction": (0.0, 0.0, 1.0)}  # fmt: skip
"""The camera a 1280 x 720 tab reports when it opens."""


class WireClient:
    """One connection; `receive(seconds)` reads and counts until then."""

    def __init__(self, port: int, node: str = BODY_NODE, host: str = "127.0.0.1"):
        self.node = node
        self.ws = connect(f"ws://{host}:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None, open_timeout=10)
        self.zstd = zstandard.ZstdDecompressor()
        self.frames = self.messages = self.nbytes = 0
        self.ws.send(msgspec.msgpack.encode(CAMERA))

    def __enter__(self) -> WireClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.ws.close()

    def receive(self, seconds: float, timeout: float = 5.0) -> dict:
        """Read for `seconds`; returns this stretch's frames, messages and bytes (also added
        to the running totals). A silent server for `timeout` s raises TimeoutError."""
        frames = messages = nbytes = 0
        start = time.monotonic()
        while time.monotonic() - start < seconds:
            raw = self.ws.recv(timeout=timeout)
            size, csize = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
            inner = msgspec.msgpack.decode(self.zstd.decompress(raw[16 : 16 + csize], max_output_size=size))
            messages += 1
            nbytes += len(raw)
            frames += sum(1 for m in inner["messages"] if m.get("name") == self.node and "batched_positions" in m.get("updates", {}))
        self.frames, self.messages, self.nbytes = self.frames + frames, self.messages + messages, self.nbytes + nbytes
        return {"frames": frames, "messages": messages, "bytes": nbytes, "seconds": time.monotonic() - start}
