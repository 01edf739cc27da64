"""Real Zenoh on loopback for the tests and the benchmarks: free ports, a router subprocess, client/peer sessions.

Everything uses explicit ``tcp/127.0.0.1:PORT`` endpoints and multicast scouting OFF. The process and port
helpers are :mod:`peers.runtime.supervision`'s (the demo and the bench use the same ones), under the names the
tests and benchmarks use:

- ``free_port() -> int``, ``wait_port(port, timeout)``, ``wait_for(predicate, timeout, what=...)``,
  ``wait_present(session, names, timeout)`` (devices' liveliness tokens), ``loopback_flags(endpoint, mode)``.
- ``Router(port=None)``: context manager running ``gazegrasp router`` as a subprocess; ``.endpoint``.
- ``session_options(endpoint, mode="peer")``: the :class:`peers.runtime.session.ZenohOptions` of a loopback test
  session.
- ``open_test_session(endpoint, mode="peer")``: a zenoh session connected to the router.
- ``spawn_peer(command, *args, endpoint=...)``: ``gazegrasp <command> ...`` as a subprocess (Popen), with
  the loopback flags added; ``stop_peer(proc, sig)`` sends a signal and waits (a peer that does not exit within
  the timeout is killed and fails the test).

Tests wait on conditions, never on the clock ("sleep until routes settle" is what these replace):

- ``matched_publisher(session, key, timeout, **options)``: a publisher that has a matching subscriber (the
  route to it exists, so a put now is delivered).
- ``HealthWatch(session, keys)``: the latest health message of each device; ``.wait(device, predicate)`` until
  a message's counters satisfy ``predicate``; ``.wait_counts(device, {"received.emg": 10})`` (at least these);
  ``.forget(device)`` after a restart. ``wait_absent(session, name)``: until a device's token is gone.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
from collections.abc import Callable, Mapping

import zenoh

from edge import wire
from edge.keys import Keys
from peers.runtime.session import ZenohOptions
from peers.runtime.supervision import (
    free_port,
    loopback_flags,
    peer_env,
    present,
    spawn,
    stop_process,
    wait_for,
    wait_port,
    wait_present,
)

__all__ = ["PEER_ENV", "HealthWatch", "Router", "free_port", "loopback_flags", "matched_publisher", "open_test_session",
           "session_options", "spawn_peer", "stop_peer", "wait_absent", "wait_for", "wait_port", "wait_present"]

PEER_ENV = peer_env({"RUST_LOG": os.environ.get("RUST_LOG", "error")})


class Router:
    def __init__(self, port: int | None = None) -> None:
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None

    def start(self) -> Router:
        self.proc = spawn(["router", "-l", self.endpoint, "--no-multicast-scouting", "--json"], env=PEER_ENV)
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"router failed: {self.proc.stderr.read()}")
        self.info = json.loads(line)
        wait_port(self.port)
        return self

    def stop(self) -> int:
        return stop_peer(self.proc) if self.proc else 0

    def __enter__(self) -> Router:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()


def session_options(endpoint: str, mode: str = "peer") -> ZenohOptions:
    """Connect to ``endpoint``; a peer also listens on a free loopback port; multicast scouting off."""
    return ZenohOptions.loopback(endpoint, mode)


def open_test_session(endpoint: str, mode: str = "peer") -> zenoh.Session:
    return zenoh.open(session_options(endpoint, mode).to_config())


def spawn_peer(command: str, *args: str, endpoint: str, mode: str = "peer", stdout=subprocess.PIPE,
               stderr=subprocess.PIPE) -> subprocess.Popen:
    return spawn([command, *loopback_flags(endpoint, mode), *args], env=PEER_ENV, stdout=stdout, stderr=stderr)


def stop_peer(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
    if not stop_process(proc, sig, timeout, grace=0):
        raise AssertionError(f"{proc.args[3:5]} did not exit within {timeout} s of signal {sig}")
    return proc.returncode


def wait_absent(session: zenoh.Session, name: str, timeout: float = 15.0, keys: Keys | None = None) -> None:
    """Until device ``name``'s liveliness token is gone (it left, or its link to the router closed)."""
    wait_for(lambda: name not in present(session, keys), timeout, what=f"{name} gone")


def matched_publisher(session: zenoh.Session, key: str, timeout: float = 15.0, **options) -> zenoh.Publisher:
    """``session.declare_publisher(key, **options)`` once a subscriber matches it (``TimeoutError`` otherwise)."""
    pub = session.declare_publisher(key, **options)
    wait_for(lambda: pub.matching_status.matching, timeout, what=f"a subscriber of {key}")
    return pub


class HealthWatch:
    """Every device's latest health message as ``session`` sees it (subscribed to ``keys.health_all``)."""

    def __init__(self, session: zenoh.Session, keys: Keys | None = None) -> None:
        self.keys = keys or Keys()
        self.lock = threading.Lock()
        self.latest: dict[str, wire.Health] = {}
        self.sub = session.declare_subscriber(self.keys.health_all, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        msg = wire.decode_health(sample.payload.to_bytes())
        with self.lock:
            self.latest[msg.device] = msg

    def counters(self, device: str) -> dict[str, int]:
        with self.lock:
            msg = self.latest.get(device)
        return dict(msg.counters) if msg is not None else {}

    def wait(self, device: str, predicate: Callable[[dict[str, int]], bool], timeout: float = 30.0,
             what: str = "") -> dict[str, int]:
        """The counters of ``device``'s latest health message once they satisfy ``predicate``."""
        def ok():
            c = self.counters(device)
            return c if device in self.latest and predicate(c) else None
        return wait_for(ok, timeout, what=what or f"health of {device}")

    def wait_counts(self, device: str, at_least: Mapping[str, int], timeout: float = 30.0) -> dict[str, int]:
        """Wait until ``device``'s counters reach ``at_least`` (name -> minimum)."""
        return self.wait(device, lambda c: all(c.get(k, 0) >= n for k, n in at_least.items()), timeout,
                         what=f"{device} counters >= {dict(at_least)}")

    def forget(self, device: str) -> None:
        """Drop ``device``'s latest message (it restarted: wait for the new instance's)."""
        with self.lock:
            self.latest.pop(device, None)

    def close(self) -> None:
        self.sub.undeclare()

    def __enter__(self) -> HealthWatch:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()
