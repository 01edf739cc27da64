"""Delsys Trigno through the Trigno Control Utility's TCP SDK (the paper's and MeganePro's armband).

Protocol (Delsys SDK user guide; pytrigno and LibEMG's Delsys streamer speak the same): the TCU listens on
a command port (50040) and an EMG data port (50041). On connecting to the command port the server sends a
greeting line ("Delsys Trigno System Digital Protocol Version ..."). Commands are ASCII, each ends in
CR LF and a command packet in two CR LF pairs; the answer is a packet the same way (``OK`` for ``START`` /
``STOP``, the value for queries: ``RATE?`` answers the EMG rate, 1925.926 Hz unless upsampling is on). The
EMG port streams, once started, one sample of all 16 sensors after another, each a little-endian float32 in
volts (±11 mV range), with no header and no timestamps: a TCP read may end anywhere, even inside a value,
so the bytes are cut into whole 64-byte samples and the rest is kept for the next read.

Clock: the stream has no timestamps, so the driver clock is this host's monotonic clock and sample ``k`` of
a connection is stamped ``anchor + k / rate`` (:class:`edge.device_stream.GridClock`: the anchor follows
the lower envelope of the arrival times over 10 s, i.e. the least-delayed delivery, so transport jitter
does not reach the timestamps and a crystal that differs a little from the nominal rate is followed).

Bad input: a sample is rejected when a selected value is not finite or beyond ``max_abs_v`` (default
0.05 V, 4.5 x the sensors' range; counted ``rejected_nan`` / ``rejected_range``) or when any of its 16 values
is implausible (also a nonzero magnitude below 1 nV, under any ADC step: ``rejected_garbage``). 32
implausible samples in a row (17 ms) mean the framing is lost (bytes inserted or dropped on the link): the
driver drops the connection and reconnects, so the stream re-aligns on a sample boundary
(``garbage_resyncs``). A headerless float stream cannot prove a sample genuine: a shifted framing whose
values all happen to look plausible would pass; with 16 values per sample that needs all 16 to land in the
plausible range at once. A connection that closes inside a sample counts ``rejected_truncated``.
No data for ``timeout`` s, a closed port or a refused connection: the device is lost (health, presence);
the driver retries every half second and counts ``reconnects``.
"""

from __future__ import annotations

import socket
import time

import numpy as np

from edge.device_stream import Float32Frames, GridClock, parse_channels
from peers.drivers import Option
from peers.drivers._emg_base import DeviceLost, ThreadedEmgDriver

KIND = "armband"
NAME = "trigno"
SUMMARY = "Delsys Trigno via the Trigno Control Utility TCP SDK (16 sensors, volts, ~1926 Hz)"
EXTRA = None
N_SENSORS = 16
DEFAULT_RATE_HZ = 1925.926  # the TCU's EMG rate without upsampling (its RATE? answer)
TERM = b"\r\n\r\n"
TINY_V = 1e-9  # |value| below this but not 0 is no measurement (the sensors' ADC step is ~0.3 µV)
RESYNC_SAMPLES = 32  # this many implausible samples in a row: the framing is lost, re-connect



def _channels(text: str) -> str:
    parse_channels(text, N_SENSORS)  # checked here, so a bad range is a usage error
    return text


OPTIONS = {
    "host": Option("localhost", "host running the Trigno Control Utility"),
    "channels": Option("1-12", "sensors to publish, 1-based (e.g. 1-12 or 1,2,5-8)", _channels),
    "cmd_port": Option(50040, "TCU command port", int),
    "emg_port": Option(50041, "TCU EMG data port", int),
    "timeout": Option(1.0, "seconds without EMG data before the device counts as lost", float),
    "max_abs_v": Option(0.05, "values beyond this many volts are garbage and rejected", float),
}


def create(host: str, channels: str, cmd_port: int, emg_port: int, timeout: float,
           max_abs_v: float) -> TrignoDriver:
    return TrignoDriver(host, parse_channels(channels, N_SENSORS), cmd_port, emg_port, timeout, max_abs_v)


class TrignoDriver(ThreadedEmgDriver):
    """``read()`` -> EmgChunk of the selected sensors (volts), times on this host's monotonic clock."""

    name = "trigno"

    def __init__(self, host: str = "localhost", channels: list[int] | None = None, cmd_port: int = 50040,
                 emg_port: int = 50041, timeout: float = 1.0, max_abs_v: float = 0.05) -> None:
        super().__init__()
        self.host, self.cmd_port, self.emg_port = host, int(cmd_port), int(emg_port)
        self.channels = list(range(12)) if channels is None else list(channels)
        self.timeout, self.max_abs_v = float(timeout), float(max_abs_v)
        self.n_channels = len(self.channels)
        self.banner = ""
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._frames = Float32Frames(N_SENSORS)
        self._grid: GridClock | None = None
        self._k = 0
        self._last_data = 0.0
        self._bad_run = 0

    # protocol ------------------------------------------------------------------------------------------
    def _recv_packet(self, deadline_s: float = 2.0) -> str:
        """One answer packet (up to CR LF CR LF) from the command port."""
        assert self._cmd is not None
        buf = b""
        end = time.monotonic() + deadline_s
        while TERM not in buf:
            if time.monotonic() > end:
                raise DeviceLost(f"no answer on the command port within {deadline_s} s (got {buf[:60]!r})")
            part = self._cmd.recv(1024)
            if not part:
                raise DeviceLost("command port closed")
            buf += part
        return buf.split(TERM, 1)[0].decode("ascii", "replace").strip()

    def command(self, text: str) -> str:
        assert self._cmd is not None
        self._cmd.sendall(text.encode("ascii") + TERM)
        return self._recv_packet()

    def _read_banner(self) -> str:
        """The greeting the TCU sends on connect (a line; some versions end it with two CR LF)."""
        assert self._cmd is not None
        buf = b""
        end = time.monotonic() + 2.0
        while b"\r\n" not in buf and time.monotonic() < end:
            part = self._cmd.recv(1024)
            if not part:
                raise DeviceLost("command port closed before the greeting")
            buf += part
        self._cmd.settimeout(0.1)  # swallow the rest of a two-CR-LF greeting, if any
        try:
            while not buf.endswith(TERM):
                part = self._cmd.recv(1024)
                if not part:
                    break
                buf += part
        except TimeoutError:
            pass
        self._cmd.settimeout(2.0)
        return buf.decode("ascii", "replace").strip()

    def _connect(self) -> None:
        addr = f"{self.host}:{self.cmd_port}"
        try:
            self._cmd = socket.create_connection((self.host, self.cmd_port), timeout=2.0)
            self._cmd.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.banner = self._read_banner()
            if "delsys" not in self.banner.lower():
                self.count("unexpected_greeting")
            self._data = socket.create_connection((self.host, self.emg_port), timeout=2.0)
            rate_answer = self.command("RATE?")
            try:
                rate = float(rate_answer.split()[0])
            except (ValueError, IndexError):
                rate = DEFAULT_RATE_HZ
                self.count("rate_unparsed")
            if not 100.0 <= rate <= 10000.0:
                raise DeviceLost(f"implausible EMG rate {rate_answer!r}")
            if self.fs is not None and abs(rate - self.fs) > 1e-3:
                raise DeviceLost(f"EMG rate changed from {self.fs} to {rate} Hz: restart the peer")
            self.fs = rate
            answer = self.command("START")
            if "OK" not in answer.upper():
                raise DeviceLost(f"START refused: {answer!r}")
        except TimeoutError:
            raise DeviceLost(f"Trigno Control Utility at {addr} did not answer") from None
        except ConnectionRefusedError:
            raise DeviceLost(f"Trigno Control Utility at {addr} refused the connection") from None
        self._data.settimeout(0.05)
        self._frames.reset()
        self._grid = GridClock(self.fs)
        self._k, self._bad_run = 0, 0
        self._last_data = time.monotonic()

    def _read_block(self):
        assert self._data is not None and self._grid is not None
        try:
            data = self._data.recv(1 << 16)
        except TimeoutError:
            if time.monotonic() - self._last_data > self.timeout:
                raise DeviceLost(f"no EMG data for {self.timeout:g} s") from None
            return None
        arrival = time.monotonic()
        if not data:
            if self._frames.reset():
                self.reject("truncated")
            raise DeviceLost("EMG data port closed")
        self._last_data = arrival
        frames = self._frames.feed(data)
        n = len(frames)
        if n == 0:
            return None
        k = np.arange(self._k, self._k + n)
        self._k += n
        t = self._grid.stamp(k, arrival)
        with np.errstate(invalid="ignore"):
            mag = np.abs(frames)
            # any of the 16 values implausible: beyond the range, or a nonzero value below every ADC step
            # (a shifted framing reads mantissa bits as exponents: tiny or huge numbers)
            bad = ~((mag <= self.max_abs_v) & ((mag == 0) | (mag >= TINY_V))).all(axis=1)
        self._bad_run = self._bad_run + n if bad.all() else int(n - 1 - np.flatnonzero(~bad)[-1])
        if self._bad_run > RESYNC_SAMPLES:
            self.count("garbage_resyncs")
            self.reject("garbage", n)
            raise DeviceLost(f"garbage on the EMG port ({self._bad_run} samples implausible): re-connecting")
        x = frames[:, self.channels]
        with np.errstate(invalid="ignore"):
            selected_ok = (np.abs(x) <= self.max_abs_v).all(axis=1)  # else the assembler rejects and counts it
        refused = bad & selected_ok
        if refused.any():
            self.reject("garbage", int(refused.sum()))
        return x, t, refused

    def _disconnect(self) -> None:
        cmd, data = self._cmd, self._data
        self._cmd = self._data = None
        if cmd is not None:
            try:
                cmd.settimeout(0.5)
                cmd.sendall(b"STOP" + TERM)
            except OSError:
                pass
            cmd.close()
        if data is not None:
            data.close()
