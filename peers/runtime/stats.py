"""Per-stream counters and rates of what a peer received (:class:`StreamStats`; thread-safe).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

now = time.monotonic


def rejection_reason(detail: str) -> str:
    """The short reason of an :class:`edge.wire.WireError` text (``"emg: malformed msgpack (...)"`` ->
    ``malformed``): ``oversize``, ``malformed``, ``version``, ``kind``, ``invalid`` (a field out of range, of
    the wrong type or shape, or not finite)."""
    head, _, rest = detail.partition(": ")
    if "." not in head and rest:
        if rest.startswith(("payload of", "payload must be bytes")):
            return "oversize" if rest.startswith("payload of") else "malformed"
        if rest.startswith(("malformed msgpack", "payload must be a msgpack map")):
            return "malformed"
        if rest.startswith("unsupported wire version"):
            return "version"
        if rest.startswith("message kind is"):
            return "kind"
    return "invalid"


class StreamStats:
    """Per-stream counters and rates (messages/s and samples/s over the last ``window_s``)."""

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._lock = threading.Lock()
        self._s: dict[str, dict[str, Any]] = {}
        self._times: dict[str, deque] = {}
        self.counters: dict[str, int] = {}  # free counters (e.g. "sent.emg", "dropped.emg")

    def _stream(self, stream: str) -> dict[str, Any]:
        s = self._s.get(stream)
        if s is None:
            s = self._s[stream] = {"sent": 0, "received": 0, "rejected": 0, "rejected_by": {},
                                   "handler_errors": 0, "gaps": 0, "missing": 0, "bytes": 0, "samples": 0,
                                   "last_seq": None, "last_error": "", "last_t": None}
            self._times[stream] = deque()
        return s

    def sent(self, stream: str, nbytes: int = 0, samples: int = 1) -> None:
        """A message this peer published (counted and included in the stream's rate)."""
        self.received(stream, nbytes, samples, _field="sent")

    def received(self, stream: str, nbytes: int = 0, samples: int = 1, seq: int | None = None,
                 t: float | None = None, _field: str = "received") -> None:
        with self._lock:
            s = self._stream(stream)
            s[_field] += 1
            s["bytes"] += nbytes
            s["samples"] += samples
            if seq is not None:
                last = s["last_seq"]
                if last is not None and seq != last + 1:
                    s["gaps"] += 1
                    if seq > last + 1:
                        s["missing"] += seq - last - 1
                s["last_seq"] = seq
            if t is not None:
                s["last_t"] = t
            times = self._times[stream]
            tnow = now()
            times.append((tnow, samples))
            while times and times[0][0] < tnow - self.window_s:
                times.popleft()

    def rejected(self, stream: str, detail: str, reason: str | None = None) -> None:
        """A message of ``stream`` refused: counted in total and under ``reason`` (a short name, e.g.
        ``malformed``; default: the one :func:`rejection_reason` reads from a wire error text), ``detail`` kept
        as the stream's last error."""
        reason = reason or rejection_reason(detail)
        with self._lock:
            s = self._stream(stream)
            s["rejected"] += 1
            s["rejected_by"][reason] = s["rejected_by"].get(reason, 0) + 1
            s["last_error"] = detail[:200]

    def handler_error(self, stream: str, detail: str) -> None:
        """This peer's own code failed on a valid message of ``stream`` (a bug, not bad input): counted apart."""
        with self._lock:
            s = self._stream(stream)
            s["handler_errors"] += 1
            s["last_error"] = detail[:200]

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] = self.counters.get(name, 0) + n

    def rates(self) -> dict[str, dict[str, float]]:
        with self._lock:
            tnow = now()
            out = {}
            for stream, times in self._times.items():
                while times and times[0][0] < tnow - self.window_s:
                    times.popleft()
                out[stream] = {"msg_hz": len(times) / self.window_s,
                               "sample_hz": sum(n for _, n in times) / self.window_s}
            return out

    def snapshot(self) -> dict[str, Any]:
        rates = self.rates()
        with self._lock:
            return {"streams": {k: {**v, "rejected_by": dict(v["rejected_by"]), **rates.get(k, {})}
                                for k, v in self._s.items()},
                    "counters": dict(self.counters)}

    def totals(self) -> dict[str, int]:
        """Rejected and handler-error counts summed over the streams (for summaries)."""
        with self._lock:
            return {"rejected": sum(s["rejected"] for s in self._s.values()),
                    "handler_errors": sum(s["handler_errors"] for s in self._s.values())}

    def health_fields(self) -> tuple[dict[str, int], dict[str, float]]:
        """Health counters (``received.S``, ``rejected.S`` (total), ``rejected_by.S.REASON``,
        ``handler_errors.S``, ``gaps.S``, ... where non-zero) and rates (``S``: messages/s)."""
        snap = self.snapshot()
        counters = dict(snap["counters"])
        rates = {}
        for stream, s in snap["streams"].items():
            for name in ("sent", "received", "rejected", "handler_errors", "gaps", "missing"):
                if s[name]:
                    counters[f"{name}.{stream}"] = int(s[name])
            for reason, n in s["rejected_by"].items():
                counters[f"rejected_by.{stream}.{reason}"] = int(n)
            rates[stream] = float(s["msg_hz"])
        return counters, rates
