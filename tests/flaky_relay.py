"""A loopback TCP relay that behaves like a bad Wi-Fi link (the kernel here has no netem).

``FlakyRelay(upstream_port)`` listens on a free loopback port and forwards every connection to
``127.0.0.1:upstream_port`` byte for byte (TLS passes through untouched). A chaos thread stalls forwarding in
both directions for a random 50–500 ms (``stall_ms``) every ``gap_s`` seconds (random in the range): while
stalled nothing is forwarded (bytes wait, as on a link whose radio is deaf; TCP back-pressure builds up), then
everything waiting goes through. With ``drop_prob`` a stall ends by dropping every connection instead (both
sockets closed: the device's session sees its link die and reconnects through the relay). ``stalls`` and
``drops`` log what happened, on the shared monotonic clock.
"""

from __future__ import annotations

import random
import socket
import threading
import time

from peers.runtime.loopback import free_port


class FlakyRelay:
    def __init__(self, upstream_port: int, *, seed: int = 0, stall_ms: tuple[float, float] = (50.0, 500.0),
                 gap_s: tuple[float, float] = (0.4, 1.2), drop_prob: float = 0.0, start_after_s: float = 0.0) -> None:
        self.upstream_port = upstream_port
        self.port = free_port()
        self.rng = random.Random(seed)
        self.stall_ms, self.gap_s, self.drop_prob, self.start_after_s = stall_ms, gap_s, drop_prob, start_after_s
        self.stalls: list[tuple[float, float]] = []  # (start, end), time.monotonic()
        self.drops: list[float] = []
        self.connections = 0
        self._flowing = threading.Event()
        self._flowing.set()
        self._stop = threading.Event()
        self._chaos_on = threading.Event()
        self._conns: list[tuple[socket.socket, socket.socket]] = []
        self._lock = threading.Lock()
        self._server = socket.create_server(("127.0.0.1", self.port))
        self._threads = [threading.Thread(target=self._accept, daemon=True),
                         threading.Thread(target=self._chaos, daemon=True)]

    @property
    def endpoint(self) -> str:
        return f"127.0.0.1:{self.port}"

    def start(self, chaos: bool = True) -> FlakyRelay:
        for t in self._threads:
            t.start()
        if chaos:
            self._chaos_on.set()
        return self

    def chaos(self, on: bool) -> None:
        """Start/stop stalling and dropping (a stall under way finishes)."""
        (self._chaos_on.set if on else self._chaos_on.clear)()

    def _accept(self) -> None:
        self._server.settimeout(0.2)
        while not self._stop.is_set():
            try:
                down, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                up = socket.create_connection(("127.0.0.1", self.upstream_port), timeout=5)
            except OSError:
                down.close()
                continue
            for s in (down, up):
                s.settimeout(None)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._conns.append((down, up))
                self.connections += 1
            for src, dst in ((down, up), (up, down)):
                threading.Thread(target=self._pump, args=(src, dst), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while True:
                data = src.recv(65536)
                if not data:
                    break
                self._flowing.wait()  # stalled: hold the bytes
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def _chaos(self) -> None:
        if self._stop.wait(self.start_after_s):
            return
        while not self._stop.is_set():
            if self._stop.wait(self.rng.uniform(*self.gap_s)):
                return
            if not self._chaos_on.is_set():
                continue
            duration = self.rng.uniform(*self.stall_ms) / 1e3
            drop = self.rng.random() < self.drop_prob
            t0 = time.monotonic()
            self._flowing.clear()
            self._stop.wait(duration)
            if drop:
                self.drop_all()
            self._flowing.set()
            self.stalls.append((t0, time.monotonic()))

    def drop_all(self) -> None:
        """Close every relayed connection now (the link dies)."""
        with self._lock:
            conns, self._conns = self._conns, []
            self.drops.append(time.monotonic())
        for pair in conns:
            for s in pair:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                s.close()

    def close(self) -> None:
        self._stop.set()
        self._flowing.set()
        self._server.close()
        self.drop_all()
        for t in self._threads:
            t.join(timeout=2)
