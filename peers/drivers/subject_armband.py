"""``gazegrasp armband --driver subject``: EMG of a closed-loop synthetic subject following the protocol cues.

See :mod:`sim_sources.closed_loop` (physiology, how cues are followed) and :mod:`peers.drivers._subject`
(options, cue subscription). EMG in 10 ms chunks on the device clock, released when their last sample is due.
"""

from __future__ import annotations

import time

from edge import wire
from peers.drivers._subject import OPTIONS, make_subject

KIND = "armband"
NAME = "subject"
SUMMARY = "closed-loop synthetic subject following the protocol cues (calibration without hardware)"
EXTRA = None
OPTIONS = dict(OPTIONS)


class SubjectArmband:
    def __init__(self, options: dict, chunk_s: float = 0.01) -> None:
        self.subject, self.follower = make_subject(options, emg=True)
        self.fs, self.n_channels = float(options["emg_fs"]), int(options["channels"])
        self.chunk = max(1, int(round(chunk_s * self.fs)))
        self.seq = 0
        self.next_t = self.follower.device_time()
        self.last_release_wall: float | None = None
        self._closed = False

    def clock(self) -> float:
        return self.follower.device_time()

    @property
    def done(self) -> bool:
        return self._closed

    def read(self, timeout_s: float) -> wire.EmgChunk | None:
        due = self.next_t + (self.chunk - 1) / self.fs  # the chunk's last sample has been captured
        wait = due - self.clock()
        if wait > timeout_s:
            time.sleep(timeout_s)
            return None
        if wait > 0:
            time.sleep(wait)
        chunk = wire.EmgChunk(self.seq, self.next_t, self.fs, self.subject.emg(self.next_t, self.chunk))
        self.last_release_wall = due - self.follower.clock_offset
        self.seq += 1
        self.next_t += self.chunk / self.fs
        return chunk

    def counters(self) -> dict[str, int]:
        return self.follower.counters()

    def close(self) -> None:
        self._closed = True
        self.follower.close()


def create(**options) -> SubjectArmband:
    return SubjectArmband(options)
