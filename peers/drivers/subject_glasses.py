"""``gazegrasp glasses --driver subject``: gaze and scene of a closed-loop synthetic subject following the cues.

See :mod:`sim_sources.closed_loop` and :mod:`peers.drivers._subject`. Gaze at 100 Hz (one sample per message),
scene frames at 25 Hz rendered on demand (the glasses peer streams or serves them), on the device clock.
"""

from __future__ import annotations

import numpy as np

from edge import wire
from peers.drivers import Option
from peers.drivers._gaze import parse_size
from peers.drivers._subject import OPTIONS, FollowerDriver, make_subject
from sim_sources.replay import Frame, encode_jpeg

KIND = "glasses"
NAME = "subject"
SUMMARY = "closed-loop synthetic subject following the protocol cues (calibration without hardware)"
EXTRA = None


def _size(text: str) -> tuple[int, int] | None:
    return parse_size(text) if text else None


OPTIONS = {**OPTIONS, "frame_size": Option("", "frame size WxH on the wire (default: native 1920x1080)", _size)}
GAZE_FS, FRAME_FS = 100.0, 25.0


class SubjectGlasses(FollowerDriver):
    def __init__(self, options: dict) -> None:
        super().__init__()
        self.subject, self.follower = make_subject(options, emg=False)
        self.size = options["frame_size"]
        self.frame_size = self.size or (1920, 1080)
        t = self.follower.device_time()
        self.next_gaze, self.next_frame = t, t
        self.gaze_seq = self.frame_seq = 0

    def read(self, timeout_s: float):
        if not self._wait_until(min(self.next_gaze, self.next_frame), timeout_s):
            return None
        if self.next_gaze <= self.next_frame:
            t = np.array([self.next_gaze])
            xy, valid = self.subject.gaze(t)
            msg = wire.GazeSamples(self.gaze_seq, t, xy, valid)
            self.gaze_seq += 1
            self.next_gaze += 1.0 / GAZE_FS
            return msg
        t = self.next_frame
        video, index = self.subject.frame_source(t)
        size = self.size

        def render() -> bytes:
            return encode_jpeg(video.frame(index, size))

        frame = Frame(self.frame_seq, t, self.frame_size[0], self.frame_size[1], render)
        self.frame_seq += 1
        self.next_frame += 1.0 / FRAME_FS
        return frame


def create(**options) -> SubjectGlasses:
    return SubjectGlasses(options)
