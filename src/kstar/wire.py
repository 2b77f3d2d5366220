"""openpi's wire format: msgpack frames with numpy arrays as openpi encodes them.

``{b"__ndarray__": True, b"data": bytes, b"dtype": dtype.str, b"shape": shape}`` for an array,
``{b"__npgeneric__": True, b"data": value, b"dtype": dtype.str}`` for a numpy scalar. Only numpy and msgpack
are imported, so a server in another environment (:mod:`kstar.baselines.lerobot_server`, in LeRobot's) speaks
it without kstar's simulator.
"""

from __future__ import annotations

import msgpack
import numpy as np


def _pack_array(obj):
    """openpi's encoding of numpy arrays and scalars inside msgpack."""
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind in ("V", "O", "c"):
        raise TypeError(f"unsupported dtype {obj.dtype}")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def _unpack_array(obj: dict):
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def packb(obj) -> bytes:
    return msgpack.packb(obj, default=_pack_array)


def unpackb(data: bytes):
    return msgpack.unpackb(data, object_hook=_unpack_array)


async def answer(websocket, metadata: dict, infer, refused: type[Exception]) -> None:
    """One connection of a policy server: ``metadata`` on connect, then for every binary frame the packed reply
    of ``infer(observation)`` (run in a worker thread, so the event loop keeps answering pings); a bad frame
    or a ``refused`` request gets a text frame ``error: ...`` and the connection stays open, as does a fault
    of the policy itself. ``websockets`` is imported here, when a server runs."""
    import asyncio

    import websockets

    await websocket.send(packb(metadata))
    while True:
        try:
            data = await websocket.recv()
        except websockets.ConnectionClosed:
            return
        try:
            if isinstance(data, str):
                raise refused("send msgpack binary frames (openpi_client's packer), not text")
            try:
                obs = unpackb(data)
            except Exception as exc:  # msgpack's errors have no common base
                raise refused(f"the frame is not msgpack: {exc}") from exc
            reply = await asyncio.to_thread(infer, obs)
        except refused as exc:
            await websocket.send(f"error: {exc}")
            continue
        except Exception as exc:  # a fault of the policy itself: say so, keep serving
            await websocket.send(f"error: the policy failed on this request: {type(exc).__name__}: {exc}")
            continue
        await websocket.send(packb(reply))


def health(connection, request):
    """``GET /healthz`` answers ``200 OK`` (openpi's server does the same)."""
    import http

    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


async def listen(handler, host: str, port: int, ready=None) -> None:
    """Serve ``handler`` on ``ws://host:port`` until cancelled (no compression, no size limit, ``/healthz``);
    ``ready(port)`` is called once listening (port 0 picks a free one)."""
    from websockets.asyncio.server import serve

    async with serve(handler, host, port, compression=None, max_size=None, process_request=health) as server:
        if ready is not None:
            ready(server.sockets[0].getsockname()[1])
        await server.serve_forever()
