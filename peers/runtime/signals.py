"""SIGINT/SIGTERM as an event (:class:`Shutdown`), so a peer stops cleanly.
"""

from __future__ import annotations

import signal
import threading
from typing import Any


class Shutdown:
    """SIGINT/SIGTERM -> ``event``; restores the previous handlers on exit. Main thread only."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self._previous: dict[int, Any] = {}
        self.signal: int | None = None
        self._also: list[threading.Event] = []

    def also_set(self, event: threading.Event) -> None:
        """Set ``event`` too on a signal (a loop that sleeps on its own event wakes at once)."""
        self._also.append(event)
        if self.event.is_set():
            event.set()

    def _handle(self, signum, _frame) -> None:
        self.signal = signum
        self.event.set()
        for event in self._also:
            event.set()

    def __enter__(self) -> Shutdown:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *_exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    @property
    def requested(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self.event.wait(timeout)
