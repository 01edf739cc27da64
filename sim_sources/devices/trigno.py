"""A Delsys Trigno Control Utility simulator speaking its TCP SDK protocol over loopback (a test fixture).

Command port: greeting ``Delsys Trigno System Digital Protocol Version 3.6.0`` + CR LF CR LF on connect;
commands end in CR LF CR LF; ``RATE?`` -> ``1925.926``, ``START`` / ``STOP`` -> ``OK``, others ->
``INVALID COMMAND``. EMG port: after START, 16 little-endian float32 per sample, volts, at ``fs``; sample
``k`` (of this START) is "captured" at ``t_start + k / fs`` (this process's monotonic clock) and sent once
captured, every ``send_period_s``, the bytes of each send cut at a random point into two writes (a reader
must reassemble samples across TCP reads).

``value(k)`` -> (16,) float32: the deterministic sample values (``expected(k)`` for tests). Faults:
``corrupt[k] = row`` replaces sample k's 16 values (NaN, out of range); ``truncate_after(k)`` closes the
EMG connection in the middle of sample k; ``stray_bytes`` are sent once before the next block (the framing
shifts); ``kill()`` closes every socket (connections refused until
``revive()``).
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

TERM = b"\r\n\r\n"
GREETING = b"Delsys Trigno System Digital Protocol Version 3.6.0 " + TERM


def value(k: np.ndarray | int) -> np.ndarray:
    """Sample values (volts, float32): a slow ramp per sensor, distinct per sensor, exact in float32."""
    k = np.atleast_1d(np.asarray(k, dtype=np.int64))
    ch = np.arange(16)
    v = ((k[:, None] % 2001) - 1000 + 10 * ch[None, :]) * 1e-5  # whole 10 µV steps: 0 is exactly 0
    return v.astype("<f4")


class TrignoSimulator:
    def __init__(self, cmd_port: int, emg_port: int, fs: float = 1925.926, send_period_s: float = 0.005,
                 seed: int = 0) -> None:
        self.cmd_port, self.emg_port, self.fs = cmd_port, emg_port, fs
        self.send_period_s = send_period_s
        self.rng = np.random.default_rng(seed)
        self.corrupt: dict[int, np.ndarray] = {}
        self._truncate_at: int | None = None
        self.stray_bytes = b""  # sent once before the next block (shifts the framing)
        self.t_start: float | None = None  # monotonic time of sample 0 of the current START
        self.starts: list[float] = []
        self.sent = 0  # samples sent since the current START
        self.commands: list[str] = []
        self.send_log: list[tuple[int, int, float]] = []  # (START number, last sample k, monotonic s before send)
        self._stop = threading.Event()
        self._alive = threading.Event()
        self._streaming = threading.Event()
        self._lock = threading.Lock()
        self._sockets: list[socket.socket] = []
        self._data_conn: socket.socket | None = None
        self._threads: list[threading.Thread] = []

    # lifecycle -------------------------------------------------------------------------------------------
    def start(self) -> TrignoSimulator:
        self.revive()
        t = threading.Thread(target=self._stream_loop, daemon=True)
        t.start()
        self._threads.append(t)
        return self

    def _listen(self, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
        s.listen(4)
        return s

    def revive(self) -> None:
        """(Re)open the listening ports (after kill())."""
        self._alive.set()
        cmd_l, emg_l = self._listen(self.cmd_port), self._listen(self.emg_port)
        with self._lock:
            self._sockets += [cmd_l, emg_l]
        for target, lsock in ((self._cmd_accept, cmd_l), (self._emg_accept, emg_l)):
            t = threading.Thread(target=target, args=(lsock,), daemon=True)
            t.start()
            self._threads.append(t)

    def kill(self) -> None:
        """The TCU disappears: every connection and listening socket closed."""
        self._alive.clear()
        self._streaming.clear()
        with self._lock:
            socks, self._sockets, self._data_conn = self._sockets, [], None
        for s in socks:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()

    def close(self) -> None:
        self._stop.set()
        self.kill()

    def __enter__(self) -> TrignoSimulator:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.close()

    def truncate_after(self, k: int) -> None:
        self._truncate_at = k

    # servers ---------------------------------------------------------------------------------------------
    def _cmd_accept(self, lsock: socket.socket) -> None:
        while self._alive.is_set():
            try:
                conn, _ = lsock.accept()
            except OSError:
                return
            with self._lock:
                self._sockets.append(conn)
            threading.Thread(target=self._cmd_serve, args=(conn,), daemon=True).start()

    def _cmd_serve(self, conn: socket.socket) -> None:
        try:
            conn.sendall(GREETING)
            buf = b""
            while True:
                part = conn.recv(1024)
                if not part:
                    return
                buf += part
                while TERM in buf:
                    line, buf = buf.split(TERM, 1)
                    cmd = line.decode("ascii", "replace").strip().upper()
                    self.commands.append(cmd)
                    if cmd == "RATE?":
                        conn.sendall(f"{self.fs:.3f}".encode() + TERM)
                    elif cmd == "START":
                        with self._lock:
                            self.sent = 0
                            self.t_start = time.monotonic()
                            self.starts.append(self.t_start)
                        self._streaming.set()
                        conn.sendall(b"OK" + TERM)
                    elif cmd == "STOP":
                        self._streaming.clear()
                        conn.sendall(b"OK" + TERM)
                    else:
                        conn.sendall(b"INVALID COMMAND" + TERM)
        except OSError:
            return

    def _emg_accept(self, lsock: socket.socket) -> None:
        while self._alive.is_set():
            try:
                conn, _ = lsock.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._sockets.append(conn)
                self._data_conn = conn

    def _stream_loop(self) -> None:
        while not self._stop.is_set():
            time.sleep(self.send_period_s)
            if not self._streaming.is_set():
                continue
            with self._lock:
                conn, t_start, k0 = self._data_conn, self.t_start, self.sent
            if conn is None or t_start is None:
                continue
            due = int((time.monotonic() - t_start) * self.fs) + 1  # samples captured by now
            if due <= k0:
                continue
            k = np.arange(k0, due)
            rows = value(k)
            for i, kk in enumerate(k):
                if int(kk) in self.corrupt:
                    rows[i] = self.corrupt[int(kk)]
            data = rows.tobytes()
            trunc = self._truncate_at
            try:
                if trunc is not None and k0 <= trunc < due:
                    conn.sendall(data[: (trunc - k0) * 64 + 30])  # stops 30 bytes into sample trunc
                    self._truncate_at = None
                    self._streaming.clear()
                    conn.shutdown(socket.SHUT_RDWR)
                    conn.close()
                    with self._lock:
                        self._data_conn = None
                        self.sent = trunc
                    continue
                if self.stray_bytes:
                    data, self.stray_bytes = self.stray_bytes + data, b""
                cut = int(self.rng.integers(0, len(data) + 1))
                self.send_log.append((len(self.starts) - 1, int(k[-1]), time.monotonic()))
                conn.sendall(data[:cut])
                conn.sendall(data[cut:])
            except OSError:
                with self._lock:
                    self._data_conn = None
                continue
            with self._lock:
                self.sent = due

    def expected_times(self, start_index: int, k: np.ndarray) -> np.ndarray:
        """Capture times (monotonic s) of samples ``k`` of the ``start_index``-th START."""
        return self.starts[start_index] + np.asarray(k) / self.fs
