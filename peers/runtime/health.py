"""A peer's presence (its liveliness token, :func:`declare_presence`) and its 1 Hz health messages
(:class:`HealthReporter`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh

from edge import wire
from edge.keys import Keys
from peers.runtime.stats import StreamStats

LOG = logging.getLogger(__name__)
now = time.monotonic


def declare_presence(session: zenoh.Session, keys: Keys, device: str) -> zenoh.LivelinessToken:
    return session.liveliness().declare_token(keys.alive(device))


class HealthReporter:
    """Publishes the peer's Health (counters and rates from ``stats``) every ``interval_s`` on a thread."""

    def __init__(self, session: zenoh.Session, keys: Keys, device: str, stats: StreamStats,
                 interval_s: float = 1.0, status: Callable[[], tuple[str, str]] | None = None,
                 extra_counters: Callable[[], dict[str, int]] | None = None) -> None:
        self.session, self.device, self.stats, self.interval_s = session, device, stats, interval_s
        self.status, self.extra_counters = status, extra_counters
        self.key = keys.health(device)
        self.started = now()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"health-{device}", daemon=True)

    def start(self) -> HealthReporter:
        self._thread.start()
        return self

    def message(self) -> wire.Health:
        counters, rates = self.stats.health_fields()
        if self.extra_counters is not None:
            counters.update(self.extra_counters())
        status, text = self.status() if self.status else ("ok", "")
        return wire.Health(self.device, now(), now() - self.started, status, counters, rates, text)

    def publish(self) -> None:
        try:
            self.session.put(self.key, wire.encode_health(self.message()))
        except Exception as exc:  # session closing: not fatal
            LOG.warning(f"health publish failed: {exc!r}")

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.publish()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
