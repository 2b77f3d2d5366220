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
