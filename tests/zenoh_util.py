"""Helpers for tests that need real Zenoh: free loopback ports, a router subprocess, client/peer sessions.

Everything uses explicit ``tcp/127.0.0.1:PORT`` endpoints and multicast scouting OFF.

- ``free_port() -> int``
- ``Router(port=None)``: context manager running ``gazegrasp router`` as a subprocess; ``.endpoint``.
- ``session_options(endpoint, mode="peer")``: the :class:`peers.session.ZenohOptions` of a loopback test session.
- ``open_test_session(endpoint, mode="peer")``: a zenoh session connected to the router.
- ``spawn_peer(command, *args, endpoint=...)``: ``gazegrasp <command> ...`` as a subprocess (Popen), with
  the loopback flags added; ``stop_peer(proc, sig)`` sends a signal and waits.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import zenoh

from peers.session import ZenohOptions

PEER_ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "RUST_LOG": os.environ.get("RUST_LOG", "error")}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.02)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port} after {timeout} s")


def loopback_flags(endpoint: str, mode: str = "peer") -> list[str]:
    flags = ["-m", mode, "-e", endpoint, "--no-multicast-scouting"]
    if mode == "peer":
        flags += ["-l", "tcp/127.0.0.1:0"]
    return flags


class Router:
    def __init__(self, port: int | None = None) -> None:
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None

    def start(self) -> Router:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "peers.cli", "router", "-l", self.endpoint, "--no-multicast-scouting", "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=PEER_ENV)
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
    cmd = [sys.executable, "-m", "peers.cli", command, *loopback_flags(endpoint, mode), *args]
    return subprocess.Popen(cmd, stdout=stdout, stderr=stderr, text=True, env=PEER_ENV)


def stop_peer(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise AssertionError(f"{proc.args[3:5]} did not exit within {timeout} s of signal {sig}") from None
    return proc.returncode


def wait_for(predicate, timeout: float = 10.0, interval: float = 0.02, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
