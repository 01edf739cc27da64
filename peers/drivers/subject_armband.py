"""``gazegrasp armband --driver subject``: EMG of a closed-loop synthetic subject following the protocol cues.

See :mod:`sim_sources.closed_loop` (physiology, how cues are followed) and :mod:`peers.drivers._subject`
(options, cue subscription). EMG in 10 ms chunks on the device clock, released when their last sample is due.
"""

from __future__ import annotations

from edge import wire
from peers.drivers._subject import OPTIONS, FollowerDriver, make_subject

KIND = "armband"
NAME = "subject"
SUMMARY = "closed-loop synthetic subject following the protocol cues (calibration without hardware)"
EXTRA = None
OPTIONS = dict(OPTIONS)


class SubjectArmband(FollowerDriver):
    def __init__(self, options: dict, chunk_s: float = 0.01) -> None:
        super().__init__()
        self.subject, self.follower = make_subject(options, emg=True)
        self.fs, self.n_channels = float(options["emg_fs"]), int(options["channels"])
        self.chunk = max(1, int(round(chunk_s * self.fs)))
        self.seq = 0
        self.next_t = self.follower.device_time()

    def read(self, timeout_s: float) -> wire.EmgChunk | None:
        due = self.next_t + (self.chunk - 1) / self.fs  # the chunk's last sample has been captured
        if not self._wait_until(due, timeout_s):
            return None
        chunk = wire.EmgChunk(self.seq, self.next_t, self.fs, self.subject.emg(self.next_t, self.chunk))
        self.seq += 1
        self.next_t += self.chunk / self.fs
        return chunk


def create(**options) -> SubjectArmband:
    return SubjectArmband(options)
