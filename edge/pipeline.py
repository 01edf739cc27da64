"""The online fusion pipeline as one pure object: device samples in, grasp decisions and fixation events out.

Push EMG chunks, gaze samples and scene frames with their DEVICE timestamps and the compute unit's current time
``now`` (seconds, the shell's monotonic clock); call :meth:`FusionPipeline.poll` periodically (every few ms).
Every call returns a :class:`PipelineEvents` (commands, fixations, visual features, alerts).
Event vocabulary: this layer's events (:class:`GraspDecision`, :class:`DetectedFixation`, :class:`FeatureEvent`,
:class:`Alert`) carry what the pipeline knows (raw and voted grasp, status, arrival times, the fixation's frame);
the wire's messages (:class:`edge.wire.GraspCommand`, :class:`edge.wire.FixationEvent`) are made from them by
one conversion, :mod:`edge.event_messages`. Cue names are :mod:`edge.cue_names`. The object never
reads a clock, opens a socket or starts a thread itself: the shell injects times, the per-stream clock maps
(device → compute-unit seconds, e.g. :meth:`edge.clock_sync.ClockSync` estimates) and the stage objects.

Stages (injected, so tests can use small real objects):
- ``front_end``: :class:`edge.frontend.FrontEnd`-like (``push_gaze(t, xy, valid)``, ``push_emg(t_first, x)``):
  filtering, onsets, gaze volatility, fixations, mDWT every 10 ms on time-aligned data;
- ``worker``: a vision worker (:mod:`edge.vision_jobs`): fixation frame + gaze → CNN feature, off the tick path;
- ``predictor``: :class:`edge.online_predictor.OnlinePredictor`-like (``set_visual(f | None)``,
  ``predict(emg_feature) -> (class_id, scores)``; if it has ``predict_many``, a chunk of several ticks is
  predicted in one call in live mode);
- a :class:`edge.majority_vote.MajorityVote` over the last k predictions.

Alignment and scheduling (choices where the paper, an offline study, says nothing):
- Watermark: an EMG chunk is handed to the front end only once every live stream has passed its last sample
  (gaze is pushed before the EMG it belongs to, as the front end requires); chunks are never split (ticks
  end on chunk boundaries, and one front-end call per chunk halves its CPU). A gaze stream counts as complete
  up to its last sample time + ``gaze_lookahead_s`` (a 100 Hz stream cannot produce a sample sooner), which
  keeps commands from waiting a whole gaze period. Scene frames are not part of the watermark: a fixation uses
  the latest frame at or before its time that has arrived (the worker may fetch it instead).
- Commands first (live): a released chunk is filtered and its mDWT vectors predicted and emitted at once; its
  onset/fixation tracking (and the gaze push it needs) runs at the start of the next call, which the shell
  makes right after publishing (``tracking_pending``), so the tick-to-command path is filter + mDWT + KRLS +
  vote only. Data-clock replays keep the strict order (``PipelineParams.commands_first``).
- Bounded wait: an EMG sample never waits for other streams (or for a missing earlier EMG chunk) longer than
  ``max_wait_s`` after it arrived; after that it is processed and late samples of the others are rejected.
- Stale streams: a stream with no accepted sample for ``stale_after_s`` is declared stale (an :class:`Alert`).
  Glasses stale → the held visual feature is dropped, the predictor runs EMG-only, commands carry
  ``cues=("emg",)`` and ``status="glasses_stale"``; a new fixation after the glasses return restores the visual
  cue (the paper holds a feature only until the next fixation, and one from before an outage is not trusted).
  Armband stale → no new grasp: a safe command repeating the last grasp (``safe=True``,
  ``status="armband_stale"``) every ``tick_s`` of compute-unit time, and an alert. Streams that come back are
  picked up automatically; the majority vote restarts after an EMG outage.
- Rejections (counted per stream and reason, never raised): wrong shapes, non-finite values, samples older
  than what was already processed (late/out-of-order beyond the reorder window), duplicates, far-future times.
  EMG chunks that arrive out of order are put back in order while waiting (the reorder window is the wait).
- Chunks from the future: an EMG chunk whose last sample maps more than ``future_hold_s`` ahead of ``now`` cannot
  have been captured yet (a forged timestamp, or a clock map that is off). Up to ``future_tolerance_s`` it is
  *held*, not trusted: it counts as arriving when the clock reaches its last sample, so it is released only
  ``max_wait_s`` after that, it is not counted as accepted until released, and genuine samples for the same
  time (a chunk that arrives overlapping it, not itself from the future) displace it (``rejected.future``).
  So a forged chunk can never move the EMG watermark past real samples still to come and make them "late";
  the price is that with a clock map wrong by more than ``future_hold_s`` commands wait for the clock.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from edge.cue_names import CNN
from edge.cue_names import EMG as EMG_CUE
from edge.majority_vote import MajorityVote, MajorityVoteParams
from edge.vision_jobs import FrameFetch, VisionJob, VisionResult

EMG, GAZE, FRAMES = "emg", "gaze", "frames"
ClockMap = Callable[[float], float]


class FrontEndLike(Protocol):
    def push_gaze(self, t: np.ndarray, xy: np.ndarray, valid: np.ndarray) -> Any: ...
    def begin_emg(self, t_first: float, samples: np.ndarray) -> Any: ...  # -> features (vectors, t)
    def finish_emg(self) -> Any: ...  # -> the chunk's output (fixations)
    @property
    def emg_pending(self) -> bool: ...


class PredictorLike(Protocol):
    def set_visual(self, feature: np.ndarray | None) -> None: ...
    def predict(self, emg_feature: np.ndarray) -> tuple[int, np.ndarray]: ...
    # optional: predict_many(emg_features (m, d)) -> (class ids (m,), scores (m, n_classes)), equal to m predict()s


class WorkerLike(Protocol):
    pending: int

    def submit(self, job: VisionJob) -> None: ...
    def poll(self, t: float) -> list[VisionResult]: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class PipelineParams:
    """Scheduling parameters, seconds. ``vote``: the majority vote (k predictions, one per 10 ms step)."""

    tick_s: float = 0.01  # command period; safe commands are paced by it when the armband is stale
    max_wait_s: float = 0.05  # bounded wait of an EMG sample for the other streams / a missing chunk
    stale_after_s: float = 0.25  # no accepted sample for this long → stream stale
    gaze_lookahead_s: float = 0.009  # gaze counted complete to last sample + this (100 Hz → next in 10 ms)
    emg_snap_s: float = 0.003  # a chunk starting within this of the expected time is made contiguous
    future_tolerance_s: float = 5.0  # samples this far ahead of ``now`` are rejected (bad clock map)
    future_hold_s: float = 0.05  # EMG ending further ahead of ``now`` is held until the clock reaches it
    max_pending_s: float = 2.0  # gaze kept unaligned at most this long after its arrival
    frame_buffer_s: float = 1.0  # scene frames kept for fixation look-up
    frame_wait_s: float = 0.1  # a fixation waits at most this for its frame to arrive (off the tick path)
    # None (live): vision jobs are submitted and results picked up at ``now``. A number d (offline replays):
    # at data time + d, as a live system receiving 10 ms chunks with delay d would, whatever the push size.
    data_clock_delay_s: float | None = None
    # A chunk's commands before its onset/fixation tracking (the tracking runs at the next call: poll() right
    # after publishing). None = live mode only: a live CNN result cannot arrive within the chunk that found the
    # fixation, so commands are the same, ~40 % sooner; data-clock replays keep the strict order, so a
    # zero-latency feature applies from the fixation's own tick as in the paper.
    commands_first: bool | None = None
    vote: MajorityVoteParams = field(default_factory=MajorityVoteParams)


@dataclass(frozen=True)
class GraspDecision:
    """One grasp decision (sent as an :class:`edge.wire.GraspCommand`: :func:`edge.event_messages.grasp_message`).
    ``t``: compute-unit time (s) of the EMG window end it decides (``now`` for safe commands); ``grasp``: voted
    grasp id (:data:`edge.taxonomy.GRASPS`); ``raw_grasp``: the un-voted prediction; ``cues``: the cues used
    (``("emg", "cnn")``, ``("emg",)``, or ``()`` for safe commands; :mod:`edge.cue_names`); ``arrival``: local
    time the last EMG sample of the window arrived; ``emitted``: local time the command left the pipeline."""

    seq: int
    t: float
    grasp: int
    raw_grasp: int
    cues: tuple[str, ...]
    status: str  # "ok" | "glasses_stale" | "armband_stale"
    safe: bool
    fixation_id: int | None
    score: float
    arrival: float
    emitted: float
    scores: np.ndarray | None = None  # (n_classes,) classifier scores (None for safe commands)
    device_t: float = math.nan  # the window end on the armband's own clock (NaN for safe commands)

    @property
    def latency_s(self) -> float:
        return self.emitted - self.arrival


@dataclass(frozen=True)
class DetectedFixation:
    """A fixation detected during a grasp onset (sent as an :class:`edge.wire.FixationEvent`:
    :func:`edge.event_messages.fixation_message`): ``t``/``duration`` s (compute-unit clock), gaze ``x, y``
    normalized, ``frame_t`` the chosen frame's time (None: fetched by the worker), ``emitted`` local time."""

    id: int
    t: float
    duration: float
    x: float
    y: float
    dispersion: float
    frame_t: float | None
    emitted: float
    onset_id: int = -1


@dataclass(frozen=True)
class FeatureEvent:
    """The visual feature of fixation ``fixation_id`` became available (or failed with ``error``)."""

    fixation_id: int
    t: float
    latency_s: float
    compute_s: float
    applied: bool  # False when discarded (glasses stale since, or failed)
    error: str | None
    emitted: float


@dataclass(frozen=True)
class Alert:
    """A stream changed state: ``kind`` in {"stale", "resumed"}; ``t`` local time."""

    stream: str
    kind: str
    t: float
    message: str


@dataclass
class PipelineEvents:
    commands: list[GraspDecision] = field(default_factory=list)
    fixations: list[DetectedFixation] = field(default_factory=list)
    features: list[FeatureEvent] = field(default_factory=list)
    alerts: list[Alert] = field(default_factory=list)

    def extend(self, other: PipelineEvents) -> None:
        self.commands += other.commands
        self.fixations += other.fixations
        self.features += other.features
        self.alerts += other.alerts


class _Stream:
    """Book-keeping of one input stream: liveness, rates, lateness, rejections."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.accepted = 0
        self.rejected: dict[str, int] = {}
        self.last_arrival: float | None = None  # local time of the latest accepted sample
        self.last_seen: float | None = None  # local time of the latest well-formed sample (even if late): liveness
        self.hw = -math.inf  # latest accepted sample time, compute-unit clock
        self.live = False
        self.declared_stale = False
        self.lateness_s = math.nan  # arrival − sample time of the latest accepted sample
        self._rate: deque[tuple[float, int]] = deque()

    def reject(self, reason: str, n: int = 1) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + n

    def seen(self, now: float) -> None:
        self.last_seen = now

    def accept(self, now: float, t_last: float, n: int) -> None:
        self.accepted += n
        self.last_arrival = now
        self.hw = max(self.hw, t_last)
        self.lateness_s = now - t_last
        self._rate.append((now, n))
        while self._rate and self._rate[0][0] < now - 1.0:
            self._rate.popleft()

    def rate_hz(self, now: float) -> float:
        while self._rate and self._rate[0][0] < now - 1.0:
            self._rate.popleft()
        if not self._rate:
            return 0.0
        return sum(n for _, n in self._rate) / 1.0

    def health(self, now: float) -> dict[str, Any]:
        return {"live": self.live, "accepted": self.accepted, "rejected": dict(self.rejected),
                "rate_hz": self.rate_hz(now), "lateness_ms": self.lateness_s * 1e3,
                "age_ms": (now - self.last_arrival) * 1e3 if self.last_arrival is not None else None}


@dataclass
class _Chunk:
    t0: float  # compute-unit time of the first sample
    x: np.ndarray  # (n, C) float32
    arrival: float  # local time it arrived; for a held chunk, the time its last sample maps to
    device_t0: float = math.nan  # the first sample on the armband's clock
    held: bool = False  # arrived from the future (see the module docstring): not yet trusted


def _features(out: Any) -> list[tuple[float, np.ndarray]]:
    """(end time, mDWT vector) pairs from the front end's features of a chunk."""
    if out is None:
        return []
    feats = getattr(out, "vectors", None)
    times = getattr(out, "t", None)
    if feats is None or times is None or len(times) == 0:
        return []
    return [(float(t), np.asarray(f)) for t, f in zip(times, feats, strict=True)]


def _fixations(out: Any) -> list[Any]:
    """Fixation START events of a front-end output (end events, ``ended=True``, only close a fixation)."""
    if out is None:
        return []
    return [f for f in (getattr(out, "fixations", None) or []) if not getattr(f, "ended", False)]


def _identity(t: float) -> float:
    return t


class FusionPipeline:
    """Online, causal fusion of EMG, gaze and scene frames into grasp commands (see the module docstring).

    ``clocks`` maps a stream name ("emg", "gaze", "frames") to a device → compute-unit time function; missing
    streams use the identity. ``frame_fetch(t)`` (optional) returns the frame at compute-unit time ``t`` when
    frames are not pushed. ``start`` is the local time the pipeline started (absence is judged from it).
    """

    def __init__(self, front_end: FrontEndLike, predictor: PredictorLike, worker: WorkerLike | None, emg_fs: float,
                 n_channels: int, params: PipelineParams | None = None,
                 clocks: Mapping[str, ClockMap] | None = None, frame_fetch: FrameFetch | None = None,
                 start: float = 0.0, rest_class: int = 0) -> None:
        if not emg_fs > 0 or n_channels < 1:
            raise ValueError(f"bad EMG layout: fs {emg_fs}, channels {n_channels}")
        self.front_end = front_end
        self.predictor = predictor
        self.worker = worker
        self.emg_fs = float(emg_fs)
        self.n_channels = int(n_channels)
        self.params = params or PipelineParams()
        self._commands_first = (self.params.data_clock_delay_s is None if self.params.commands_first is None
                                else bool(self.params.commands_first))
        self.clocks = dict(clocks or {})
        self.frame_fetch = frame_fetch
        self.start = float(start)
        self.streams = {name: _Stream(name) for name in (EMG, GAZE, FRAMES)}
        self.vote = MajorityVote(self.params.vote)
        self._chunks: list[_Chunk] = []  # pending EMG, sorted by t0
        self._emg_next: float | None = None  # compute-unit time of the next EMG sample to process
        self._arrival_of_last = math.nan
        self._device_shift = math.nan  # armband clock − compute-unit clock of the chunk being processed
        self._gaze: list[tuple[float, float, float, bool]] = []  # pending (t, x, y, valid), sorted by t
        self._gaze_done = -math.inf  # gaze up to here was handed to the front end
        self._gaze_arrivals: deque[tuple[float, float]] = deque()  # (arrival, latest t) per accepted gaze push
        self._tracking_t_end: float | None = None  # last sample time of the chunk whose tracking is pending
        self._frames: deque[tuple[float, object]] = deque()  # (t, frame), increasing t
        self._visual_fixation: int | None = None
        self._held_t: float | None = None  # time of the fixation whose feature is held
        self._deferred: list[tuple[Any, float, int]] = []  # fixations waiting for their frame
        self._epoch = 0
        self._seq = 0
        self._now = -math.inf
        self._last_grasp = rest_class
        self._next_safe = -math.inf
        self.counters = {"commands": 0, "safe_commands": 0, "fixations": 0, "vision_submitted": 0,
                         "vision_done": 0, "vision_failed": 0, "vision_discarded": 0, "bad_features": 0}
        self._vision_latency: deque[float] = deque(maxlen=256)
        self._command_latency: deque[float] = deque(maxlen=1024)
        #: called with (t, emg feature (4C,), scores (n_classes,), held fixation id or None) after every predicted
        #: tick (unsupervised adaptation's tap: it must return at once, it runs on the tick path)
        self.tick_observer: Callable[[float, np.ndarray, np.ndarray, int | None], None] | None = None

    # ---------------------------------------------------------------- input
    def _tick(self, now: float) -> float:
        """The local clock never runs backwards, whatever the caller passes."""
        self._now = max(self._now, float(now))
        return self._now

    def _map(self, stream: str, t: float) -> float:
        return float(self.clocks.get(stream, _identity)(t))

    def push_emg(self, t_first: float, samples: np.ndarray, now: float) -> PipelineEvents:
        """An EMG chunk: ``samples`` (n, C) volts, first sample at device time ``t_first`` (s)."""
        now = self._tick(now)
        st = self.streams[EMG]
        x = np.asarray(samples)
        if x.ndim != 2 or x.shape[1] != self.n_channels or len(x) == 0:
            st.reject("shape")
            return self.poll(now)
        if not np.all(np.isfinite(x)):
            st.reject("non_finite")
            return self.poll(now)
        st.seen(now)
        t0 = self._map(EMG, float(t_first))
        t_last = t0 + (len(x) - 1) / self.emg_fs
        if not math.isfinite(t0) or t_last > now + self.params.future_tolerance_s:
            st.reject("future" if math.isfinite(t0) else "non_finite")
            return self.poll(now)
        if self._emg_next is not None and t_last < self._emg_next - self.params.emg_snap_s:
            st.reject("late")  # entirely before what was already processed
            return self.poll(now)
        held = t_last > now + self.params.future_hold_s
        if held:  # not captured yet by the clock map: trusted (accepted) only once released
            chunk = _Chunk(t0, x.astype(np.float32, copy=False), t_last, float(t_first), held=True)
        else:
            self._displace_held(t0, t_last)
            st.accept(now, t_last, len(x))
            chunk = _Chunk(t0, x.astype(np.float32, copy=False), now, float(t_first))
        bisect.insort(self._chunks, chunk, key=lambda c: c.t0)
        return self.poll(now)

    def _displace_held(self, t0: float, t_last: float) -> None:
        """Genuine samples for [t0, t_last] arrived: held (future-dated) chunks claiming that time are dropped."""
        snap, dt = self.params.emg_snap_s, 1.0 / self.emg_fs
        keep = [c for c in self._chunks
                if not (c.held and c.t0 <= t_last + snap and c.t0 + (len(c.x) - 1) * dt >= t0 - snap)]
        if len(keep) != len(self._chunks):
            self.streams[EMG].reject("future", len(self._chunks) - len(keep))
            self._chunks = keep

    def push_gaze(self, t: np.ndarray, xy: np.ndarray, valid: np.ndarray, now: float) -> PipelineEvents:
        """Gaze samples: device times ``t`` (m,) s, ``xy`` (m, 2) normalized [0, 1]^2, ``valid`` (m,) bool."""
        now = self._tick(now)
        st = self.streams[GAZE]
        t = np.atleast_1d(np.asarray(t, np.float64))
        xy = np.asarray(xy, np.float64).reshape(-1, 2) if np.size(xy) else np.zeros((0, 2))
        valid = np.atleast_1d(np.asarray(valid, bool))
        if len(t) == 0 or xy.shape != (len(t), 2) or valid.shape != (len(t),):
            st.reject("shape")
            return self.poll(now)
        st.seen(now)
        # late = at or before the last EMG sample already handed to the front end
        done = self._gaze_done if self._emg_next is None else max(self._gaze_done, self._emg_next - 1.0 / self.emg_fs)
        tl = np.fromiter((self._map(GAZE, float(ti)) for ti in t), np.float64, len(t))
        # the tracker lost the eye (NaN position): an invalid sample, kept as such
        valid = valid & np.isfinite(xy).all(axis=1)
        finite = np.isfinite(tl)
        future = finite & (tl > now + self.params.future_tolerance_s)
        late = finite & ~future & (tl <= done)  # the EMG it belongs with was already processed
        for reason, mask in (("non_finite", ~finite), ("future", future), ("late", late)):
            if mask.any():
                st.reject(reason, int(mask.sum()))
        keep = np.flatnonzero(finite & ~future & ~late)
        rows = list(zip(tl[keep].tolist(), xy[keep, 0].tolist(), xy[keep, 1].tolist(), valid[keep].tolist(),
                        strict=True))
        n, accepted_t = self._insert_gaze(rows)
        if n:
            st.accept(now, accepted_t, n)
            self._gaze_arrivals.append((now, accepted_t))
        return self.poll(now)

    def _insert_gaze(self, rows: list[tuple[float, float, float, bool]]) -> tuple[int, float]:
        """Put (t, x, y, valid) rows into the pending gaze (sorted by t); a time already pending is rejected as a
        duplicate. -> (rows inserted, the latest inserted time). In-order rows after the last pending one (the
        usual case) are appended."""
        if not rows:
            return 0, -math.inf
        times = [r[0] for r in rows]
        in_order = all(a < b for a, b in zip(times, times[1:], strict=False))
        if in_order and (not self._gaze or times[0] > self._gaze[-1][0]):
            self._gaze.extend(rows)
            return len(rows), times[-1]
        n, latest = 0, -math.inf
        for row in rows:
            i = bisect.bisect_left(self._gaze, (row[0],))
            if i < len(self._gaze) and self._gaze[i][0] == row[0]:
                self.streams[GAZE].reject("duplicate")
                continue
            self._gaze.insert(i, row)
            n, latest = n + 1, max(latest, row[0])
        return n, latest

    def push_frame(self, t: float, frame: object, now: float) -> PipelineEvents:
        """A scene frame captured at device time ``t`` (s): RGB uint8 (H, W, 3) or encoded bytes (decoded in the
        vision worker, only for fixations)."""
        now = self._tick(now)
        st = self.streams[FRAMES]
        tl = self._map(FRAMES, float(t))
        if not math.isfinite(tl) or frame is None:
            st.reject("non_finite" if frame is not None else "shape")
        elif isinstance(frame, np.ndarray) and (frame.ndim != 3 or frame.shape[2] != 3):
            st.reject("shape")
        elif self._frames and tl <= self._frames[-1][0]:
            st.reject("late")
        else:
            st.seen(now)
            st.accept(now, tl, 1)
            self._frames.append((tl, frame))
            while self._frames and self._frames[0][0] < tl - self.params.frame_buffer_s:
                self._frames.popleft()
        return self.poll(now)

    # ---------------------------------------------------------------- scheduling
    def poll(self, now: float) -> PipelineEvents:
        """Advance: the last chunk's onset/fixation tracking, liveness, vision results, everything the watermark
        allows, safe commands. Call every few ms, and right after publishing the commands of a push."""
        now = self._tick(now)
        ev = PipelineEvents()
        self._finish_tracking(now, ev)
        self._update_liveness(now, ev)
        if self.worker is not None and self.params.data_clock_delay_s is None:
            self._apply_vision(self.worker.poll(now), now, ev)
        self._release(now, ev)
        if self._deferred:
            self._submit_deferred(now, ev)
        if not self.streams[EMG].live:
            self._safe_commands(now, ev)
        return ev

    def _update_liveness(self, now: float, ev: PipelineEvents) -> None:
        for name in (EMG, GAZE):
            st = self.streams[name]
            ref = st.last_seen if st.last_seen is not None else self.start
            fresh = st.last_seen is not None and (now - ref) <= self.params.stale_after_s
            if fresh and not st.live:
                st.live = True
                if name == EMG:
                    self.vote.reset()
                ev.alerts.append(Alert(name, "resumed" if st.declared_stale else "live", now, f"{name} stream live"))
            elif not fresh and (st.live or not st.declared_stale) and (now - ref) > self.params.stale_after_s:
                st.live = False
                st.declared_stale = True
                what = "no sample for" if st.last_seen is not None else "absent since start,"
                ev.alerts.append(Alert(name, "stale", now, f"{name} stream stale: {what} {(now - ref) * 1e3:.0f} ms"))
                if name == GAZE:
                    self._drop_visual()
                else:
                    self._next_safe = now

    def _drop_visual(self) -> None:
        self._epoch += 1
        self._visual_fixation = None
        self._held_t = None
        self.predictor.set_visual(None)

    def _gaze_complete(self) -> float:
        """Gaze is known up to here; -inf while an expected stream has sent nothing usable (EMG then waits,
        bounded), +inf when the glasses are stale (EMG proceeds alone)."""
        st = self.streams[GAZE]
        if not st.live and st.declared_stale:
            return math.inf
        return st.hw + self.params.gaze_lookahead_s

    def _release(self, now: float, ev: PipelineEvents) -> None:
        dt = 1.0 / self.emg_fs
        while self._chunks:
            c = self._chunks[0]
            waited = (now - c.arrival) >= self.params.max_wait_s
            if self._emg_next is not None:
                gap = c.t0 - self._emg_next
                if gap < -self.params.emg_snap_s:  # overlaps what was processed: drop the overlap
                    n_old = int(math.ceil((self._emg_next - c.t0) / dt - 1e-6))
                    self._chunks.pop(0)
                    if n_old >= len(c.x):
                        self.streams[EMG].reject("late")
                        continue
                    self.streams[EMG].reject("overlap", n_old)
                    c = _Chunk(c.t0 + n_old * dt, c.x[n_old:], c.arrival, c.device_t0 + n_old * dt, c.held)
                    bisect.insort(self._chunks, c, key=lambda k: k.t0)
                    continue
                if gap <= self.params.emg_snap_s:
                    c.device_t0 -= c.t0 - self._emg_next
                    c.t0 = self._emg_next  # contiguous: dejitter the chunk start
                elif not waited:
                    break  # an earlier chunk may still arrive (reordering)
            # whole chunks only: a tick needs the chunk's samples anyway, and one front-end call per chunk is
            # half the CPU of splitting at the watermark
            if not waited and (c.held or self._gaze_complete() < c.t0 + (len(c.x) - 1) * dt - 1e-9):
                break
            n = len(c.x)
            t_end = c.t0 + (n - 1) * dt
            if c.held:  # nothing genuine claimed its time: trusted now
                self.streams[EMG].accept(now, t_end, n)
            self._finish_tracking(now, ev)  # the previous chunk's, before gaze past it reaches the front end
            self._tracking_t_end = t_end
            self._arrival_of_last = c.arrival
            self._device_shift = c.device_t0 - c.t0
            try:
                features = self.front_end.begin_emg(c.t0, c.x[:n])
            except ValueError:  # the front end refused the samples (e.g. edge.ticks.SignalError): counted
                self.streams[EMG].reject("front_end", n)
                features = None
            self._emg_next = c.t0 + n * dt
            self._chunks.pop(0)
            if not self._commands_first:
                self._finish_tracking(now, ev)
            self._predict(features, now, ev)
        self._drop_unaligned_gaze(now)

    def _drop_unaligned_gaze(self, now: float) -> None:
        """Gaze pending for ``max_pending_s`` after its arrival (no EMG came to align it with) is dropped, counted.

        By arrival, not by sample time: a clock map that is off (or device times taken as they are, e.g. an
        accelerated replay) must not make pending gaze look old the moment it arrives."""
        arrivals = self._gaze_arrivals
        while arrivals and arrivals[0][1] <= self._gaze_done:  # already handed to the front end
            arrivals.popleft()
        expired_t = -math.inf
        while arrivals and arrivals[0][0] < now - self.params.max_pending_s:
            expired_t = max(expired_t, arrivals.popleft()[1])
        k = bisect.bisect_right(self._gaze, (expired_t, math.inf)) if expired_t > -math.inf else 0
        if k:
            self.streams[GAZE].reject("unaligned", k)
            self._gaze_done = max(self._gaze_done, self._gaze[k - 1][0])
            del self._gaze[:k]

    def _push_gaze_until(self, t_end: float) -> None:
        k = bisect.bisect_right(self._gaze, (t_end, math.inf))
        if k == 0:
            return
        rows = self._gaze[:k]
        del self._gaze[:k]
        self._gaze_done = rows[-1][0]
        arr = np.asarray([r[:3] for r in rows], np.float64)
        try:
            self.front_end.push_gaze(arr[:, 0], arr[:, 1:3], np.asarray([r[3] for r in rows], bool))
        except ValueError:  # refused by the front end: counted
            self.streams[GAZE].reject("front_end", len(rows))

    def _decide(self, t: float, now: float) -> float:
        d = self.params.data_clock_delay_s
        return now if d is None else t + d

    def _finish_tracking(self, now: float, ev: PipelineEvents) -> None:
        """The released chunk's gaze (also when the front end refused the chunk), then its onset and fixation
        tracking, after its features were used (see ``commands_first``)."""
        if self._tracking_t_end is None:
            return
        self._push_gaze_until(self._tracking_t_end)
        self._tracking_t_end = None
        if not self.front_end.emg_pending:
            return
        for fix in _fixations(self.front_end.finish_emg()):
            self._on_fixation(fix, self._decide(float(fix.t), now), ev)

    def _predict_chunk(self, items: list[tuple[float, np.ndarray]]) -> list[tuple[int, np.ndarray]] | None:
        """All of a chunk's predictions in one call (``predictor.predict_many``, equal to one call per tick),
        when nothing can change the predictor between its ticks: live mode (vision results are picked up
        between calls, not at data times). None: predict tick by tick (also when some vector is bad, so each
        bad one is counted)."""
        many = getattr(self.predictor, "predict_many", None)
        if many is None or len(items) < 2 or self.params.data_clock_delay_s is not None:
            return None
        feats = [f for _, f in items]
        if any(f.ndim != 1 or f.shape != feats[0].shape for f in feats):
            return None
        try:
            raw, scores = many(np.stack(feats))
        except ValueError:
            return None
        return list(zip(np.asarray(raw).tolist(), scores, strict=True))

    def _predict(self, features: Any, now: float, ev: PipelineEvents) -> None:
        items = _features(features)
        batch = self._predict_chunk(items)
        for j, (t, feature) in enumerate(items):
            if self.worker is not None and self.params.data_clock_delay_s is not None:
                self._apply_vision(self.worker.poll(self._decide(t, now)), now, ev)
            if batch is not None:
                raw, scores = batch[j]
            else:
                if feature.ndim != 1 or not np.all(np.isfinite(feature)):
                    self.counters["bad_features"] += 1
                    continue
                try:
                    raw, scores = self.predictor.predict(feature)
                except ValueError:  # e.g. a feature of the wrong size for the model: counted, never fatal
                    self.counters["bad_features"] += 1
                    continue
            raw = int(raw)
            grasp = self.vote.update(raw)
            scores = np.asarray(scores)
            score = float(scores.max()) if scores.size else math.nan
            if self.tick_observer is not None:
                self.tick_observer(t, feature, scores, self._visual_fixation)
            cues = (EMG_CUE, CNN) if self._visual_fixation is not None else (EMG_CUE,)
            status = "ok" if self.streams[GAZE].live else "glasses_stale"
            self._emit(ev, GraspDecision(self._seq, t, grasp, raw, cues, status, False, self._visual_fixation,
                                         score, self._arrival_of_last, now, scores, t + self._device_shift))

    def _emit(self, ev: PipelineEvents, cmd: GraspDecision) -> None:
        self._seq += 1
        self._last_grasp = cmd.grasp
        self.counters["commands"] += 1
        if cmd.safe:
            self.counters["safe_commands"] += 1
        else:
            self._command_latency.append(cmd.latency_s)
        ev.commands.append(cmd)

    def _on_fixation(self, fix: Any, now: float, ev: PipelineEvents) -> None:
        self.counters["fixations"] += 1
        self._deferred.append((fix, now, self._epoch))
        self._submit_deferred(now, ev)

    def _submit_deferred(self, now: float, ev: PipelineEvents) -> None:
        """Hand fixations to the vision worker once their frame is settled: a frame newer than the fixation has
        arrived (so the latest one at or before it is final), frames are not pushed at all (fetch), or the
        fixation waited ``frame_wait_s``."""
        frames_pushed = self.streams[FRAMES].last_seen is not None
        keep = []
        for fix, detected, epoch in self._deferred:
            t = float(fix.t)
            settled = not frames_pushed or (self._frames and self._frames[-1][0] > t)
            if not settled and now - detected < self.params.frame_wait_s:
                keep.append((fix, detected, epoch))
                continue
            frame_t, frame = None, None
            times = [ft for ft, _ in self._frames]
            i = bisect.bisect_right(times, t) - 1
            if i >= 0:
                frame_t, frame = self._frames[i]
            fid = int(fix.id)
            xy = np.array([float(fix.x), float(fix.y)])
            ev.fixations.append(DetectedFixation(fid, t, float(getattr(fix, "duration", 0.0)), xy[0], xy[1],
                                                 float(getattr(fix, "dispersion", math.nan)), frame_t, now,
                                                 int(getattr(fix, "onset_id", -1))))
            if epoch != self._epoch or not self.streams[GAZE].live or self.worker is None:
                continue  # glasses stale meanwhile, or no visual cue in the model: reported, not described
            self.counters["vision_submitted"] += 1
            self.worker.submit(VisionJob(fid, t, xy, frame, frame_t, now, epoch,
                                         None if frame is not None else self.frame_fetch))
        self._deferred = keep

    def _apply_vision(self, results: list[VisionResult], now: float, ev: PipelineEvents) -> None:
        for r in results:
            applied = False
            if r.feature is None:
                self.counters["vision_failed"] += 1
            elif r.epoch != self._epoch or not self.streams[GAZE].live:
                self.counters["vision_discarded"] += 1
            elif (why := self._hold(r)) is not None:
                self.counters[why] += 1
            else:
                self._visual_fixation = r.fixation_id
                self.counters["vision_done"] += 1
                self._vision_latency.append(r.latency_s)
                applied = True
            ev.features.append(FeatureEvent(r.fixation_id, r.t, r.latency_s, r.compute_s, applied, r.error, now))

    def _hold(self, r: VisionResult) -> str | None:
        """Hand a finished feature to the predictor unless a newer fixation's feature is already held;
        returns None when held, else the counter to bump."""
        if self._held_t is not None and r.t <= self._held_t:
            return "vision_discarded"
        try:
            self.predictor.set_visual(r.feature)
        except ValueError:  # wrong dimension for the model
            return "vision_failed"
        self._held_t = r.t
        return None

    def _safe_commands(self, now: float, ev: PipelineEvents) -> None:
        if not self.streams[EMG].declared_stale or self._next_safe > now:
            return  # start-up grace (the armband may not have connected yet) or not due
        self._emit(ev, GraspDecision(self._seq, now, self._last_grasp, self._last_grasp, (), "armband_stale",
                                     True, None, math.nan, math.nan, now))
        self._next_safe += self.params.tick_s
        if self._next_safe <= now:  # the caller paused: skip the missed ticks rather than burst
            self._next_safe = now + self.params.tick_s

    # ---------------------------------------------------------------- health
    @property
    def tracking_pending(self) -> bool:
        """True when the last chunk's onset/fixation tracking waits for the next call (``commands_first``)."""
        return self._tracking_t_end is not None

    @property
    def visual_fixation(self) -> int | None:
        """Id of the fixation whose feature the predictor currently holds (None: EMG-only)."""
        return self._visual_fixation

    def rejected_total(self) -> int:
        return sum(sum(st.rejected.values()) for st in self.streams.values())

    def health(self, now: float) -> dict[str, Any]:
        """Snapshot for the health stream: streams (live, rate, lateness, rejections), queue depths, vision
        latency, counters, mode. Times in ms."""
        vis = np.asarray(self._vision_latency) * 1e3
        lat = np.asarray(self._command_latency) * 1e3
        emg_live, gaze_live = self.streams[EMG].live, self.streams[GAZE].live
        return {
            "mode": "fusion" if emg_live and gaze_live else ("emg_only" if emg_live else "safe"),
            "cues": ([EMG_CUE, CNN] if self._visual_fixation is not None else [EMG_CUE]) if emg_live else [],
            "streams": {name: st.health(now) for name, st in self.streams.items()},
            "queues": {"emg_chunks": len(self._chunks), "gaze": len(self._gaze), "frames": len(self._frames),
                       "fixations": len(self._deferred),
                       "vision": int(self.worker.pending) if self.worker is not None else 0},
            "vision_latency_ms": {"last": float(vis[-1]) if vis.size else None,
                                  "p50": float(np.percentile(vis, 50)) if vis.size else None,
                                  "max": float(vis.max()) if vis.size else None},
            "command_latency_ms": {"p50": float(np.percentile(lat, 50)) if lat.size else None,
                                   "p99": float(np.percentile(lat, 99)) if lat.size else None},
            # emg_gaps: the front end's restarts at gaps in the EMG (e.g. between replayed files)
            "counters": {**self.counters, "emg_gaps": int(getattr(self.front_end, "resets", 0))},
            "rejected": self.rejected_total(),
            "visual_fixation": self._visual_fixation,
        }
