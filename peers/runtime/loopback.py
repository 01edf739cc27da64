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
"""

from __future__ import annotations

import json
import os
import signal
import subprocess

import zenoh

from peers.runtime.session import ZenohOptions
from peers.runtime.supervision import (
    free_port,
    loopback_flags,
    peer_env,
    spawn,
    stop_process,
    wait_for,
    wait_port,
    wait_present,
)

__all__ = ["PEER_ENV", "Router", "free_port", "loopback_flags", "open_test_session", "session_options", "spawn_peer",
           "stop_peer", "wait_for", "wait_port", "wait_present"]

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
