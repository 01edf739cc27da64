"""A recorded session (``gazegrasp record``'s directory, or any recording directory) as an MCAP file with ROS 2
schemas, so Foxglove and ``ros2 bag`` open it.

Profile ``ros2``; schemas ``ros2msg`` (the .msg text with its dependencies, :func:`edge.ros2.types.msg_schema`);
messages ``cdr`` (:mod:`edge.ros2.cdr`, the serializer ``gazegrasp ros2`` sends with). Topics (under ``namespace``):

==========================  ==================================  ==============================================
topic                       type                                one message per
==========================  ==================================  ==============================================
``emg``                     ``std_msgs/msg/Float32MultiArray``  chunk of up to ``emg_chunk_s`` of EMG (samples x
                                                                channels, volts; :mod:`edge.ros2.log_messages`)
``gaze``                    ``geometry_msgs/msg/PointStamped``  gaze sample (normalized x, y; NaN when invalid)
``scene/image/compressed``  ``sensor_msgs/msg/CompressedImage``  scene frame (JPEG as recorded; a non-JPEG video is
                                                                encoded at ``jpeg_quality``)
``grasp``                   ``std_msgs/msg/String``             grasp command in ``events.log`` (its name)
``posture``                 ``std_msgs/msg/String``             posture change in ``events.log`` (its name)
``hand/feedback``           ``sensor_msgs/msg/JointState``      hand feedback in ``events.log`` (the actuator's
                                                                ``P/U/actuator/hand`` or ``gazegrasp ros2``'s
                                                                ``P/U/ros2/hand``): positions rad, velocity as
                                                                reported, effort = motor current A
==========================  ==================================  ==============================================

Times (log time = publish time = header stamp, ns): EMG, gaze and frames at their recorded capture times; the
events at their receive times mapped onto the EMG axis as the cue labels are
(:func:`sim_sources.storage.receive_time_to_emg`), or left on the recorder's clock when the recording has no
armband clock bursts (the file's ``gazegrasp`` metadata record says which). MCAP times are unsigned: a session
with a negative time is refused. A metadata record ``gazegrasp`` holds the subject, EMG rate and channels, the
time axis and the message counts.
"""

from __future__ import annotations

import heapq
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from edge import wire
from edge.recording import RecordingError
from edge.ros2 import cdr, log_messages, node, rmw, types
from sim_sources.event_log import read_event_log

EMG, GAZE, IMAGE = "std_msgs/msg/Float32MultiArray", "geometry_msgs/msg/PointStamped", "sensor_msgs/msg/CompressedImage"
STRING, JOINT_STATE = "std_msgs/msg/String", "sensor_msgs/msg/JointState"
#: relative topic -> type
TOPICS = {"emg": EMG, "gaze": GAZE, "scene/image/compressed": IMAGE, "grasp": STRING, "posture": STRING,
          "hand/feedback": JOINT_STATE}


def _name(msg, _t_ns: int) -> dict:
    return node.string_message(msg.name)


#: key suffix in events.log -> (topic, decoder, message -> ROS message fields)
_EVENT_KINDS = {"/fusion/grasp": ("grasp", wire.decode_grasp, _name),
                "/actuator/posture": ("posture", wire.decode_posture, _name),
                "/actuator/hand": ("hand/feedback", wire.decode_hand_feedback, node.hand_joint_state),
                "/ros2/hand": ("hand/feedback", wire.decode_hand_feedback, node.hand_joint_state)}


def _events(d: Path, meta: dict[str, Any], counts: dict[str, int]) -> tuple[list[tuple[int, str, dict]], str]:
    # imported here, not at the top: keeps start-up fast
    from sim_sources.storage import receive_time_to_emg

    if not (d / "events.log").is_file():
        return [], "none"
    try:
        to_emg, axis = receive_time_to_emg(d, meta), "emg"
    except RecordingError:
        to_emg, axis = None, "recorder"
    out = []
    for t_rx, key, payload in read_event_log(d / "events.log"):
        kind = next((v for k, v in _EVENT_KINDS.items() if key.endswith(k)), None)
        if kind is None:
            continue
        topic, decoder, convert = kind
        try:
            msg = decoder(payload)
        except wire.WireError:
            counts["rejected_events"] = counts.get("rejected_events", 0) + 1
            continue
        t = float(to_emg(t_rx)) if to_emg is not None else t_rx
        t_ns = log_messages.to_ns(_non_negative(t, "event time"))
        out.append((t_ns, topic, convert(msg, t_ns)))
    out.sort(key=lambda item: item[0])
    return out, axis


def _non_negative(t: float, what: str) -> float:
    if not t >= 0:
        raise RecordingError(f"{what} {t} s is negative or not a number: MCAP times are unsigned ns")
    return t


def export_mcap(path: str | os.PathLike, out: str | os.PathLike, namespace: str = "/gazegrasp",
                emg_chunk_s: float = 0.01, jpeg_quality: int = 90, progress: bool = False,
                frames: bool = True) -> dict[str, Any]:
    """Write the recording at ``path`` to ``out`` (.mcap). Returns the counts per topic and the time axes.
    ``frames`` False leaves the scene frames out (a synthetic video is rendered and encoded frame by frame: slow)."""
    # imported here, not at the top: keeps start-up fast
    from mcap.writer import Writer

    from sim_sources.storage import JpegLogVideo, load_recording

    d = Path(path)
    rec = load_recording(d)
    ns = rmw.check_namespace(namespace)
    chunk = max(1, int(round(emg_chunk_s * rec.emg_fs)))
    emg_t, gaze_t = np.asarray(rec.emg_t, np.float64), np.asarray(rec.gaze_t, np.float64)
    for what, t in (("EMG time", emg_t), ("gaze time", gaze_t)):
        if len(t):
            _non_negative(float(np.min(t)), what)
    video = rec.video if frames else None
    frame_times = np.asarray(video.frame_times if video is not None else [], np.float64)
    if len(frame_times):
        _non_negative(float(np.min(frame_times)), "frame time")
    counts: dict[str, int] = {}
    events, event_axis = _events(d, rec.meta, counts)

    def emg() -> Iterator[tuple[int, str, dict]]:
        for a, b in log_messages.emg_runs(emg_t, rec.emg_fs, chunk):
            yield log_messages.to_ns(emg_t[a]), "emg", log_messages.emg_message(np.asarray(rec.emg[a:b]))

    def gaze() -> Iterator[tuple[int, str, dict]]:
        xy = np.asarray(rec.gaze_xy, np.float64)
        for i, t in enumerate(gaze_t):
            t_ns = log_messages.to_ns(t)
            yield t_ns, "gaze", log_messages.gaze_message(t_ns, xy[i, 0], xy[i, 1])

    def frames() -> Iterator[tuple[int, str, dict]]:
        if video is None:
            return
        # imported here, not at the top: keeps start-up fast
        import cv2

        for i, t in enumerate(frame_times):
            if isinstance(video, JpegLogVideo):
                jpeg = video.jpeg(i)
            else:
                ok, buf = cv2.imencode(".jpg", cv2.cvtColor(video.frame(i), cv2.COLOR_RGB2BGR),
                                       [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
                if not ok:
                    raise RecordingError(f"{d}: cannot encode frame {i} as JPEG")
                jpeg = buf.tobytes()
            t_ns = log_messages.to_ns(t)
            yield t_ns, "scene/image/compressed", log_messages.image_message(t_ns, jpeg)

    total = len(gaze_t) + len(frame_times) + len(events) + -(-len(emg_t) // chunk)
    out_path = Path(out)
    tmp = out_path.with_name(out_path.name + ".part")
    try:
        with open(tmp, "wb") as f:
            writer = Writer(f)
            writer.start(profile="ros2", library="gazegrasp")
            channels = {}
            for topic, type_name in TOPICS.items():
                schema = writer.register_schema(type_name, "ros2msg", types.msg_schema(type_name).encode())
                channels[topic] = writer.register_channel(rmw.fully_qualified(ns, topic), "cdr", schema)
            sequence = dict.fromkeys(TOPICS, 0)
            stream = heapq.merge(emg(), gaze(), frames(), iter(events), key=lambda item: item[0])
            bar = None
            if progress:
                # imported here, not at the top: keeps start-up fast
                from tqdm import tqdm

                bar = tqdm(total=total, unit="msg", desc="mcap", leave=False)
            for t_ns, topic, value in stream:
                sequence[topic] += 1
                writer.add_message(channels[topic], t_ns, cdr.encode(TOPICS[topic], value), t_ns, sequence[topic])
                if bar is not None:
                    bar.update()
            if bar is not None:
                bar.close()
            counts.update({f"messages.{t}": n for t, n in sequence.items()})
            counts.update({"emg_samples": int(len(emg_t)), "gaze_samples": int(len(gaze_t)),
                           "frames": int(len(frame_times))})
            writer.add_metadata("gazegrasp", {
                "subject": rec.subject, "emg_fs": repr(float(rec.emg_fs)), "emg_channels": str(rec.n_channels),
                "emg_chunk_samples": str(chunk), "time_axis": "emg device clock (s -> ns)",
                "events_time_axis": {"emg": "receive time mapped to the emg axis",
                                     "recorder": "receive time, recorder clock (no armband clock bursts)",
                                     "none": "no events.log"}[event_axis],
                **{k: str(v) for k, v in counts.items()}})
            writer.finish()
        os.replace(tmp, out_path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return {"out": str(out_path), "subject": rec.subject, "events_time_axis": event_axis, **counts}
