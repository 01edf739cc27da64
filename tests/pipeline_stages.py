"""Small real stage objects for testing the fusion pipeline's scheduling without the full method.

- :class:`TinyFrontEnd`: mean-absolute EMG over a 200 ms window every 10 ms, and a dispersion fixation detector
  (gaze within ``radius`` for 300 ms while EMG is active); it asserts the front-end contract (gaze is pushed
  before the EMG chunk it belongs to is tracked by ``finish_emg``, times never run backwards) and logs every push.
- :class:`TinyPredictor`: class 1 when EMG is active, 0 otherwise; with a visual feature, the active class is
  ``int(feature[0])`` (so tests can see which cue decided).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class TinyFixation:
    id: int
    t: float
    duration: float
    x: float
    y: float
    dispersion: float


@dataclass
class TinyFeatures:
    vectors: np.ndarray
    t: np.ndarray


@dataclass
class TinyOutput:
    fixations: list = field(default_factory=list)


class TinyFrontEnd:
    def __init__(self, fs: float, n_channels: int, active: float = 0.5, radius: float = 0.02) -> None:
        self.fs, self.c, self.active, self.radius = fs, n_channels, active, radius
        self.win = int(round(0.2 * fs))
        self.step = int(round(0.01 * fs))
        self.buf = np.zeros((0, n_channels), np.float32)
        self.n = 0  # samples seen
        self.t0: float | None = None
        self.gaze: list[tuple[float, float, float, bool]] = []
        self.last_emg_t = -np.inf
        self.last_gaze_t = -np.inf
        self.log: list[tuple[str, float, float]] = []  # (kind, first t, last t)
        self.fix_id = 0
        self.in_fix = False
        self.level = 0.0
        self.pending: list | None = None  # fixations of the begun chunk, until finish_emg

    @property
    def emg_pending(self) -> bool:
        return self.pending is not None

    def push_gaze(self, t, xy, valid):
        t = np.asarray(t)
        assert np.all(np.diff(t) > 0) and t[0] > self.last_gaze_t, "gaze times must increase"
        assert t[0] > self.last_emg_t, "gaze pushed after the EMG it belongs to was tracked"
        self.last_gaze_t = float(t[-1])
        self.log.append(("gaze", float(t[0]), float(t[-1])))
        self.gaze += [(float(a), float(b[0]), float(b[1]), bool(v)) for a, b, v in zip(t, xy, valid, strict=True)]
        self.gaze = self.gaze[-200:]

    def begin_emg(self, t_first, samples):
        assert self.pending is None, "begin_emg before finish_emg of the previous chunk"
        samples = np.asarray(samples)
        if self.t0 is None:
            self.t0 = t_first
        expected = self.t0 + self.n / self.fs
        assert abs(t_first - expected) < 0.5 / self.fs or t_first > expected, "EMG time ran backwards"
        if t_first > expected + 0.5 / self.fs:  # a gap: restart the time base
            self.t0, self.n = t_first, 0
        t_last = t_first + (len(samples) - 1) / self.fs
        self.log.append(("emg", float(t_first), float(t_last)))
        feats, times, ticks = [], [], []
        for i in range(len(samples)):
            self.buf = np.vstack([self.buf[-(self.win - 1):], samples[i:i + 1]])
            self.n += 1
            if self.n % self.step == 0 and len(self.buf) >= self.win:
                t = self.t0 + (self.n - 1) / self.fs
                f = np.abs(self.buf).mean(axis=0)
                feats.append(f)
                times.append(t)
                ticks.append((t, float(f.mean())))
        self.pending = (t_last, ticks)
        return TinyFeatures(np.asarray(feats).reshape(-1, self.c), np.asarray(times))

    def finish_emg(self):
        assert self.pending is not None, "finish_emg without begin_emg"
        (t_last, ticks), self.pending = self.pending, None
        self.last_emg_t = t_last  # gaze up to here must be in by now, and nothing older may come after
        fixes = []
        for t, level in ticks:
            self.level = level
            fixes += self._fixation(t)
        return TinyOutput(fixes)

    def _fixation(self, t):
        recent = [g for g in self.gaze if t - 0.3 <= g[0] <= t and g[3]]
        if self.level < self.active or len(recent) < 20:
            self.in_fix = False
            return []
        xy = np.asarray([g[1:3] for g in recent])
        disp = float(np.linalg.norm(xy - xy.mean(0), axis=1).mean())
        if disp < self.radius and not self.in_fix:
            self.in_fix = True
            self.fix_id += 1
            return [TinyFixation(self.fix_id, t, 0.3, float(xy[:, 0].mean()), float(xy[:, 1].mean()), disp)]
        if disp >= self.radius:
            self.in_fix = False
        return []


class TinyPredictor:
    def __init__(self, active: float = 0.5) -> None:
        self.active = active
        self.visual: np.ndarray | None = None
        self.visual_log: list[np.ndarray | None] = []

    def set_visual(self, feature):
        self.visual = None if feature is None else np.asarray(feature)
        self.visual_log.append(self.visual)

    def predict(self, emg_feature):
        on = float(np.mean(emg_feature)) >= self.active
        cls = (int(self.visual[0]) if self.visual is not None else 1) if on else 0
        scores = np.zeros(11)
        scores[cls] = 1.0
        return cls, scores
