"""Device clocks over Zenoh: :func:`serve_clock` answers probes, :class:`ClockClient` probes a device in LSL-style
bursts and feeds an :class:`edge.clock_sync.ClockSync`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh

from edge import wire
from edge.clock_sync import ClockSync, ProbeResult
from peers.runtime.stats import StreamStats

LOG = logging.getLogger(__name__)
now = time.monotonic


def serve_clock(session: zenoh.Session, key: str, clock: Callable[[], float],
                stats: StreamStats | None = None) -> zenoh.Queryable:
    """Queryable answering ClockProbe with ClockReply(t1=receive, t2=reply) on the device ``clock``."""

    def on_query(query: zenoh.Query) -> None:
        t1 = clock()
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            probe = wire.decode_clock_probe(payload)
        except wire.WireError as exc:
            if stats:
                stats.rejected("clock", str(exc))
            query.reply_err(str(exc).encode())
            return
        if stats:
            stats.received("clock", len(payload))
        query.reply(key, wire.encode_clock_reply(wire.ClockReply(probe.id, probe.t0, t1, clock())))

    return session.declare_queryable(key, on_query)


class ClockClient:
    """Probes ``key`` (a device's clock queryable) in bursts and feeds a ClockSync, on a daemon thread.

    ``sync.ready`` turns True on the first good probe (a provisional estimate, see ``run_burst``); ``settled``
    once a whole burst's best probe was used. A session's first query is often slow and lopsided (we measured
    first-probe errors of 1-60 ms on a loaded host, then 0.1 ms), so consumers that write mapped times for good
    (the recorder) wait for ``settled``.

    While no queryable matches ``key`` (the device is not up; Zenoh's matching status of a querier on it), the
    thread does not probe: it waits for one to appear and probes at once (sooner than a poll would), with a
    probe every ``unmatched_interval_s`` as a fallback in case the matching status is not reported."""

    def __init__(self, session: zenoh.Session, key: str, sync: ClockSync | None = None, interval_s: float = 2.0,
                 burst: int = 8, spacing_s: float = 0.064, timeout_s: float = 0.5,
                 stats: StreamStats | None = None, stream: str = "clock") -> None:
        self.session, self.key = session, key
        self.sync = sync or ClockSync()
        self.interval_s, self.burst, self.spacing_s, self.timeout_s = interval_s, burst, spacing_s, timeout_s
        self.stats, self.stream = stats, stream
        self.unsynced_interval_s = 0.05  # until the first burst: samples wait for it
        self.unmatched_interval_s = 1.0  # no clock queryable matches: probe this seldom (woken when one appears)
        self.settled = False
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()  # set by stop() and resync(): probe now
        self._next_id = 0
        self._thread = threading.Thread(target=self._run, name=f"clock-{key}", daemon=True)
        self._querier = self._matching = None

    def start(self) -> ClockClient:
        try:  # probing nobody 20 times a second costs a round trip to the router each: wait for a match instead
            self._querier = self.session.declare_querier(self.key)
            self._matching = self._querier.declare_matching_listener(self._on_matching)
        except Exception as exc:  # no matching status (an older Zenoh): probe on the intervals alone
            LOG.debug(f"clock {self.key}: no matching status ({exc!r})")
            self._querier = self._matching = None
        self._thread.start()
        return self

    def _on_matching(self, status) -> None:
        if status.matching:
            self._wake.set()  # the device's clock appeared: probe now

    def _nobody_answers(self) -> bool:
        """True when the session knows that no queryable matches the key (False if it cannot tell)."""
        try:
            return self._querier is not None and not self._querier.matching_status.matching
        except Exception:  # session closing
            return False

    def probe(self) -> ProbeResult | None:
        """One probe (blocking, ≤ timeout). None if the device did not answer validly."""
        self._next_id += 1
        t0 = now()
        try:
            replies = self.session.get(self.key, payload=wire.encode_clock_probe(wire.ClockProbe(self._next_id, t0)),
                                       timeout=self.timeout_s)
            for reply in replies:
                t3 = now()
                if reply.ok is None:
                    continue
                msg = wire.decode_clock_reply(reply.ok.payload.to_bytes())
                if msg.id == self._next_id and msg.t0 == t0:
                    return ProbeResult(t0, msg.t1, msg.t2, t3)
        except wire.WireError as exc:
            if self.stats:
                self.stats.rejected(self.stream, str(exc))
        except Exception as exc:  # session closed while probing
            if not self._stop.is_set():
                LOG.warning(f"clock probe {self.key}: {exc!r}")
        return None

    def run_burst(self) -> bool:
        """One burst of probes. While unsynced, the first good probe is used at once (error <= its rtt / 2,
        ~0.1 ms on a LAN): samples held for the first sync then wait one round trip, not a whole burst."""
        probes = []
        used_first = False
        for i in range(self.burst):
            if self._stop.is_set():
                return False
            p = self.probe()
            if p is None:
                break  # device absent or not answering: don't spend the burst on timeouts
            probes.append(p)
            if i == 0 and not self.sync.ready:
                with self.lock:
                    used_first = self.sync.add_burst([p])
            if i + 1 < self.burst:
                self._stop.wait(self.spacing_s)
        rest = probes[1:] if used_first else probes
        with self.lock:
            used_rest = self.sync.add_burst(rest) if rest else False
            self.settled = self.settled or used_rest
        return used_rest or used_first

    def resync(self) -> None:
        """Forget the estimate (the device restarted: its clock may have stepped) and probe at once; until the
        next burst ``sync.ready`` is False, so consumers hold the device's samples instead of mis-mapping them."""
        with self.lock:
            self.sync = ClockSync(self.sync.params)
            self.settled = False
        self._wake.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            started = now()
            self.run_burst()
            interval = self.interval_s if self.sync.ready else min(self.interval_s, self.unsynced_interval_s)
            self._wake.wait(max(0.0, interval - (now() - started)))
            self._wake.clear()
            if not self._stop.is_set() and self._nobody_answers():  # wait for a match (set by _on_matching)
                self._wake.wait(max(self.interval_s, self.unmatched_interval_s) - (now() - started))
                self._wake.clear()

    def to_local(self, device_t):
        with self.lock:
            return self.sync.to_local(device_t)

    def snapshot(self) -> dict:
        with self.lock:
            return self.sync.snapshot()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=3.0)
        for entity in (self._matching, self._querier):
            try:
                if entity is not None:
                    entity.undeclare()
            except Exception:  # session already closed
                pass
