"""Replay several stretches of a recording back to back, as one continuous device session.

The held-out repetition of a subject is not one stretch of the recording: it is the 4th repetition of every
task (with the rest before it). The demo replays exactly those stretches, one after the other, through the
ordinary armband and glasses peers: ``gazegrasp armband --driver sim_sources.replay_plan:armband`` (and
``glasses ... sim_sources.replay_plan:glasses``) with the plan file named by ``$GAZEGRASP_REPLAY_PLAN``
(JSON: ``{"recording": PATH, "subject": ID | null, "segments": [[r0, r1], ...]}``, recording seconds) and,
optionally, the shared start instant in ``$GAZEGRASP_REPLAY_START`` (monotonic seconds).

The device clock runs continuously across the joins: segment i (recording times [r0_i, r1_i)) is stamped
``d = r - r0_i + c_i`` with ``c_i`` the summed length of the segments before it plus ``r0_0``. Joins fall
in rest periods (a stretch starts after the previous movement ended), so the EMG is quiet on both sides;
gaze jumps there like a saccade. :class:`ReplayPlan` maps device times back to recording times, so the
demo can score every command against the truth.

The replay flags of the peers (``--speed``, ``--clock-offset``, ``--drift-ppm``, ``--jitter``, ``--drop``,
``--seed``) apply to every segment; ``--duration`` caps the total replayed time.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from sim_sources.replay import ReplayArmband, ReplayGlasses, ReplayParams

PLAN_ENV = "GAZEGRASP_REPLAY_PLAN"
START_ENV = "GAZEGRASP_REPLAY_START"


@dataclass(frozen=True)
class ReplayPlan:
    recording: str
    subject: str | None
    segments: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        if not self.segments:
            raise ValueError("replay plan has no segments")
        prev = -np.inf
        for r0, r1 in self.segments:
            if not (r1 > r0 >= prev):
                raise ValueError(f"replay plan segments must be increasing and non-overlapping, got {self.segments}")
            prev = r1

    @property
    def starts(self) -> np.ndarray:
        """Device time at which each segment starts (c_i)."""
        lengths = np.array([r1 - r0 for r0, r1 in self.segments])
        return self.segments[0][0] + np.concatenate([[0.0], np.cumsum(lengths)[:-1]])

    @property
    def duration_s(self) -> float:
        return float(sum(r1 - r0 for r0, r1 in self.segments))

    def capped(self, duration_s: float | None) -> ReplayPlan:
        """The plan cut after ``duration_s`` seconds in total."""
        if duration_s is None or duration_s >= self.duration_s:
            return self
        out, left = [], float(duration_s)
        for r0, r1 in self.segments:
            if left <= 0:
                break
            out.append((r0, min(r1, r0 + left)))
            left -= r1 - r0
        return replace(self, segments=tuple(out))

    def to_recording_time(self, d: np.ndarray | float) -> np.ndarray:
        """Recording time of device time(s) ``d`` (NaN outside the plan); no clock offset/drift applied."""
        d = np.atleast_1d(np.asarray(d, np.float64))
        c = self.starts
        i = np.clip(np.searchsorted(c, d, side="right") - 1, 0, len(c) - 1)
        r0 = np.array([s[0] for s in self.segments])[i]
        r1 = np.array([s[1] for s in self.segments])[i]
        r = d - c[i] + r0
        return np.where((r >= r0) & (r < r1 + 1e-9), r, np.nan)

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        path.write_text(json.dumps({"recording": str(self.recording), "subject": self.subject,
                                    "segments": [list(s) for s in self.segments]}))
        return path

    @staticmethod
    def load(path: str | os.PathLike) -> ReplayPlan:
        d = json.loads(Path(path).read_text())
        return ReplayPlan(str(d["recording"]), d.get("subject"), tuple((float(a), float(b)) for a, b in d["segments"]))


def repetition_segments(repetition: np.ndarray, emg_t: np.ndarray, which: int) -> tuple[tuple[float, float], ...]:
    """Stretches (t0, t1) of repetition ``which``: each movement with the rest before it (rest after the last
    movement belongs to it), the grouping :func:`edge.datasets.assign_repetitions` uses."""
    # imported here, not at the top: keeps start-up fast
    from edge.datasets import assign_repetitions

    assigned, segment = assign_repetitions(repetition)
    out = []
    for s in np.unique(segment[assigned == which]):
        idx = np.flatnonzero(segment == s)
        out.append((float(emg_t[idx[0]]), float(emg_t[idx[-1]])))
    return tuple(out)


class _Chain:
    """Segment replays started back to back; the driver interface of :mod:`sim_sources.replay`."""

    def __init__(self, parts: Sequence, speed: float, starts: np.ndarray) -> None:
        self.parts, self.speed, self.starts = list(parts), speed, starts
        self.i = 0
        self._prefetch(0)
        self._prefetch(1)

    def _prefetch(self, i: int) -> None:
        """Let segment ``i`` (a glasses replay) prepare its first frame in the background, one segment ahead:
        not all at once, which would build every layout's canvas together at start-up."""
        if i < len(self.parts) and hasattr(self.parts[i], "prefetch_first_frame"):
            self.parts[i].prefetch_first_frame()

    def start(self, w_start: float | None = None) -> None:
        """Start all segments; ``$GAZEGRASP_REPLAY_START`` (a CLOCK_MONOTONIC time, shared by the processes of
        one host) makes the armband and glasses start from the same instant."""
        env = os.environ.get(START_ENV)
        w0 = float(env) if env and w_start is None else (time.monotonic() if w_start is None else w_start)
        for part, c in zip(self.parts, self.starts, strict=True):
            part.start(w0 + (c - self.starts[0]) / self.speed)

    def clock(self) -> float:
        return self.parts[min(self.i, len(self.parts) - 1)].clock()

    @property
    def done(self) -> bool:
        return self.i >= len(self.parts)

    @property
    def last_release_wall(self) -> float | None:
        return self.parts[min(self.i, len(self.parts) - 1)].last_release_wall

    def read(self, timeout_s: float):
        while self.i < len(self.parts):
            item = self.parts[self.i].read(timeout_s)
            if item is not None:
                return item
            if not self.parts[self.i].done:
                return None
            self.i += 1
            self._prefetch(self.i + 1)
        return None

    def close(self) -> None:
        for p in self.parts:
            p.close()
        self.i = len(self.parts)


def _plan_and_params(replay: ReplayParams):
    """The plan's recording and one ReplayParams per segment, from the peer's replay flags (``duration_s`` caps
    the plan; the segment's own start, length and clock offset replace ``start_s``/``duration_s``)."""
    # imported here, not at the top: keeps start-up fast
    from sim_sources import load_recording

    path = os.environ.get(PLAN_ENV)
    if not path:
        raise SystemExit(f"sim_sources.replay_plan needs ${PLAN_ENV} (a replay plan JSON file)")
    plan = ReplayPlan.load(path).capped(replay.duration_s)
    rec = load_recording(plan.recording, subject=plan.subject)
    params = [replace(replay, start_s=r0, duration_s=r1 - r0, clock_offset_s=c - r0 + replay.clock_offset_s,
                      seed=replay.seed + i)
              for i, ((r0, r1), c) in enumerate(zip(plan.segments, plan.starts, strict=True))]
    return rec, plan, params


def armband(replay: ReplayParams) -> _Chain:
    """``--driver sim_sources.replay_plan:armband`` (``replay``: the peer's replay flags)."""
    rec, plan, params = _plan_and_params(replay)
    chain = _Chain([ReplayArmband(rec, p) for p in params], replay.speed, plan.starts)
    chain.fs, chain.n_channels = float(rec.emg_fs), rec.n_channels
    return chain


def glasses(replay: ReplayParams) -> _Chain:
    """``--driver sim_sources.replay_plan:glasses`` (``replay``: the peer's replay flags, frames included)."""
    rec, plan, params = _plan_and_params(replay)
    parts = [ReplayGlasses(rec, p) for p in params]
    chain = _Chain(parts, replay.speed, plan.starts)
    chain.frame_size = parts[0].frame_size
    chain.video = parts[0].video
    return chain
