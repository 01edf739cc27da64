"""A fake of pupil-labs-realtime-api's simple ``Device`` for the ``neon`` driver test (no Neon simulator exists).

``device(address, port)`` is the driver's ``factory``. Configured by the JSON in ``GG_NEON_FAKE``:
``out`` (file: one JSON line per gaze sample / frame emitted: i, device t, local monotonic, x, y px, worn),
``n`` (gaze samples at 200 Hz), ``lose_after`` (the connection breaks before this sample), ``down_s`` (connecting
fails this long afterwards), ``offset_s`` (Companion clock minus local wall clock), ``bad`` (sample indices
after which a NaN, a wrong-typed and a backwards datum are injected), ``skip`` (sample indices never delivered,
as when the simple API's one-datum buffer is overwritten before it is read).

Timing: sample i is due at local monotonic ``base + i / 200`` and stamped with the Companion's Unix time of that
instant; after a reconnect the samples whose time passed while down are lost (as on the real link).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass

import numpy as np

FS = 200.0
FPS = 30.0
_state: dict = {}


def _config() -> dict:
    return json.loads(os.environ["GG_NEON_FAKE"])


def gaze_px(i: int) -> tuple[float, float]:
    return 100.0 + 10.0 * (i % 100), 50.0 + 7.0 * (i % 150)


@dataclass
class GazeData:
    x: object
    y: object
    worn: bool
    timestamp_unix_seconds: object


@dataclass
class VideoFrame:
    bgr_pixels: np.ndarray
    timestamp_unix_seconds: float


@dataclass
class Estimate:
    mean: float


@dataclass
class TimeEchoEstimates:
    time_offset_ms: Estimate
    roundtrip_duration_ms: Estimate


class FakeDevice:
    def __init__(self, cfg: dict) -> None:
        self.cfg = cfg
        st = _state
        if "base" not in st:
            st.update(base=time.monotonic() + 0.2, mono_ref=time.monotonic(), wall_ref=time.time(), next_i=0,
                      next_frame=0, lost=False)
        now = time.monotonic()  # samples due while the link was down are lost
        st["next_i"] = max(st["next_i"], int(np.ceil((now - st["base"]) * FS)))
        st["next_frame"] = max(st["next_frame"], int(np.ceil((now - st["base"]) * FPS)))
        self._pending: list = []
        self._out = open(cfg["out"], "a")

    def _companion(self, local: float) -> float:
        st = _state
        return local - st["mono_ref"] + st["wall_ref"] + self.cfg["offset_s"]

    def _record(self, **row) -> None:
        self._out.write(json.dumps(row) + "\n")
        self._out.flush()

    def estimate_time_offset(self) -> TimeEchoEstimates:
        return TimeEchoEstimates(Estimate(self.cfg["offset_s"] * 1e3), Estimate(0.5))

    def receive_gaze_datum(self, timeout_seconds: float | None = None):
        st, cfg = _state, self.cfg
        if self._pending:
            return self._pending.pop(0)
        i = st["next_i"]
        if i in cfg.get("skip", []):  # overwritten in the API's one-datum buffer before anyone read it
            i = st["next_i"] = i + 1
        if i >= cfg["n"]:
            time.sleep(timeout_seconds or 0)
            return None
        if i == cfg["lose_after"] and not st["lost"]:
            st["lost"] = True
            st["down_until"] = time.monotonic() + cfg["down_s"]
            raise ConnectionError("connection to the Companion lost")
        due = st["base"] + i / FS
        wait = due - time.monotonic()
        if wait > (timeout_seconds or 0):
            time.sleep(timeout_seconds or 0)
            return None
        time.sleep(max(0.0, wait))
        st["next_i"] = i + 1
        x, y = gaze_px(i)
        worn = i % 23 != 5
        t = self._companion(due)
        self._record(kind="gaze", i=i, t=t, local=due, x=x, y=y, worn=worn)
        if i in cfg.get("bad", []):
            self._pending += [GazeData(float("nan"), y, True, t + 1e-4), GazeData("x", y, True, t + 2e-4),
                              GazeData(x, y, True, t - 0.5)]
        return GazeData(x, y, worn, t)

    def receive_scene_video_frame(self, timeout_seconds: float | None = None):
        st = _state
        j = st["next_frame"]
        if st["lost"] and st.get("down_until", 0) > time.monotonic() or j >= self.cfg["n"] / FS * FPS:
            time.sleep(timeout_seconds or 0)
            return None
        due = st["base"] + j / FPS
        wait = due - time.monotonic()
        if wait > (timeout_seconds or 0):
            time.sleep(timeout_seconds or 0)
            return None
        time.sleep(max(0.0, wait))
        st["next_frame"] = j + 1
        t = self._companion(due)
        self._record(kind="frame", i=j, t=t, local=due)
        img = np.zeros((120, 160, 3), np.uint8)
        img[...] = (j * 9) % 256
        return VideoFrame(img, t)

    def close(self) -> None:
        self._out.close()


def device(address: str, port: int) -> FakeDevice:
    cfg = _config()
    if _state.get("down_until", 0) > time.monotonic():
        raise ConnectionError("Companion unreachable")
    return FakeDevice(cfg)
