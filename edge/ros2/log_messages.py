"""A recorded session as ROS 2 messages (for MCAP logs): pure converters, times in ns on the session's time axis.

- EMG -> ``std_msgs/msg/Float32MultiArray`` per chunk of consecutive, evenly spaced samples (at most ``chunk``):
  ``layout.dim`` = [("samples", n, n * C), ("channels", C, C)], ``data`` row-major (n, C) volts; the message's log
  time is its first sample's capture time and sample i was captured 1 / fs later than sample i - 1 (a chunk never
  spans a gap in the EMG times);
- gaze -> ``geometry_msgs/msg/PointStamped`` per sample: stamp = capture time, ``frame_id`` ``scene_camera``,
  (x, y) normalized scene-camera coordinates (origin top-left), z 0; an invalid sample has x, y NaN;
- a scene frame -> ``sensor_msgs/msg/CompressedImage`` (format ``jpeg``, the JPEG bytes as recorded);
- a grasp command / posture -> ``std_msgs/msg/String`` (the grasp name);
- hand joints -> ``sensor_msgs/msg/JointState`` (:func:`edge.ros2.node.joint_state`).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from edge.ros2.node import header

GAZE_FRAME = "scene_camera"


def to_ns(t_s: float) -> int:
    """Seconds -> integer ns (rounded)."""
    return int(round(float(t_s) * 1e9))


def emg_runs(emg_t: np.ndarray, fs: float, chunk: int) -> Iterator[tuple[int, int]]:
    """``(start, stop)`` row ranges of at most ``chunk`` samples, each evenly spaced at 1 / fs (a step more than
    half a period off starts a new range)."""
    n = len(emg_t)
    if n == 0:
        return
    breaks = np.flatnonzero(np.abs(np.diff(emg_t) - 1.0 / fs) > 0.5 / fs) + 1
    edges = [0, *breaks.tolist(), n]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        for start in range(a, b, chunk):
            yield start, min(start + chunk, b)


def emg_message(samples: np.ndarray) -> dict:
    """(n, C) float32 volts -> Float32MultiArray fields."""
    n, c = samples.shape
    return {"layout": {"dim": [{"label": "samples", "size": n, "stride": n * c},
                               {"label": "channels", "size": c, "stride": c}], "data_offset": 0},
            "data": np.ascontiguousarray(samples, "<f4").reshape(-1)}


def gaze_message(t_ns: int, x: float, y: float) -> dict:
    return {"header": header(t_ns, GAZE_FRAME), "point": {"x": float(x), "y": float(y), "z": 0.0}}


def image_message(t_ns: int, jpeg: bytes, frame_id: str = GAZE_FRAME) -> dict:
    return {"header": header(t_ns, frame_id), "format": "jpeg", "data": bytes(jpeg)}
