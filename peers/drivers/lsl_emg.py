"""Any Lab Streaming Layer EMG outlet (OpenBCI GUI, Delsys/Myo bridges, vendor apps) as the armband.

The stream is found by ``name`` and/or ``type`` (``type=auto``, the default: ``EMG`` when no name is given,
any type when one is, since vendor apps label EMG streams differently, e.g. the OpenBCI GUI's are ``EEG``;
both given: both must match) and
read with pylsl: ``pull_chunk(min_samples=1)`` (returns as soon as a sample is there: a plain timed pull
waits for its whole timeout) and liblsl's ``clocksync`` post-processing, so timestamps arrive mapped onto
this host's LSL clock (``pylsl.local_clock()``, the driver clock served to the fusion peer).

Dejitter: ``dejitter=grid`` (default) assigns sample indices from the synced timestamps
(:class:`edge.device_stream.SampleIndexer`: a step beyond ``gap_ms`` is a gap of that many samples) and
stamps them ``anchor + k / rate`` on the lower envelope of the stamps (:class:`GridClock`), so gaps are
detected and keep their length. ``dejitter=liblsl`` uses liblsl's own ``dejitter | monotonize`` instead:
its smoothing assumes a gap-free stream (measured here: after a 100 ms gap the following timestamps were
up to 96 ms early, relaxing over many seconds), so gaps are then blurred, not counted.

Units: each channel's ``unit`` in the stream's description (``<channels><channel><unit>``: ``V``,
``volts``, ``mV``, ``millivolts``, ``uV``/``µV``/``microvolts``) gives its scale to volts; ``unit=V|mV|uV``
overrides it; a stream that declares no unit (or an unknown one) is refused with a message saying to pass
``unit=`` (guessing a factor of a million wrong would be silent wrong output).

Bad input (counted in health, never published): non-finite values, values beyond ``max_abs_v``,
timestamps not after the last accepted one; gaps in the timestamps (``> 1.5`` sample periods) are counted
(``gaps``, ``gap_samples``) and start a new chunk. A stream that reappears with another channel count or
rate is refused (``rejected_stream``). Loss: no sample for ``timeout`` s marks the device lost (the inlet
is kept: liblsl recovers a stream that has a source_id by itself); lost for ``4 x timeout`` or a LostError
drops the inlet and resolves the stream again.
"""

from __future__ import annotations

import importlib
import time

import numpy as np

from edge.device_stream import GridClock, SampleIndexer, parse_channels
from peers.drivers import Option, require
from peers.drivers._emg_base import DeviceLost, ThreadedEmgDriver
from peers.runtime.errors import UsageError

KIND = "armband"
NAME = "lsl"
SUMMARY = "any LSL EMG outlet (pylsl; clock sync + dejitter, channel units honoured)"
EXTRA = "lsl"

UNIT_SCALE = {"v": 1.0, "volt": 1.0, "volts": 1.0, "mv": 1e-3, "millivolt": 1e-3, "millivolts": 1e-3,
              "uv": 1e-6, "µv": 1e-6, "μv": 1e-6, "microvolt": 1e-6, "microvolts": 1e-6}


def unit_scale(unit: str) -> float:
    """Channel unit text -> volts per unit (ValueError if unknown)."""
    key = unit.strip().lower().replace(" ", "")
    if key not in UNIT_SCALE:
        raise ValueError(f"unknown unit {unit!r} (use V, mV or uV)")
    return UNIT_SCALE[key]


def _unit_option(text: str) -> str:
    if text.lower() != "auto":
        unit_scale(text)
    return text


def _channels_option(text: str) -> str:
    if text.strip().lower() != "all":
        parse_channels(text, 1 << 20)  # the syntax now; the range once the stream's channel count is known
    return text


OPTIONS = {
    "name": Option("", "stream name to resolve (empty: any name)"),
    "type": Option("auto", "stream type to resolve: auto (EMG unless a name is given), a type, or empty for any"),
    "timeout": Option(2.0, "seconds to resolve the stream, and without samples before it counts as lost", float),
    "channels": Option("all", "channels to publish, 1-based (e.g. 1-12), or all", _channels_option),
    "unit": Option("auto", "sample unit: auto (from the stream's channel descriptions), V, mV or uV", _unit_option),
    "max_abs_v": Option(10.0, "values beyond this many volts are garbage and rejected", float),
    "dejitter": Option("grid", "timestamp smoothing: grid (ours, keeps gaps) or liblsl (liblsl's, blurs gaps)",
                       lambda s: {"grid": "grid", "liblsl": "liblsl"}[s]),
    "gap_ms": Option(5.0, "dejitter=grid: a timestamp step beyond this many ms is a gap", float),
}


def create(name: str, type: str, timeout: float, channels: str, unit: str, max_abs_v: float, dejitter: str,
           gap_ms: float) -> LslEmgDriver:
    if type == "auto":
        type = "" if name else "EMG"
    if not name and not type:
        raise UsageError("driver 'lsl' needs --driver-opt name=... and/or type=...")
    pylsl = require("pylsl", EXTRA, NAME)
    return LslEmgDriver(pylsl, name, type, timeout, channels, unit, max_abs_v, dejitter, gap_ms / 1e3)


def stream_units(info) -> list[str]:
    """The ``unit`` of each channel in a full StreamInfo's description ('' where none is given)."""
    units = []
    ch = info.desc().child("channels").child("channel")
    while not ch.empty():
        units.append(ch.child_value("unit"))
        ch = ch.next_sibling("channel")
    return units


class LslEmgDriver(ThreadedEmgDriver):
    name = "lsl"

    def __init__(self, pylsl, name: str = "", type: str = "EMG", timeout: float = 2.0, channels: str = "all",
                 unit: str = "auto", max_abs_v: float = 10.0, dejitter: str = "grid", gap_s: float = 0.005) -> None:
        super().__init__()
        self.lsl = pylsl
        self._errors = importlib.import_module("pylsl.util")  # TimeoutError, LostError (not re-exported)
        self.stream_name, self.stream_type = name, type
        self.timeout, self.channel_spec, self.unit = float(timeout), channels, unit
        self.max_abs_v = float(max_abs_v)
        self.dejitter, self.gap_s = dejitter, float(gap_s)
        self._indexer: SampleIndexer | None = None
        self._grid: GridClock | None = None
        self.source = ""  # "name (type) @ hostname" of the stream in use
        self._inlet = None
        self._select: np.ndarray | None = None
        self._scale: np.ndarray | None = None
        self._stream_channels: int | None = None
        self._last_data = 0.0

    def clock(self) -> float:
        return float(self.lsl.local_clock())

    def _predicate(self) -> str:
        parts = [f"name='{self.stream_name}'" if self.stream_name else "",
                 f"type='{self.stream_type}'" if self.stream_type else ""]
        return " and ".join(p for p in parts if p)

    def _connect(self) -> None:
        lsl = self.lsl
        pred = self._predicate()
        found = lsl.resolve_bypred(pred, 1, self.timeout)
        if not found:
            raise DeviceLost(f"no LSL stream matching {pred} within {self.timeout:g} s")
        info = found[0]
        if info.channel_format() in (lsl.cf_string, getattr(lsl, "cf_undefined", -1)):
            self.reject("stream")
            raise DeviceLost(f"LSL stream {info.name()!r} does not carry numbers")
        fs = float(info.nominal_srate())
        if not fs > 0:
            self.reject("stream")
            raise DeviceLost(f"LSL stream {info.name()!r} has no nominal rate (irregular): not EMG")
        n_total = int(info.channel_count())
        if self._stream_channels is not None and (n_total != self._stream_channels or abs(fs - self.fs) > 1e-6):
            self.reject("stream")
            raise DeviceLost(f"LSL stream {info.name()!r} came back with {n_total} channels at {fs:g} Hz "
                             f"(was {self._stream_channels} at {self.fs:g} Hz): restart the peer")
        flags = lsl.proc_clocksync | lsl.proc_threadsafe
        if self.dejitter == "liblsl":
            flags |= lsl.proc_dejitter | lsl.proc_monotonize
        inlet = lsl.StreamInlet(info, max_buflen=30, recover=True, processing_flags=flags)
        try:
            full = inlet.info(self.timeout)
            scale = self._scales(full, n_total)
            select = (np.arange(n_total) if self.channel_spec.strip().lower() == "all"
                      else np.asarray(parse_channels(self.channel_spec, n_total)))
            inlet.open_stream(self.timeout)
        except (self._errors.TimeoutError, self._errors.LostError, ValueError) as exc:
            inlet.close_stream()
            raise DeviceLost(f"LSL stream {info.name()!r}: {exc}") from None
        self._inlet, self._select, self._scale = inlet, select, scale[select]
        self._stream_channels, self.fs, self.n_channels = n_total, fs, len(select)
        if self._indexer is None:  # kept across reconnects: an outage is a gap of the same stream clock
            self._indexer, self._grid = SampleIndexer(fs, max(self.gap_s, 1.5 / fs)), GridClock(fs)
        self.source = f"{full.name()} ({full.type()}) @ {full.hostname()}"
        self._last_data = time.monotonic()

    def _scales(self, full, n_total: int) -> np.ndarray:
        if self.unit.lower() != "auto":
            return np.full(n_total, unit_scale(self.unit))
        units = stream_units(full)
        if len(units) != n_total or not all(u.strip() for u in units):
            raise ValueError("the stream declares no unit for every channel; pass --driver-opt unit=V|mV|uV")
        return np.asarray([unit_scale(u) for u in units])

    def _read_block(self):
        try:
            x, t = self._inlet.pull_chunk(timeout=0.05, max_samples=1024, min_samples=1, as_numpy=True)
        except self._errors.LostError:
            raise DeviceLost("LSL stream lost") from None
        now = time.monotonic()
        if len(t) == 0:
            silent = now - self._last_data
            if silent > 4 * self.timeout:
                raise DeviceLost(f"no LSL samples for {silent:.1f} s: resolving the stream again")
            if silent > self.timeout and self.connected:
                self.mark_silent(f"no LSL samples for {self.timeout:g} s")
            return None
        self._last_data = now
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self._stream_channels:
            self.reject("shape", len(t))
            return None
        t = np.asarray(t, dtype=np.float64)
        if self.dejitter == "grid":
            k, ok = self._indexer.index(t)  # gaps are counted by the assembler from the stamped times
            if not ok.any():
                self.reject("backwards", len(t))
                return None
            if not ok.all():
                self.reject("backwards", int((~ok).sum()))
            stamped = np.full(len(t), np.nan)
            stamped[ok] = self._grid.stamp(k[ok], t[ok])
            return x[:, self._select] * self._scale, stamped, ~ok
        return x[:, self._select] * self._scale, t

    def _disconnect(self) -> None:
        inlet, self._inlet = self._inlet, None
        if inlet is not None:
            inlet.close_stream()
