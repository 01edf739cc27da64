"""Watch a real ``gazegrasp armband --driver ...`` peer from a test: its EMG chunks, presence, health, clock.

``ArmbandWatch(endpoint)`` (context manager) subscribes to ``P/U/armband/emg`` (decoded chunks with their
receive time), the armband's liveliness token (PUT / DELETE events, with history) and health, and runs a
:class:`peers.runtime.clock.ClockClient` on the armband's clock queryable, as the fusion peer does, so device
times can be mapped onto this process's monotonic clock (``to_local``). ``spawn(*driver_args)`` starts the
peer; ``stop()`` stops it with SIGINT and returns its exit code.
"""

from __future__ import annotations

import os
import tempfile
import threading
import time

import numpy as np
import zenoh

from edge import wire
from edge.keys import Keys
from peers.runtime import loopback
from peers.runtime.clock import ClockClient
from peers.runtime.loopback import open_test_session, spawn_peer, stop_peer, wait_for

KEYS = Keys()
loopback.PEER_ENV["PYTHONPATH"] = os.pathsep.join(
    [os.path.dirname(__file__), loopback.PEER_ENV.get("PYTHONPATH", "")])


class ArmbandWatch:
    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self.chunks: list[wire.EmgChunk] = []
        self.received: list[float] = []  # monotonic receive time per chunk
        self.presence: list[zenoh.SampleKind] = []
        self.health: list[wire.Health] = []
        self.lock = threading.Lock()
        self.proc = None

    def __enter__(self) -> ArmbandWatch:
        self.session = open_test_session(self.endpoint)
        s = self.session
        self._subs = [
            s.declare_subscriber(KEYS.emg, self._on_emg),
            s.declare_subscriber(KEYS.health("armband"), self._on_health),
            s.liveliness().declare_subscriber(KEYS.alive("armband"), lambda smp: self.presence.append(smp.kind),
                                              history=True),
        ]
        self.clock = ClockClient(s, KEYS.clock("armband"), interval_s=0.25, spacing_s=0.01).start()
        return self

    def _on_emg(self, smp) -> None:
        t = time.monotonic()
        chunk = wire.decode_emg(smp.payload.to_bytes())
        with self.lock:
            self.chunks.append(chunk)
            self.received.append(t)

    def _on_health(self, smp) -> None:
        self.health.append(wire.decode_health(smp.payload.to_bytes()))

    def spawn(self, *args: str):
        # stderr to a file, not a pipe nobody reads while the peer runs (liblsl and BrainFlow log there)
        self.stderr = tempfile.TemporaryFile(mode="w+")
        self.proc = spawn_peer("armband", *args, endpoint=self.endpoint, stderr=self.stderr)
        return self.proc

    def peer_stderr(self) -> str:
        self.stderr.seek(0)
        return self.stderr.read()

    def stop(self) -> int:
        code = stop_peer(self.proc)
        assert code == 0, self.peer_stderr()[-3000:]
        return code

    def __exit__(self, *_exc) -> None:
        if self.proc is not None and self.proc.poll() is None:
            stop_peer(self.proc)
        self.clock.stop()
        for sub in self._subs:
            sub.undeclare()
        self.session.close()

    # queries -----------------------------------------------------------------------------------------------
    def n_samples(self) -> int:
        with self.lock:
            return sum(c.n_samples for c in self.chunks)

    def wait_samples(self, n: int, timeout: float = 15.0) -> None:
        try:
            wait_for(lambda: self.n_samples() >= n, timeout, what=f"{n} EMG samples")
        except TimeoutError:
            last = self.health[-1] if self.health else None
            raise AssertionError(f"{self.n_samples()} of {n} EMG samples; last health {last}; peer stderr: "
                                 f"{self.peer_stderr()[-2000:] if self.proc else ''}") from None

    def wait_health(self, predicate, timeout: float = 10.0, first: bool = False) -> wire.Health:
        """The latest (or the first) health message matching ``predicate``, waiting for one."""
        def found():
            return next((h for h in (self.health if first else reversed(self.health)) if predicate(h)), None)
        return wait_for(found, timeout, what="a health message")

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """All received samples (n, C) and their device times (n,), in arrival order."""
        with self.lock:
            chunks = list(self.chunks)
        return np.concatenate([c.samples for c in chunks]), np.concatenate([c.times() for c in chunks])

    def to_local(self, device_t: np.ndarray) -> np.ndarray:
        with self.clock.lock:
            assert self.clock.sync.ready, "the armband's clock was never synced"
            return self.clock.sync.to_local(np.asarray(device_t, np.float64))

    def last_counters(self) -> dict[str, int]:
        return self.health[-1].counters if self.health else {}
