"""Labels of a recorded session from the protocol cues it received (pure: cue records in, labels out).

Input: the cues as the recorder received them, ``(t_rx, cue)`` with ``t_rx`` the recorder's local receive
time (s) and ``cue.t`` the phase start on the protocol peer's clock, and a function mapping local times to the
EMG time axis of the recording. Output: per EMG sample labels (MeganePro style: grasp id and repetition during
a grasp phase, 0 at rest), the movements table and the **excluded spans**: time ranges whose labels cannot be
trusted, marked with a reason, labelled rest and left out of training (counted).

Clock: cue times are mapped to local time with one offset per *clock segment* of a run,
``offset = min(t_rx - t)`` over the segment's cues (the smallest observed delay: error <= the minimum one-way
latency, sub-millisecond on a LAN). A new segment starts when ``t_rx - t`` changes lastingly by more than
``step_tol_s`` (0.2 s; smaller steps are not told apart from delivery delays on a busy machine and shift labels
by less than that, which relabeling absorbs): the protocol's clock stepped. Both ends of every phase keep exact
times that way; the phase during which the step happened is still excluded (``clock_step``): its countdown
jumped on the subject's screen.

Excluded spans (reasons):
- ``missing_cues``: a sequence gap (cues published while the recorder was down or lost): from the last cue
  before the gap to the first after it;
- ``missed_start``: the recorder started mid-protocol (first cue of a run with seq > 0): from the first EMG
  sample to that cue;
- ``interrupted``: a grasp cut short by pause, skip, abort or a protocol restart;
- ``paused``: from a pause cue to the resume (or whatever came next);
- ``clock_step``: the phase in which the protocol's clock stepped, or one whose end maps before its start;
- ``protocol_restart``: the last phase of a run followed by another run (the protocol restarted) before it
  ended;
- ``unterminated``: the last phase of the last run when no end/abort cue was received (recording stopped
  first), from its start to the end of the EMG;
- ``outside``: EMG before the protocol's first cue or after its end (not counted as affected).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from edge.recording import Labels, Movement
from edge.taxonomy import OBJECTS, protocol_tasks
from edge.wire import ProtocolCue

REASONS = ("missing_cues", "missed_start", "interrupted", "paused", "clock_step", "protocol_restart",
           "unterminated", "outside")


@dataclass(frozen=True)
class CueLabelParams:
    step_tol_s: float = 0.2  # a lasting jump of (receive - protocol) time larger than this is a clock step


@dataclass
class CueLabels:
    labels: Labels
    movements: tuple[Movement, ...]
    spans: list[tuple[float, float, str]]  # excluded (start s, end s, reason) on the EMG axis
    counts: dict[str, int] = field(default_factory=dict)  # reason -> number of spans
    runs: list[str] = field(default_factory=list)
    clock_steps: int = 0

    def summary(self) -> dict:
        affected = [s for s in self.spans if s[2] != "outside"]
        return {"runs": list(self.runs), "movements": len(self.movements), "clock_steps": self.clock_steps,
                "excluded_spans": dict(self.counts), "excluded_s": float(sum(b - a for a, b, _ in affected))}


def _runs(records: Sequence[tuple[float, ProtocolCue]]) -> list[list[tuple[float, ProtocolCue]]]:
    """Records grouped by run (in order of first arrival), each sorted by seq, duplicates dropped."""
    order: list[str] = []
    by_run: dict[str, dict[int, tuple[float, ProtocolCue]]] = {}
    for t_rx, cue in records:
        if cue.run_id not in by_run:
            order.append(cue.run_id)
            by_run[cue.run_id] = {}
        by_run[cue.run_id].setdefault(cue.seq, (float(t_rx), cue))
    return [sorted(by_run[r].values(), key=lambda rc: rc[1].seq) for r in order]


def _local_times(run: list[tuple[float, ProtocolCue]], tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Local time of each cue and whether a clock step precedes it (see the module docstring).

    ``d = t_rx - t`` is the clock offset plus the delivery delay (>= 0). A drop of ``d`` below the segment's
    minimum by more than ``tol`` cannot be a delay: a step. A rise by more than ``tol`` is a step only if the
    next cue confirms it (a single late delivery on a busy machine is not one)."""
    d = np.array([t_rx - c.t for t_rx, c in run])
    step = np.zeros(len(run), bool)
    base = d[0] if len(d) else 0.0
    for i in range(1, len(d)):
        if d[i] < base - tol:
            step[i], base = True, d[i]
        elif d[i] > base + tol:
            if i + 1 < len(d) and d[i + 1] > base + tol:
                step[i], base = True, min(d[i], d[i + 1])
        else:
            base = min(base, d[i])
    seg = np.cumsum(step)
    offsets = np.array([d[seg == s].min() for s in range(int(seg[-1]) + 1)]) if len(run) else np.zeros(0)
    return np.array([c.t for _, c in run]) + offsets[seg], step


def labels_from_cues(records: Sequence[tuple[float, ProtocolCue]], emg_t: np.ndarray,
                     to_emg: Callable[[np.ndarray], np.ndarray] | None = None,
                     params: CueLabelParams = CueLabelParams()) -> CueLabels:
    """Labels for EMG samples at times ``emg_t`` (T,) s from received cue ``records``.

    ``to_emg`` maps local times (array) to the EMG time axis (default: identity, i.e. the recorder wrote local
    times). Phases are [start, next cue) on the EMG axis; see the module docstring for the excluded spans.
    """
    emg_t = np.asarray(emg_t, np.float64)
    to_emg = to_emg or (lambda x: np.asarray(x, np.float64))
    n = len(emg_t)
    grasp = np.zeros(n, np.int16)
    rep = np.zeros(n, np.int16)
    obj = np.zeros(n, np.int16)
    position = np.zeros(n, np.int8)
    dynamic = np.zeros(n, np.int8)
    tasks = protocol_tasks()
    spans: list[tuple[float, float, str]] = []
    movements: list[Movement] = []
    runs = _runs(records)
    t_end = float(emg_t[-1]) + 1e-9 if n else 0.0
    t_begin = float(emg_t[0]) if n else 0.0
    steps_total = 0

    def put(a: float, b: float, cue: ProtocolCue) -> None:
        i, j = np.searchsorted(emg_t, a), np.searchsorted(emg_t, b)
        if 0 <= cue.task < len(tasks):
            position[i:j], dynamic[i:j] = tasks[cue.task].position, tasks[cue.task].dynamic
        if cue.phase == "grasp":
            grasp[i:j], rep[i:j] = cue.grasp, cue.repetition
            obj[i:j] = OBJECTS.index(cue.object) if cue.object in OBJECTS else 0
            movements.append(Movement(len(movements), int(cue.grasp), int(obj[i]) if j > i else 0,
                                      int(cue.repetition), int(position[i]) if j > i else 0,
                                      int(dynamic[i]) if j > i else 0, float(a), float(b)))

    first_t: float | None = None
    last_end: float | None = None
    for r, run in enumerate(runs):
        local, step = _local_times(run, params.step_tol_s)
        steps_total += int(step.sum())
        te = to_emg(local)
        cues = [c for _, c in run]
        if first_t is None:
            first_t = float(te[0])
            if cues[0].seq > 0:
                spans.append((t_begin, first_t, "missed_start"))
        for k, cue in enumerate(cues):
            a = float(te[k])
            if cue.phase == "end":
                last_end = a
                break
            last = k + 1 == len(cues)
            if last:
                nxt_run = r + 1 < len(runs)
                b = float(to_emg(_local_times(runs[r + 1], params.step_tol_s)[0][:1])[0]) if nxt_run else t_end
                spans.append((a, max(a, b), "protocol_restart" if nxt_run else "unterminated"))
                continue
            b = float(te[k + 1])
            nxt = cues[k + 1]
            reason = None
            if nxt.seq != cue.seq + 1:
                reason = "missing_cues"
            elif b < a or step[k + 1]:
                reason = "clock_step"
            elif cue.event == "pause":
                reason = "paused"
            elif cue.phase == "grasp" and nxt.event in ("pause", "skip", "abort"):
                reason = "interrupted"
            if reason is not None:
                spans.append((a, max(a, b), reason))
            else:
                put(a, b, cue)
    if first_t is None:
        spans.append((t_begin, t_end, "outside"))
    else:
        if first_t > t_begin and not any(s[2] == "missed_start" and s[0] == t_begin for s in spans):
            spans.append((t_begin, first_t, "outside"))
        if last_end is not None and last_end < t_end:
            spans.append((last_end, t_end, "outside"))
    # excluded spans are rest in the labels (never a grasp id from an uncertain phase)
    for a, b, _ in spans:
        i, j = np.searchsorted(emg_t, a), np.searchsorted(emg_t, b)
        grasp[i:j], rep[i:j], obj[i:j] = 0, 0, 0
    movements = [m for m in movements if not any(a < m.stimulus_end and m.stimulus_start < b for a, b, _ in spans
                                                 if b > a)]
    counts: dict[str, int] = {}
    for _, _, why in spans:
        counts[why] = counts.get(why, 0) + 1
    return CueLabels(Labels(grasp, rep, obj, position, dynamic), tuple(movements), sorted(spans), counts,
                     [run[0][1].run_id for run in runs], steps_total)


def excluded_mask(t: np.ndarray, spans: Sequence[Sequence], window_s: float = 0.0) -> np.ndarray:
    """True for sample times ``t`` (s, window ends) whose window ``[t - window_s, t]`` overlaps a span."""
    t = np.asarray(t, np.float64)
    out = np.zeros(len(t), bool)
    for a, b, *_ in spans:
        if b > a:
            out |= (t >= a) & (t - window_s < b)
    return out
