"""A headless viser client speaking the browser's websocket protocol (tests, `tract bench serve`).

Server frames are ``[u64 msgpack size][u64 compressed size][zstd(msgpack)][pad][binary buffers]``,
where numpy arrays in the messages are ``{"__binary_index": i, "dtype": ...}`` placeholders into
the 8-byte-aligned buffers. A client counts as connected once it sent its camera.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
import time

import msgspec
import numpy as np
import viser
import websockets
import zstandard

CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": (1.0, 0.0, 0.0, 0.0),
    "position": (1.5, -1.0, 1.0),
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 480,
    "image_width": 640,
    "look_at": (0.5, 0.0, 0.2),
    "up_direction": (0.0, 0.0, 1.0),
}


def decode(frame: bytes) -> list[dict]:
    raw, comp = struct.unpack_from("<QQ", frame, 0)
    payload = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(frame[16 : 16 + comp], raw))
    offset, buffers = 16 + comp, []
    for n in payload.get("binaryBufferLengths", ()):
        offset += (8 - offset % 8) % 8
        buffers.append(frame[offset : offset + n])
        offset += n

    def resolve(x):
        if isinstance(x, dict):
            if "__binary_index" in x:
                return np.frombuffer(buffers[x["__binary_index"]], dtype=x["dtype"])
            return {k: resolve(v) for k, v in x.items()}
        if isinstance(x, list):
            return [resolve(v) for v in x]
        return x

    return [resolve(m) for m in payload["messages"]]


async def connect(port: int) -> websockets.ClientConnection:
    ws = await websockets.connect(
        f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None
    )
    await ws.send(msgspec.msgpack.encode(CAMERA))
    return ws


async def click(ws: websockets.ClientConnection, uuid: str, value: object = True) -> None:
    """What the browser sends when a button (or a button-group entry) is pressed."""
    message = {"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}}
    await ws.send(msgspec.msgpack.encode(message))


async def receive(ws: websockets.ClientConnection, seconds: float) -> list[dict]:
    """Every message the server sends in the next ``seconds``."""
    got: list[dict] = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        with contextlib.suppress(TimeoutError):
            got += decode(await asyncio.wait_for(ws.recv(), left))
    return got
