"""Any BrainFlow board as the armband (OpenBCI Cyton/Daisy/Ganglion, OYMotion gForce, ANT Neuro, ...).

The board is named by ``board`` (a ``BoardIds`` name such as ``CYTON_BOARD`` or ``cyton``, or its number)
and opened with BrainFlow's ``BrainFlowInputParams`` (``serial_port``, ``mac_address``, ``ip_address``,
``ip_port``, ``serial_number``, ``other_info``, ``file`` and ``master_board`` for the playback board);
``config`` is a ``;``-separated list of ``config_board`` strings sent after ``prepare_session`` (e.g.
``old_timestamps`` for the playback board). The EMG rows are ``BoardShim.get_emg_channels`` of the board (of
the master board for playback/streaming boards), in µV as BrainFlow delivers ExG data (``unit``), converted
to volts; ``channels`` picks some of them (1-based within the EMG rows).

Clock: BrainFlow stamps each sample with Unix wall time (``time.time()``-like, taken on this host when
the sample was read, or the board's own time for some boards). The driver clock is this host's monotonic
clock: each block's timestamps are moved onto it with the wall-minus-monotonic offset measured right then
(read between two monotonic reads), and the sample times are ``anchor + k / rate`` on the lower envelope
of those (:class:`edge.device_stream.GridClock`), ``k`` the sample index from the board's package counter
(which wraps at 256; a jump is a gap of that many samples, a repeat is a duplicate and is refused).

Reading: BrainFlow has no blocking read, so the driver polls ``get_board_data`` every ``poll_ms``.
Bad input (counted, never published): NaN/inf, values beyond ``max_abs_v``, timestamps going backwards,
duplicate packages. No data for ``timeout`` s (the board stopped, the playback file ended, a dongle was
unplugged) is a lost device: the session is released and prepared again every half second.
"""

from __future__ import annotations

import importlib
import importlib.resources
import time

import numpy as np

from edge.device_stream import GridClock, parse_channels
from peers.drivers import REQUIRED, Option, require
from peers.drivers._emg_base import DeviceLost, ThreadedEmgDriver
from peers.runtime.errors import UsageError

KIND = "armband"
NAME = "brainflow"
SUMMARY = "any BrainFlow board (EMG rows of BoardShim.get_emg_channels, µV -> V)"
EXTRA = "brainflow"
PACKAGE_WRAP = 256
UNITS = {"V": 1.0, "mV": 1e-3, "uV": 1e-6}

OPTIONS = {
    "board": Option(REQUIRED, "BrainFlow board: BoardIds name (CYTON_BOARD, cyton, SYNTHETIC_BOARD ...) or id"),
    "serial_port": Option("", "serial port (Cyton: /dev/ttyUSB0)"),
    "mac_address": Option("", "Bluetooth MAC address"),
    "ip_address": Option("", "IP address (WiFi shields, streaming boards)"),
    "ip_port": Option(0, "IP port", int),
    "serial_number": Option("", "device serial number"),
    "other_info": Option("", "BrainFlow other_info"),
    "file": Option("", "playback file (PLAYBACK_FILE_BOARD)"),
    "master_board": Option("", "board whose data the playback/streaming board carries (name or id)"),
    "config": Option("", "config_board strings sent after prepare_session, ';'-separated"),
    "channels": Option("all", "EMG rows to publish, 1-based within the board's EMG rows, or all"),
    "unit": Option("uV", "unit of the board's EMG values: uV (BrainFlow ExG), mV or V",
                   lambda s: {k.lower(): k for k in UNITS}[s.lower()]),
    "timeout": Option(2.0, "seconds without data before the board counts as lost", float),
    "poll_ms": Option(2.0, "polling period of get_board_data, ms", float),
    "max_abs_v": Option(10.0, "values beyond this many volts are garbage and rejected", float),
}


def _files(anchor=None):
    """``importlib.resources.files`` that also takes a module name (its package's directory), as on 3.12."""
    try:
        return importlib.resources.files(anchor)
    except TypeError:
        if isinstance(anchor, str) and "." in anchor:
            return importlib.resources.files(anchor.rpartition(".")[0])
        raise


def import_brainflow():
    """``brainflow.board_shim``, working around brainflow 5.24's fallback to ``pkg_resources``.

    brainflow finds its native libraries with ``importlib.resources.files(__name__)`` from its modules, which
    on Python < 3.12 raises TypeError (a module is not a package), and then imports ``pkg_resources``, which
    setuptools >= 81 no longer ships. The libraries are loaded lazily (at the first BoardShim call), so
    giving those modules a ``files`` that resolves a module name to its package's directory (what brainflow
    means) is enough, whenever brainflow was imported.
    """
    shim = require("brainflow.board_shim", EXTRA, NAME)
    for name in ("brainflow.board_shim", "brainflow.data_filter", "brainflow.ml_model"):
        module = importlib.import_module(name)
        if getattr(module, "files", None) is importlib.resources.files:
            module.files = _files
    return shim


def board_id(bf, text: str) -> int:
    """A board name (``CYTON_BOARD``, ``cyton``) or number -> BrainFlow board id (UsageError if unknown)."""
    text = str(text).strip()
    try:
        value = int(text)
    except ValueError:
        key = text.upper().replace("-", "_")
        for name in (key, f"{key}_BOARD"):
            if name in bf.BoardIds.__members__:
                return int(bf.BoardIds[name].value)
        raise UsageError(f"unknown BrainFlow board {text!r}") from None
    if value not in {int(b.value) for b in bf.BoardIds}:
        raise UsageError(f"unknown BrainFlow board id {value}")
    return value


def create(board, serial_port, mac_address, ip_address, ip_port, serial_number, other_info, file, master_board,
           config, channels, unit, timeout, poll_ms, max_abs_v) -> BrainFlowDriver:
    bf = import_brainflow()
    bid = board_id(bf, board)
    params = bf.BrainFlowInputParams()
    params.serial_port, params.mac_address, params.ip_address = serial_port, mac_address, ip_address
    params.ip_port, params.serial_number, params.other_info, params.file = ip_port, serial_number, other_info, file
    descr_id = bid
    if master_board:
        params.master_board = descr_id = board_id(bf, master_board)
    elif bid in (int(bf.BoardIds.PLAYBACK_FILE_BOARD.value), int(bf.BoardIds.STREAMING_BOARD.value)):
        raise UsageError("the playback/streaming board needs --driver-opt master_board=NAME")
    emg_rows = list(bf.BoardShim.get_emg_channels(descr_id))
    if not emg_rows:
        raise UsageError(f"BrainFlow board {board!r} has no EMG channels")
    try:
        pick = (list(range(len(emg_rows))) if channels.strip().lower() == "all"
                else parse_channels(channels, len(emg_rows)))
    except ValueError as exc:
        raise UsageError(f"driver 'brainflow' option channels={channels!r}: {exc} "
                         f"(the board has {len(emg_rows)} EMG rows)") from None
    return BrainFlowDriver(bf, bid, descr_id, params, [emg_rows[i] for i in pick],
                           [c for c in config.split(";") if c.strip()], UNITS[unit], timeout, poll_ms / 1e3,
                           max_abs_v)


class BrainFlowDriver(ThreadedEmgDriver):
    name = "brainflow"

    def __init__(self, bf, bid: int, descr_id: int, params, emg_rows: list[int], config: list[str],
                 scale: float, timeout: float, poll_s: float, max_abs_v: float) -> None:
        super().__init__()
        self.bf, self.board_id, self.params = bf, bid, params
        self.emg_rows, self.config, self.scale = emg_rows, config, float(scale)
        self.timeout, self.poll_s, self.max_abs_v = float(timeout), float(poll_s), float(max_abs_v)
        shim = bf.BoardShim
        self.fs = float(shim.get_sampling_rate(descr_id))
        self.n_channels = len(emg_rows)
        self.ts_row = shim.get_timestamp_channel(descr_id)
        try:
            self.pkg_row: int | None = shim.get_package_num_channel(descr_id)
        except bf.BrainFlowError:
            self.pkg_row = None
        shim.disable_board_logger()
        self._board = None
        self._grid = GridClock(self.fs)
        self._k = 0
        self._last_pkg: int | None = None
        self._last_ts: float | None = None
        self._last_data = 0.0

    def _connect(self) -> None:
        bf = self.bf
        try:
            board = bf.BoardShim(self.board_id, self.params)
            board.prepare_session()
            self._board = board
            for cfg in self.config:
                board.config_board(cfg.strip())
            board.start_stream()
        except bf.BrainFlowError as exc:
            raise DeviceLost(f"BrainFlow board {self.board_id}: {exc}") from None
        self._last_pkg = None
        self._grid.reset()  # a new session: its first samples anchor the times again
        self._last_data = time.monotonic()

    @staticmethod
    def wall_minus_monotonic() -> float:
        """Offset of the wall clock over the monotonic one now (s), from a wall read between two monotonic reads."""
        m1 = time.monotonic()
        w = time.time()
        m2 = time.monotonic()
        return w - (m1 + m2) / 2

    def _indices(self, pkg: np.ndarray | None, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sample indices from the package counter (or +1 per sample without one), and which samples to keep."""
        n = len(ts)
        k = np.empty(n, np.int64)
        keep = np.ones(n, bool)
        for i in range(n):
            step = 1
            if pkg is not None and self._last_pkg is not None:
                step = int(pkg[i] - self._last_pkg) % PACKAGE_WRAP
                if self._last_ts is not None and np.isfinite(ts[i]) and (ts[i] - self._last_ts) * self.fs > 200:
                    step = max(step, int(round((ts[i] - self._last_ts) * self.fs)))  # longer than the wrap
                if step == 0:
                    keep[i] = False
                    self.reject("duplicate")
                    continue
            if pkg is not None:
                self._last_pkg = int(pkg[i])
            self._k += step
            k[i] = self._k
            if self._last_ts is not None and not ts[i] > self._last_ts:
                keep[i] = False
                self.reject("backwards" if np.isfinite(ts[i]) else "nan")
                continue
            self._last_ts = float(ts[i])
        return k, keep

    def _read_block(self):
        time.sleep(self.poll_s)
        try:
            data = self._board.get_board_data()
        except self.bf.BrainFlowError as exc:
            raise DeviceLost(f"BrainFlow: {exc}") from None
        now = time.monotonic()
        if data.shape[1] == 0:
            if now - self._last_data > self.timeout:
                raise DeviceLost(f"no data from the board for {self.timeout:g} s")
            return None
        self._last_data = now
        ts = np.asarray(data[self.ts_row], np.float64)
        pkg = None if self.pkg_row is None else np.asarray(data[self.pkg_row])
        if pkg is not None and not np.isfinite(pkg).all():
            bad = ~np.isfinite(pkg)
            self.reject("nan", int(bad.sum()))
            data, ts, pkg = data[:, ~bad], ts[~bad], pkg[~bad]
        pkg = None if pkg is None else pkg.astype(np.int64)
        k, keep = self._indices(pkg, ts)
        if not keep.any():
            return None
        t = np.full(len(ts), np.nan)
        t[keep] = self._grid.stamp(k[keep], ts[keep] - self.wall_minus_monotonic())
        return data[self.emg_rows].T * self.scale, t, ~keep

    def _disconnect(self) -> None:
        board, self._board = self._board, None
        if board is None:
            return
        try:
            board.stop_stream()
        except self.bf.BrainFlowError:
            pass
        try:
            board.release_session()
        except self.bf.BrainFlowError:
            pass
