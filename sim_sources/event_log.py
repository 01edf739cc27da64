"""The recorder's ``events.log``: every message that is not EMG, gaze or a frame, with its receive time.

Records ``<f8 receive time (recorder's monotonic clock, s), <u2 key length, <u4 payload length, key, payload>``
with the raw msgpack payload. A partial tail record (a killed recorder) is ignored. No heavy imports here:
the recorder (a device-side peer) writes this format.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from pathlib import Path

EVENT_HEAD = struct.Struct("<dHI")


def pack_event(t_local: float, key: str, payload: bytes) -> bytes:
    k = key.encode()
    return EVENT_HEAD.pack(t_local, len(k), len(payload)) + k + payload


def read_event_log(path: str | os.PathLike) -> Iterator[tuple[float, str, bytes]]:
    """(receive time, key, raw payload) records of an ``events.log``; a partial tail record is ignored."""
    data = Path(path).read_bytes()
    i = 0
    while i + EVENT_HEAD.size <= len(data):
        t, nk, np_ = EVENT_HEAD.unpack_from(data, i)
        j = i + EVENT_HEAD.size
        if j + nk + np_ > len(data):
            return
        yield t, data[j:j + nk].decode(errors="replace"), data[j + nk:j + nk + np_]
        i = j + nk + np_
