"""Shared shell of the device peers (armband, glasses): source flags, driver loading, the publish loop.

Source flags: ``--data PATH [--subject ID]`` (a recording directory, a directory of subjects, an MDS1 ``.mat``
or an XDF file; loaded with ``sim_sources.load_recording``; ``--replay PATH`` is its older, hidden spelling)
or ``--driver NAME`` (a real device, built-in drivers of :mod:`peers.drivers`, options as repeatable
``--driver-opt KEY=VALUE``; ``--driver list`` prints them) or ``--driver MODULE:FACTORY`` (a third-party
driver, ``FACTORY(**options)`` returns an ``EmgDriver`` / ``GlassesDriver`` of :mod:`sim_sources.replay`).

A driver that exposes ``connected`` (False while its device link is down) gets the device reported lost:
health turns "degraded" with the reason and the presence token is withdrawn until the link is back (so
the fusion peer falls back and later re-syncs the clock, as for a restarted device); the session stays up.
Replay flags: ``--speed K``, ``--clock-offset S``, ``--drift-ppm P``, ``--jitter S``, ``--drop P``,
``--seed``, ``--start S``, ``--duration S``. Start flags: ``--wait-subscribers S`` (wait up to S seconds for
a subscriber of the main stream before the replay starts; the replay clock starts then), ``--linger S``
(keep serving clock and frame queries S seconds after the source ends). ``--json`` prints a summary
(messages sent, release lateness percentiles) on exit. An item the wire encoder refuses (it would be rejected by
every subscriber) is dropped and counted as ``refused.encode``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from array import array
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from edge.keys import Keys
from edge.wire import WireError
from peers.runtime.arguments import add_data_argument, check_subject, positive_float
from peers.runtime.clock import serve_clock
from peers.runtime.errors import UsageError
from peers.runtime.health import HealthReporter, declare_presence
from peers.runtime.latency import LatencyHistogram
from peers.runtime.session import ZenohOptions, add_key_arguments, add_zenoh_arguments, keys_from_args, open_session
from peers.runtime.signals import Shutdown
from peers.runtime.stats import StreamStats
from sim_sources.replay import Replay, ReplayParams

LOG = logging.getLogger(__name__)


def add_source_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    add_key_arguments(parser)
    g = parser.add_argument_group("source")
    src = g.add_mutually_exclusive_group(required=True)
    add_data_argument(src, "replay this recording (directory, directory of subjects, MDS1 .mat, .xdf)",
                      required=False, old_flags=("--replay",))
    src.add_argument("--driver", metavar="NAME",
                     help="device driver: a built-in NAME, 'list' to show them, or MODULE:FACTORY")
    g.add_argument("--driver-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="driver option (repeatable); see --driver list")
    g.add_argument("--subject", help="subject to replay when PATH holds several")
    g.add_argument("--speed", type=positive_float, default=1.0, help="replay speed (recording s per second, default 1)")
    g.add_argument("--clock-offset", type=float, default=0.0, help="injected device clock offset, s")
    g.add_argument("--drift-ppm", type=float, default=0.0, help="injected device clock drift, ppm")
    g.add_argument("--jitter", type=float, default=0.0, help="max random extra release delay, s")
    g.add_argument("--drop", type=float, default=0.0, help="probability of dropping each message")
    g.add_argument("--seed", type=int, default=0, help="seed of jitter and drops")
    g.add_argument("--start", type=float, default=None, help="replay from this recording time, s")
    g.add_argument("--duration", type=float, default=None, help="replay this many recording seconds")
    g.add_argument("--wait-subscribers", type=float, default=0.0, metavar="S",
                   help="wait up to S s for a subscriber before starting")
    g.add_argument("--linger", type=float, default=0.0, metavar="S", help="keep serving S s after the source ends")
    g.add_argument("--start-at", type=float, default=None, metavar="T",
                   help="replay: start at this local CLOCK_MONOTONIC time, s, so replays on one host start in step "
                        "(default: once a subscriber is there)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on exit")
    parser.add_argument("--release-log", metavar="FILE", default=None,
                        help="write (scheduled release, put done) monotonic s per message as .npy on exit")


def replay_params(args: argparse.Namespace, **extra: Any) -> ReplayParams:
    return ReplayParams(speed=args.speed, clock_offset_s=args.clock_offset, drift_ppm=args.drift_ppm,
                        jitter_s=args.jitter, drop_prob=args.drop, seed=args.seed, start_s=args.start,
                        duration_s=args.duration, **extra)


def load_replay_recording(args: argparse.Namespace):
    # imported here, not at the top: keeps start-up fast
    from sim_sources import load_recording

    check_subject(args.data, args.subject)  # an unknown subject is the user's error (exit 2), not the data's
    return load_recording(args.data, subject=args.subject)


def load_driver(kind: str, args: argparse.Namespace, replay: ReplayParams | None = None):
    """The driver named by ``--driver`` with its ``--driver-opt`` options (UsageError on bad ones);
    ``replay`` (the replay flags) goes to third-party factories that take it."""
    # imported here, not at the top: keeps start-up fast
    from peers import drivers

    return drivers.create_driver(kind, args.driver, drivers.parse_driver_opts(args.driver_opt), replay=replay)


def print_driver_list_if_asked(kind: str, args: argparse.Namespace) -> bool:
    """``--driver list``: print the drivers of this kind and their options; True if it did."""
    if args.driver != "list":
        return False
    # imported here, not at the top: keeps start-up fast
    from peers import drivers

    print(drivers.describe(kind))
    return True


NO_SUBSCRIBER_WARN_S = 5.0  # publishing this long with no subscriber matched prints a warning


class AudienceWatch:
    """Whether anyone ever subscribed to the device's main stream; warns once when nobody has for a while.

    A replay that ends having published into the void is a failure (exit 1), not a success: the usual cause
    is a wrong ``-e``/``-c``, ``--user`` or ``--prefix``."""

    def __init__(self, publisher: zenoh.Publisher, device: str, warn_after_s: float = NO_SUBSCRIBER_WARN_S) -> None:
        self.publisher, self.device, self.warn_after_s = publisher, device, warn_after_s
        self.key = str(publisher.key_expr)
        self.started = time.monotonic()
        self.ever_matched = False
        self.warned = False
        self._next_check = 0.0

    def update(self) -> None:
        t = time.monotonic()
        if self.ever_matched or t < self._next_check:
            return
        self._next_check = t + 0.5
        self.ever_matched = _matching(self.publisher)
        if not self.ever_matched and not self.warned and t - self.started >= self.warn_after_s:
            self.warned = True
            LOG.warning(f"warning: {self.device}: no subscriber for {self.key} after {self.warn_after_s:g} s: "
                        "is the fusion peer or recorder running with the same --user/--prefix, reachable through "
                        "-e/-c?")


class DevicePresence:
    """The device's liveliness token, withdrawn while a driver reports its device link down."""

    def __init__(self, session: zenoh.Session, keys, device: str, driver: Any) -> None:
        self.session, self.keys, self.device, self.driver = session, keys, device, driver
        # a driver whose device is not up yet declares presence once it is (not counted as a loss)
        self.token: zenoh.LivelinessToken | None = (declare_presence(session, keys, device)
                                                    if self.device_connected else None)
        self.lost_count = 0

    @property
    def device_connected(self) -> bool:
        return bool(getattr(self.driver, "connected", True))

    def update(self) -> None:
        up = self.device_connected
        if up and self.token is None:
            self.token = declare_presence(self.session, self.keys, self.device)
        elif not up and self.token is not None:
            self.token.undeclare()
            self.token = None
            self.lost_count += 1

    def status(self) -> tuple[str, str]:
        if self.device_connected:
            warning = getattr(self.driver, "warning", "")  # a device that works in part (e.g. gaze, no frames)
            return ("degraded", warning) if warning else ("ok", "")
        reason = getattr(self.driver, "lost_reason", "") or "no data from the device"
        return "degraded", f"device lost: {reason}"

    def counters(self) -> dict[str, int]:
        out = {"device.lost": self.lost_count}
        if hasattr(self.driver, "counters"):
            out.update({str(k): int(v) for k, v in self.driver.counters().items()})
        return out

    def undeclare(self) -> None:
        if self.token is not None:
            self.token.undeclare()
            self.token = None


def _matching(publisher: zenoh.Publisher) -> bool:
    status = publisher.matching_status
    return bool(status if isinstance(status, bool) else status.matching)


def wait_for_subscribers(publisher: zenoh.Publisher, timeout_s: float, shutdown: Shutdown) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not shutdown.requested:
        if _matching(publisher):
            return True
        shutdown.wait(0.01)
    return _matching(publisher)


class Lateness:
    """Release lateness (publish time minus scheduled release time), seconds, in bounded memory
    (:class:`peers.runtime.latency.LatencyHistogram`). The per-message log of (scheduled release, put done) is kept
    only when asked for (``keep_log``: ``--release-log``), 16 bytes a message."""

    def __init__(self, keep_log: bool = False) -> None:
        self.hist = LatencyHistogram()
        self.log: array | None = array("d") if keep_log else None  # flat (scheduled release, put done)

    def add(self, driver: Any) -> None:
        sched = getattr(driver, "last_release_wall", None)
        if sched is not None:
            t = time.monotonic()
            self.hist.add(t - sched)
            if self.log is not None:
                self.log.extend((sched, t))

    def summary(self) -> dict[str, float | None]:
        if not self.hist.n:
            return {"late_p50_ms": None, "late_p99_ms": None, "late_max_ms": None}
        return {"late_p50_ms": self.hist.percentile(50) * 1e3, "late_p99_ms": self.hist.percentile(99) * 1e3,
                "late_max_ms": self.hist.max * 1e3}


def match_release_log(scheduled: np.ndarray, log: np.ndarray, atol_s: float = 1e-6) -> np.ndarray:
    """Row of a ``--release-log`` (``log``: (n, 2) scheduled release, put done; monotonic s) whose scheduled
    release equals each of ``scheduled`` (within ``atol_s``), or -1 where none does. Matching by time, not by
    position: a message that was dropped, refused or released before the log started shifts no other."""
    sched_log = np.asarray(log, np.float64).reshape(-1, 2)[:, 0]
    scheduled = np.asarray(scheduled, np.float64)
    if not len(sched_log):
        return np.full(scheduled.shape, -1, np.int64)
    i = np.clip(np.searchsorted(sched_log, scheduled), 1, len(sched_log) - 1) if len(sched_log) > 1 else \
        np.zeros(scheduled.shape, np.int64)
    left = np.maximum(i - 1, 0)
    nearest = np.where(np.abs(sched_log[left] - scheduled) <= np.abs(sched_log[i] - scheduled), left, i)
    finite = np.isfinite(scheduled)
    ok = finite & (np.abs(sched_log[nearest] - np.where(finite, scheduled, 0.0)) <= atol_s)
    return np.where(ok, nearest, -1).astype(np.int64)


@dataclass(frozen=True)
class DeviceOptions:
    """The device peers' session and loop options (parsed once from the command line: :meth:`from_args`)."""

    zenoh: ZenohOptions
    keys: Keys
    start_at: float | None = None  # a replay's shared start instant, monotonic s
    release_log: str | None = None  # file of (scheduled release, put done) per message
    wait_subscribers: float = 0.0  # s to wait for a subscriber of the main stream before starting
    linger: float = 0.0  # s to keep serving after the source ended
    json: bool = False  # print the summary as JSON

    @staticmethod
    def from_args(args: argparse.Namespace) -> DeviceOptions:
        return DeviceOptions(ZenohOptions.from_args(args), keys_from_args(args), getattr(args, "start_at", None),
                             args.release_log, args.wait_subscribers, args.linger, args.json)


def run_device(options: DeviceOptions, device: str, driver: Any, setup, handle) -> int:
    """Open the session, declare presence/clock/health, call ``setup(session, keys, stats, shutdown)``
    (returns the main publisher and a closer), then loop ``handle(item)`` over ``driver.read`` until the
    source ends or a signal arrives."""
    start_at = options.start_at
    if start_at is not None and not isinstance(driver, Replay):
        raise UsageError("--start-at applies to replays only")
    stats = StreamStats()
    keys = options.keys
    lateness = Lateness(keep_log=bool(options.release_log))
    started = time.monotonic()
    with Shutdown() as shutdown, open_session(options.zenoh) as session:
        presence = DevicePresence(session, keys, device, driver)
        health = HealthReporter(session, keys, device, stats, status=presence.status,
                                extra_counters=presence.counters).start()
        main_pub, close = setup(session, keys, stats, shutdown)
        clock_q = None
        audience = AudienceWatch(main_pub, device)
        source_end = None
        try:
            if options.wait_subscribers > 0:
                wait_for_subscribers(main_pub, options.wait_subscribers, shutdown)
            if start_at is not None:
                if start_at < time.monotonic():
                    LOG.warning(f"{device}: --start-at is {time.monotonic() - start_at:.2f} s in the past: "
                                "the items due since then are released at once")
                driver.start(start_at)
            elif hasattr(driver, "start"):
                driver.start()  # the replay's device clock starts here, so serve it only from now on
            clock_q = serve_clock(session, keys.clock(device), driver.clock, stats)
            while not shutdown.requested and not driver.done:
                item = driver.read(0.05)
                presence.update()
                audience.update()
                if item is not None:
                    try:
                        handle(item)
                    except WireError:  # a message its subscribers would reject (e.g. gaze times stepping
                        stats.count("refused.encode")  # back within one batch): counted in health, not fatal
                        continue
                    lateness.add(driver)
            source_end = time.monotonic()
            if options.linger > 0 and not shutdown.requested:
                shutdown.wait(options.linger)
        finally:
            health.publish()
            health.stop()
            close()
            if clock_q is not None:
                clock_q.undeclare()
            presence.undeclare()
            driver.close()
    if options.release_log:
        np.save(options.release_log, np.frombuffer(lateness.log or array("d"), np.float64).reshape(-1, 2))
    counters, _ = stats.health_fields()
    summary = {"device": device, "stopped_by_signal": shutdown.signal is not None,
               "elapsed_s": time.monotonic() - started, "replay_start_monotonic": getattr(driver, "w_start", None),
               "replay_start_recording": getattr(driver, "r_start", None),
               "source_wall_s": None if source_end is None or getattr(driver, "w_start", None) is None
               else source_end - driver.w_start, **counters, **lateness.summary()}
    summary["subscribed"] = audience.ever_matched
    summary.update(presence.counters())  # the driver's own counters (e.g. files and samples a replay published)
    if options.json:
        print(json.dumps(summary), flush=True)
    else:
        LOG.info(f"{device}: {json.dumps(summary)}")
    if source_end is not None and not shutdown.requested and not audience.ever_matched:
        LOG.warning(f"{device}: the source ended and no subscriber ever received {audience.key}: nothing was "
                    "delivered (check -e/-c, --user, --prefix)")
        return 1
    return 0
