"""Map a device's clock to the local clock, LSL-style (pure: probe times in, offset and drift out).

The receiver sends a burst of probes to a device (LSL: 8 probes 64 ms apart every 2 s). Each probe gives
four times: ``t0`` local send, ``t1`` device receive, ``t2`` device reply, ``t3`` local receive. Its offset
(device minus local) is ``((t1 - t0) + (t2 - t3)) / 2`` and its round trip ``(t3 - t0) - (t2 - t1)``; the
error of a probe's offset is at most half its round trip, so from each burst only the probe with the
smallest round trip is kept (min-RTT filter). Bursts whose best round trip is far above the recent typical
one (``rtt_outlier_factor`` x the median of the last bursts) are discarded as congested.

The kept points ``(local time at the probe's midpoint, offset)`` are fitted by least squares with a line
over the last ``window`` bursts: ``offset(L) = a + b (L - L_ref)``, ``b`` the drift (device seconds gained
per local second; ppm = 1e6 b). The drift is fitted only once the kept points span ``min_drift_span_s``
(10 s: from the 6th burst at LSL's 2 s interval); before that the offset is the newest point's and the drift 0. A slope
from points a few hundred ms apart is mostly delay noise (0.1 ms over 0.6 s reads as 170 ppm, and it is
extrapolated), while ignoring a real 100 ppm drift costs at most 0.1 ms per second since the last burst.
The fit is refreshed once per burst (small, bounded window), never per sample.

Mapping: a device time ``D`` corresponds to the local time ``L`` solving ``D = L + offset(L)``, i.e.
``L = (D - a + b L_ref) / (1 + b)``. All times are float64 seconds. The estimate can jump a little when a
burst arrives; consumers that need monotonic times clamp them (``MonotonicMapper``).

Clock steps: a device that restarts (or has its clock set) comes back with another offset. A burst whose offset
differs from the fit's prediction by more than its own error bound (``rtt / 2``) plus ``max_step_s`` cannot be
explained by drift or delay: the history is dropped and the fit restarts from that burst (``n_steps_`` counts
them), instead of averaging two clocks for a whole window.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ClockSyncParams:
    window: int = 30  # bursts kept for the offset/drift fit (60 s at LSL's 2 s interval)
    min_points_for_drift: int = 3  # fewer bursts: offset only, drift 0
    min_drift_span_s: float = 10.0  # kept points spanning less local time: offset only, drift 0
    rtt_outlier_factor: float = 4.0  # drop bursts whose best RTT exceeds this x the median best RTT
    max_rtt_s: float = 0.5  # probes slower than this are useless for sub-ms sync
    max_step_s: float = 0.005  # a burst this far (beyond its rtt/2 error bound) off the fit is a clock step


@dataclass(frozen=True)
class ProbeResult:
    t0: float  # local send
    t1: float  # device receive
    t2: float  # device reply
    t3: float  # local receive

    @property
    def rtt(self) -> float:
        return (self.t3 - self.t0) - (self.t2 - self.t1)

    @property
    def offset(self) -> float:
        return ((self.t1 - self.t0) + (self.t2 - self.t3)) / 2.0

    @property
    def local_mid(self) -> float:
        return (self.t0 + self.t3) / 2.0


class ClockSync:
    """Online estimator of ``device clock - local clock`` with linear drift.

    ``add_burst(probes) -> bool`` (True if the burst was used), then ``offset_at(local_t)``,
    ``to_local(device_t)``, ``to_device(local_t)`` (scalars or arrays), ``drift`` (s/s), ``ready``.
    """

    def __init__(self, params: ClockSyncParams | None = None) -> None:
        self.params = params or ClockSyncParams()
        self._points: deque[tuple[float, float, float]] = deque(maxlen=self.params.window)  # (L, offset, rtt)
        self.a_ = 0.0
        self.b_ = 0.0
        self.ref_ = 0.0
        self.n_bursts_ = 0
        self.n_rejected_ = 0
        self.n_steps_ = 0
        self.last_rtt_ = float("nan")

    @property
    def ready(self) -> bool:
        return len(self._points) > 0

    @property
    def offset(self) -> float:
        """Offset at the newest burst, seconds (device - local)."""
        return self.offset_at(self._points[-1][0]) if self._points else float("nan")

    @property
    def last_point(self) -> tuple[float, float, float] | None:
        """(local time, offset, rtt) of the newest kept burst, or None."""
        return self._points[-1] if self._points else None

    @property
    def drift(self) -> float:
        return self.b_

    def add_probe_times(self, probes: list[tuple[float, float, float, float]]) -> bool:
        return self.add_burst([ProbeResult(*p) for p in probes])

    def add_burst(self, probes: list[ProbeResult]) -> bool:
        good = [p for p in probes if 0.0 <= p.rtt <= self.params.max_rtt_s and np.isfinite(p.offset)]
        if not good:
            self.n_rejected_ += 1
            return False
        best = min(good, key=lambda p: p.rtt)
        if len(self._points) >= 3:
            typical = float(np.median([r for _, _, r in self._points]))
            if best.rtt > self.params.rtt_outlier_factor * max(typical, 1e-5):
                self.n_rejected_ += 1
                return False
        if self._points and best.local_mid <= self._points[-1][0]:
            self.n_rejected_ += 1  # out of order
            return False
        if self._points and abs(best.offset - float(self.offset_at(best.local_mid))) \
                > best.rtt / 2 + self.params.max_step_s:
            self._points.clear()  # the device clock stepped: the old points describe another clock
            self.n_steps_ += 1
        self._points.append((best.local_mid, best.offset, best.rtt))
        self.last_rtt_ = best.rtt
        self.n_bursts_ += 1
        self._fit()
        return True

    def _fit(self) -> None:
        pts = np.asarray(self._points)
        local, off = pts[:, 0], pts[:, 1]
        self.ref_ = float(local[-1])
        span = float(np.ptp(local))
        if len(pts) < self.params.min_points_for_drift or span <= 0 or span < self.params.min_drift_span_s:
            self.a_, self.b_ = float(off[-1]), 0.0  # offset only (newest point) until drift is observable
            return
        x = local - self.ref_
        b, a = np.polyfit(x, off, 1)
        self.a_, self.b_ = float(a), float(b)

    def offset_at(self, local_t):
        """Estimated device - local offset at local time ``local_t`` (seconds)."""
        return self.a_ + self.b_ * (np.asarray(local_t, dtype=np.float64) - self.ref_)

    def to_local(self, device_t):
        """Local time of device time ``device_t`` (scalar or array, seconds)."""
        d = np.asarray(device_t, dtype=np.float64)
        out = (d - self.a_ + self.b_ * self.ref_) / (1.0 + self.b_)
        return float(out) if out.ndim == 0 else out

    def to_device(self, local_t):
        out = np.asarray(local_t, dtype=np.float64) + self.offset_at(local_t)
        return float(out) if out.ndim == 0 else out

    def snapshot(self) -> dict:
        return {"ready": self.ready, "offset_s": float(self.offset) if self.ready else None,
                "drift_ppm": self.b_ * 1e6, "bursts": self.n_bursts_, "rejected": self.n_rejected_,
                "steps": self.n_steps_, "rtt_s": None if np.isnan(self.last_rtt_) else self.last_rtt_}


class MonotonicMapper:
    """Maps device times to local times through a ClockSync and never lets the mapped time go backwards."""

    def __init__(self, sync: ClockSync) -> None:
        self.sync = sync
        self._last = -np.inf

    def __call__(self, device_t):
        local = np.atleast_1d(np.asarray(self.sync.to_local(device_t), dtype=np.float64))
        local = np.maximum.accumulate(np.maximum(local, self._last))
        self._last = float(local[-1])
        return local
