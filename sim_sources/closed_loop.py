"""A closed-loop synthetic subject: follows protocol cues live, with the generator's physiology.

Nothing is pre-recorded: each cue makes the subject generate, with :func:`sim_sources.synthetic.generate_subject`
(EMG) or :func:`~sim_sources.synthetic.plan_session` (gaze, scene), a short *segment* of one movement that starts
at the cue (segment time 0 = the cue's local time) and ends in a long rest. The generator supplies the
physiology: reaction delay from the grasp cue to the EMG onset, reach, hold, release after the rest cue, motion
artefacts, and the eye leading the hand (target fixated 0.5-1.8 s before the EMG onset). The subject's anatomy
(electrodes, muscles, grasp patterns) is fixed for the whole session (``subject_seed``), the rest varies per
segment (seed from the session seed, the run id and the cue's seq), so repetitions differ like real ones.

How cues are followed (a rest cue announces the next movement, see :mod:`edge.protocol`):
- a rest cue announcing task T (events cue/skip/resume): a segment whose lead-in is the rest cue's duration and
  whose grasp phase has the length of the last grasp cue seen (``grasp_s`` until one was seen): the subject
  expects the grasp cue at the end of the rest and looks at the object before it (eye leads hand);
- a grasp cue: if it comes when and as expected (same task and repetition, within ``tolerance_s`` of the
  expected time, same duration), the segment goes on; otherwise (after a pause, a skip, other durations) a new
  segment starts at the grasp cue, with no lead-in (the subject reacts to the cue itself);
- pause, end, abort, or a rest cue announcing nothing: a rest segment (a movement planned far beyond its use).

Samples: uniform grids on the device clock (EMG at ``emg_fs``, gaze at 100 Hz, frames at 25 Hz); the sample at
device time d comes from the latest segment whose start is <= d, at segment time d - start (the first samples of
a segment that were already released from the previous one are skipped: the switch is causal). A segment that
runs out loops over its last ``loop_s`` seconds (rest). The table layout (and head motion, lighting) of a segment
comes from the session seed and the task, so the table stays the same through a task's repetitions and is
rearranged between tasks, as in the real protocol.

Thread safety: :meth:`ClosedLoopSubject.on_cue` (cue thread) and the sample methods (driver thread) share a lock;
generation runs outside it.
"""

from __future__ import annotations

import threading
import zlib
from dataclasses import dataclass

import numpy as np

from edge.recording import frame_index_at
from edge.wire import ProtocolCue
from sim_sources.synthetic import generate_subject, plan_session
from sim_sources.synthetic_plan import Protocol


@dataclass
class Segment:
    start: float  # device time of segment time 0, s
    duration: float  # s
    emg: np.ndarray | None  # (T, C) float32 V at emg_fs, from segment time 0
    gaze_t: np.ndarray  # (G,) segment times
    gaze_xy: np.ndarray
    gaze_valid: np.ndarray
    video: object  # SyntheticScene
    expect: tuple[int, int, float, float] | None = None  # (task, repetition, grasp cue time, grasp s)
    label: str = ""


class ClosedLoopSubject:
    """Generates segments from cues and serves samples by device time (see the module docstring)."""

    def __init__(self, subject: str = "S001", seed: int = 0, emg_fs: float = 2000.0, n_channels: int = 12,
                 emg: bool = True, grasp_s: float = 4.5, tail_s: float = 12.0, loop_s: float = 4.0,
                 tolerance_s: float = 0.1, rest_s: float = 15.0) -> None:
        self.subject, self.seed, self.emg_fs, self.n_channels = subject, int(seed), float(emg_fs), int(n_channels)
        self.want_emg, self.grasp_s, self.tail_s, self.loop_s = emg, float(grasp_s), tail_s, loop_s
        self.tolerance_s, self.rest_s = tolerance_s, rest_s
        self.lock = threading.Lock()
        self.segments: list[Segment] = []
        self.counts = {"cues": 0, "segments": 0, "kept": 0}

    # ------------------------------------------------------------------ generation
    def _seed(self, *parts) -> int:
        return zlib.crc32("/".join(str(p) for p in (self.seed, *parts)).encode())

    def _make(self, start: float, task: int, lead_in: float, grasp: float, seed: int,
              expect=None, label: str = "") -> Segment:
        proto = Protocol(grasp_s=(grasp, grasp), rest_s=(self.tail_s, self.tail_s), block_pause_s=(0.0, 0.0),
                         lead_in_s=lead_in)
        scene_seed = self._seed("table", task)
        if self.want_emg:
            rec = generate_subject(self.subject, seed=seed, emg_fs=self.emg_fs, tasks=[task], repetitions=1,
                                   protocol=proto, n_channels=self.n_channels, subject_seed=self.seed,
                                   scene_seed=scene_seed)
            return Segment(start, rec.duration_s, np.asarray(rec.emg, np.float32), rec.gaze_t, rec.gaze_xy,
                           rec.gaze_valid, rec.video, expect, label)
        plan = plan_session(self.subject, seed=seed, emg_fs=self.emg_fs, tasks=[task], repetitions=1, protocol=proto,
                            scene_seed=scene_seed)
        return Segment(start, plan.duration_s, None, plan.gaze_t, plan.gaze_xy, plan.gaze_valid, plan.scene,
                       expect, label)

    def rest(self, start: float, seed_parts=("rest",), task: int = 0) -> None:
        """Rest from ``start`` (device time) at the table of ``task``: a movement planned after ``rest_s`` is never
        reached (the segment loops before it)."""
        seg = self._make(start, max(task, 0), self.rest_s + self.loop_s + 5.0, self.grasp_s,
                         self._seed(*seed_parts), label="rest")
        seg.duration = self.rest_s + self.loop_s  # use only the rest before the planned movement
        self._add(seg)

    def _add(self, seg: Segment) -> None:
        with self.lock:
            self.segments = [s for s in self.segments if s.start < seg.start]
            self.segments.append(seg)
            if len(self.segments) > 8:  # older ones can no longer be needed (samples are released in order)
                self.segments = self.segments[-8:]
            self.counts["segments"] += 1

    def on_cue(self, cue: ProtocolCue, t: float) -> None:
        """A cue whose phase started at device time ``t``."""
        self.counts["cues"] += 1
        key = (cue.run_id, cue.seq)
        with self.lock:
            current = self.segments[-1] if self.segments else None
        if cue.phase == "grasp":
            exp = current.expect if current is not None else None
            grasp = float(cue.duration) if cue.duration > 0 else self.grasp_s
            self.grasp_s = grasp
            if exp is not None and exp[:2] == (cue.task, cue.repetition) and abs(exp[2] - t) <= self.tolerance_s \
                    and abs(exp[3] - grasp) <= self.tolerance_s:
                self.counts["kept"] += 1
                return
            self._add(self._make(t, cue.task, 0.0, grasp, self._seed(*key), None, f"grasp {cue.task}"))
            return
        if cue.phase == "rest" and cue.event != "pause" and cue.task >= 0 and cue.duration > 0:
            expect = (cue.task, cue.repetition, t + cue.duration, self.grasp_s)
            self._add(self._make(t, cue.task, float(cue.duration), self.grasp_s, self._seed(*key), expect,
                                 f"rest->task {cue.task}"))
            return
        self.rest(t, key, cue.task)

    # ------------------------------------------------------------------ samples
    def _locate(self, d: np.ndarray) -> list[tuple[Segment, np.ndarray, np.ndarray]]:
        """(segment, mask of d it serves, segment times looped into its length) for device times ``d``."""
        with self.lock:
            segs = list(self.segments)
        out = []
        starts = np.array([s.start for s in segs])
        which = np.searchsorted(starts, d, side="right") - 1
        for k, seg in enumerate(segs):
            mask = which == k
            if k == 0:
                mask |= which < 0  # before the first segment: its beginning
            if not mask.any():
                continue
            s = np.maximum(d[mask] - seg.start, 0.0)
            over = s >= seg.duration
            if over.any():
                loop = min(self.loop_s, seg.duration)
                s[over] = seg.duration - loop + np.mod(s[over] - seg.duration, loop)
            out.append((seg, mask, s))
        return out

    def emg(self, d0: float, n: int) -> np.ndarray:
        """(n, C) float32 volts for the samples at device times ``d0 + i / emg_fs``."""
        d = d0 + np.arange(n) / self.emg_fs
        out = np.zeros((n, self.n_channels), np.float32)
        for seg, mask, s in self._locate(d):
            idx = np.clip((s * self.emg_fs).astype(np.int64), 0, len(seg.emg) - 1)
            out[mask] = seg.emg[idx]
        return out

    def gaze(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(xy (m, 2) float32 normalized, valid (m,) bool) at device times ``d``."""
        d = np.asarray(d, np.float64)
        xy = np.full((len(d), 2), np.nan, np.float32)
        valid = np.zeros(len(d), bool)
        for seg, mask, s in self._locate(d):
            if not len(seg.gaze_t):
                continue
            idx = np.clip(np.searchsorted(seg.gaze_t, s), 0, len(seg.gaze_t) - 1)
            xy[mask], valid[mask] = seg.gaze_xy[idx], seg.gaze_valid[idx]
        return xy, valid

    def frame_source(self, d: float):
        """(video, frame index) of the scene at device time ``d``."""
        (seg, _, s), = self._locate(np.array([d]))
        return seg.video, frame_index_at(np.asarray(seg.video.frame_times), float(s[0]))
