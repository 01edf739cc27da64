"""``gazegrasp lsl-bridge``: a user's gazegrasp streams as Lab Streaming Layer outlets (for LabRecorder -> XDF).

Outlets (created at start, so LabRecorder lists them before any data flows; ``source_id``
``gazegrasp/<user>/<stream>`` stays the same across restarts, so LabRecorder re-attaches):

==========  =========  ==========================================  ==========  ===============================
stream      LSL type   channels (unit)                              rate        time on the sender's clock
==========  =========  ==========================================  ==========  ===============================
emg         EMG        emg1..emgC (volts), float32                  --emg-rate  armband device clock
gaze        Gaze       x, y (normalized, origin top-left), valid    --gaze-rate glasses device clock
fixation    Fixations  x, y (normalized), duration (s), dispersion  irregular   fusion clock (fixation start)
                       (normalized), id
grasp       Markers    grasp_id, grasp_name (strings)               irregular   fusion clock (decision time)
posture     Markers    grasp_id, grasp_name, reason (strings)       irregular   actuator clock
==========  =========  ==========================================  ==========  ===============================

Timestamps: every sample gets the LSL clock of this machine (``pylsl.local_clock()``, the same
CLOCK_MONOTONIC as ``time.monotonic()`` on Linux). The bridge syncs to the armband's, glasses' and fusion's
clock queryables (:class:`peers.runtime.clock.ClockClient`, LSL-style bursts, min-RTT and drift fit of
:mod:`edge.clock_sync`) and maps each sample's device time to local time; samples arriving before the first
sync wait (bounded, ``--hold`` messages per stream, then dropped and counted) and go out once it is there. A
device whose presence token appears again (a restart: maybe another clock) is re-synced the same way.
The actuator serves no clock: posture times are taken as this machine's (run the bridge on the actuator's
host, or accept that offset). ``--no-clock-sync``: all times as they are (every peer on this host).

EMG chunks whose channel count differs from ``--emg-channels`` are rejected and counted (an LSL outlet has a
fixed shape). Health on ``P/U/lsl-bridge/health`` (received, pushed, held, rejected per stream).

Example: ``gazegrasp lsl-bridge -e tcp/192.168.1.10:7447 --user alice``, then record with LabRecorder.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from edge import wire
from edge.keys import Keys
from peers.runtime.clock import ClockClient
from peers.runtime.errors import UsageError
from peers.runtime.health import HealthReporter
from peers.runtime.receiving import Received, Rejected, subscribe_decoded
from peers.runtime.session import ZenohOptions, add_key_arguments, add_zenoh_arguments, keys_from_args, open_session
from peers.runtime.signals import Shutdown
from peers.runtime.stats import StreamStats

LOG = logging.getLogger(__name__)

STREAMS = ("emg", "gaze", "fixation", "grasp", "posture")
CLOCK_OWNER = {"emg": "armband", "gaze": "glasses", "fixation": "fusion", "grasp": "fusion", "posture": None}
DECODERS = {"emg": wire.decode_emg, "gaze": wire.decode_gaze, "fixation": wire.decode_fixation,
            "grasp": wire.decode_grasp, "posture": wire.decode_posture}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    add_key_arguments(parser)
    parser.add_argument("--streams", default=",".join(STREAMS),
                        help=f"comma-separated streams to bridge (default: {','.join(STREAMS)})")
    parser.add_argument("--emg-channels", type=int, default=12, help="EMG channels of the outlet (default 12)")
    parser.add_argument("--emg-rate", type=float, default=2000.0, help="EMG nominal rate, Hz (default 2000)")
    parser.add_argument("--gaze-rate", type=float, default=100.0,
                        help="gaze nominal rate, Hz (default 100; 0 = irregular)")
    parser.add_argument("--name-prefix", default="gazegrasp", help="LSL stream names: PREFIX-USER-STREAM")
    parser.add_argument("--hold", type=int, default=1000, help="messages held per stream until clock sync")
    parser.add_argument("--no-clock-sync", action="store_true", help="use sender times as local times")
    parser.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on exit")


def _streams(text: str) -> list[str]:
    chosen = [s.strip() for s in text.split(",") if s.strip()]
    bad = sorted(set(chosen) - set(STREAMS))
    if bad or not chosen:
        raise UsageError(f"--streams: unknown {', '.join(bad) or '(none given)'}; choose from {', '.join(STREAMS)}")
    return chosen


# ----------------------------------------------------------------------------- message -> LSL rows (pure)
def rows(stream: str, msg: Any) -> tuple[list, np.ndarray]:
    """(samples, sender times (n,) s) of one decoded message, in the outlet's channel layout."""
    if stream == "emg":
        return msg.samples, msg.times()
    if stream == "gaze":
        data = np.column_stack([msg.xy.astype(np.float64), msg.valid.astype(np.float64)])
        return data, np.asarray(msg.t, np.float64)
    if stream == "fixation":
        return [[msg.x, msg.y, msg.duration, msg.dispersion, float(msg.id)]], np.asarray([msg.t])
    if stream == "grasp":
        return [[str(msg.grasp), msg.name]], np.asarray([msg.t])
    return [[str(msg.grasp), msg.name, msg.reason]], np.asarray([msg.t])


def stream_info(lsl, stream: str, user: str, prefix: str, emg_channels: int, emg_rate: float, gaze_rate: float):
    """The pylsl StreamInfo of one bridged stream, with the XDF meta-data (channel labels, units, types)."""
    name = f"{prefix}-{user}-{stream}"
    sid = f"gazegrasp/{user}/{stream}"
    if stream == "emg":
        info = lsl.StreamInfo(name, "EMG", emg_channels, emg_rate, lsl.cf_float32, sid)
        chans = [(f"emg{i + 1}", "volts", "EMG") for i in range(emg_channels)]
    elif stream == "gaze":
        info = lsl.StreamInfo(name, "Gaze", 3, gaze_rate, lsl.cf_double64, sid)
        chans = [("x", "normalized", "ScreenX"), ("y", "normalized", "ScreenY"), ("valid", "boolean", "Validity")]
    elif stream == "fixation":
        info = lsl.StreamInfo(name, "Fixations", 5, lsl.IRREGULAR_RATE, lsl.cf_double64, sid)
        chans = [("x", "normalized", "FixationX"), ("y", "normalized", "FixationY"),
                 ("duration", "seconds", "Duration"), ("dispersion", "normalized", "Dispersion"),
                 ("id", "count", "Id")]
    elif stream == "grasp":
        info = lsl.StreamInfo(name, "Markers", 2, lsl.IRREGULAR_RATE, lsl.cf_string, sid)
        chans = [("grasp_id", "", "GraspId"), ("grasp_name", "", "GraspName")]
    else:
        info = lsl.StreamInfo(name, "Markers", 3, lsl.IRREGULAR_RATE, lsl.cf_string, sid)
        chans = [("grasp_id", "", "GraspId"), ("grasp_name", "", "GraspName"), ("reason", "", "Reason")]
    desc = info.desc()
    desc.append_child_value("manufacturer", "gazegrasp")
    desc.append_child_value("gazegrasp_stream", stream)
    if stream == "gaze":
        desc.append_child_value("coordinate_system", "scene camera, normalized, origin top-left")
    xml = desc.append_child("channels")
    for label, unit, kind in chans:
        ch = xml.append_child("channel")
        ch.append_child_value("label", label)
        ch.append_child_value("unit", unit)
        ch.append_child_value("type", kind)
    return info


@dataclass(frozen=True)
class BridgeOptions:
    """The bridge's outlets and clock options (parsed once from the command line: :meth:`from_args`)."""

    keys: Keys
    name_prefix: str
    emg_channels: int
    emg_rate: float
    gaze_rate: float
    hold: int  # samples of a device held while its clock is not synchronized
    clock_sync: bool = True

    @staticmethod
    def from_args(args: argparse.Namespace) -> BridgeOptions:
        return BridgeOptions(keys_from_args(args), args.name_prefix, args.emg_channels, args.emg_rate, args.gaze_rate,
                             args.hold, not args.no_clock_sync)


class Bridge:
    """Zenoh subscribers -> clock mapping -> LSL outlets, one per stream."""

    def __init__(self, options: BridgeOptions, session, lsl, streams: list[str]) -> None:
        self.options, self.session, self.lsl, self.streams = options, session, lsl, streams
        self.keys = options.keys
        self.stats = StreamStats()
        self.outlets = {s: lsl.StreamOutlet(stream_info(lsl, s, self.keys.user, options.name_prefix,
                                                        options.emg_channels, options.emg_rate, options.gaze_rate),
                                            chunk_size=0, max_buffered=60)
                        for s in streams}
        self.clients: dict[str, ClockClient] = {}
        if options.clock_sync:
            for owner in sorted({CLOCK_OWNER[s] for s in streams} - {None}):
                self.clients[owner] = ClockClient(session, self.keys.clock(owner), stats=self.stats,
                                                  interval_s=2.0).start()
        # a device that comes back (presence declared again) may have restarted with another clock: re-sync, and
        # hold its samples until then instead of mapping them with the old offset
        self.presence = [session.liveliness().declare_subscriber(self.keys.alive(owner), self._on_presence(client))
                         for owner, client in self.clients.items()]
        self.held: dict[str, deque] = {s: deque() for s in streams}
        self.lock = threading.Lock()
        self.subs = [subscribe_decoded(session, self._key(s), self.stats, self._on_message, stream=s,
                                       decoder=DECODERS[s]) for s in streams]

    def _on_presence(self, client: ClockClient):
        def handle(sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                client.resync()
                self.stats.count("resync.clock")
        return handle

    def _key(self, stream: str) -> str:
        return getattr(self.keys, stream)

    def _client(self, stream: str) -> ClockClient | None:
        owner = CLOCK_OWNER[stream]
        return self.clients.get(owner) if owner else None

    def _on_message(self, rx: Received) -> None:
        stream, msg = rx.stream, rx.msg
        if stream == "emg" and msg.n_channels != self.options.emg_channels:
            raise Rejected("channels", f"{msg.n_channels} channels, the outlet has {self.options.emg_channels}")
        with self.lock:
            held = self.held[stream]
            if len(held) >= self.options.hold:
                held.popleft()
                self.stats.count(f"dropped.{stream}")
            held.append(msg)
            self._flush(stream)

    def _flush(self, stream: str) -> None:
        client = self._client(stream)
        if client is not None and not client.sync.ready:
            return
        held = self.held[stream]
        outlet = self.outlets[stream]
        while held:
            data, t = rows(stream, held.popleft())
            local = t if client is None else np.asarray(client.to_local(t), np.float64)
            if stream == "emg" or stream == "gaze":
                outlet.push_chunk(np.ascontiguousarray(data), local.tolist())
            else:
                outlet.push_sample(data[0], float(local[0]))
            self.stats.sent(stream, 0, len(local))

    def flush_all(self) -> None:
        with self.lock:
            for s in self.streams:
                self._flush(s)

    def counters(self) -> dict[str, int]:
        with self.lock:
            return {f"held.{s}": len(q) for s, q in self.held.items()}

    def close(self) -> None:
        for sub in self.subs + self.presence:
            sub.undeclare()
        for client in self.clients.values():
            client.stop()
        self.outlets.clear()


def main(args: argparse.Namespace) -> int:
    streams = _streams(args.streams)
    if args.emg_channels < 1 or args.emg_rate <= 0 or args.gaze_rate < 0:
        raise UsageError("--emg-channels must be >= 1, --emg-rate > 0 and --gaze-rate >= 0")
    # imported here, not at the top: keeps start-up fast
    from peers.drivers import require

    lsl = require("pylsl", "lsl", "lsl-bridge")
    started = time.monotonic()
    with Shutdown() as shutdown, open_session(ZenohOptions.from_args(args)) as session:
        bridge = Bridge(BridgeOptions.from_args(args), session, lsl, streams)
        health = HealthReporter(session, bridge.keys, "lsl-bridge", bridge.stats,
                                extra_counters=bridge.counters).start()
        LOG.info(json.dumps({"lsl_bridge": "ready", "streams": streams}) if args.json
                 else f"lsl-bridge: outlets {', '.join(streams)} ready")
        try:
            while not shutdown.requested:
                if args.duration is not None and time.monotonic() - started >= args.duration:
                    break
                shutdown.wait(0.05)
                bridge.flush_all()
        finally:
            health.publish()
            health.stop()
            counters, _ = bridge.stats.health_fields()
            bridge.close()
    summary = {"elapsed_s": time.monotonic() - started, **counters}
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0
