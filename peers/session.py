"""Zenoh session plumbing shared by every peer (the imperative shell around :mod:`edge.wire`/:mod:`edge.keys`).

Flags (zenoh-python example conventions) — ``add_zenoh_arguments(parser)``:
``-m/--mode peer|client|router``, ``-e/--connect ENDPOINT`` (repeatable), ``-l/--listen ENDPOINT``
(repeatable), ``-c/--config FILE`` (JSON5 Zenoh config), ``--no-multicast-scouting``, ``--cfg KEY:VALUE``
(repeatable; VALUE is JSON5, e.g. ``--cfg 'transport/unicast/max_links:2'``). Precedence: config file, then
mode/connect/listen/scouting flags, then ``--cfg``. ``add_key_arguments(parser)``: ``--prefix``, ``--user``.
argparse stays at the boundary: a command's ``main(args)`` turns the flags into ``ZenohOptions.from_args(args)``
(a frozen dataclass; ``ZenohOptions.loopback(endpoint)`` for the demo, bench and tests) and
``keys_from_args(args)``; nothing below reads an ``argparse.Namespace``.

Reusable pieces (all thread-safe where they are touched from Zenoh callback threads):

- ``ZenohOptions.to_config() -> zenoh.Config``, ``open_session(options) -> zenoh.Session`` (use ``with``:
  closing the session undeclares every subscriber, so the interpreter never hangs at exit).
- ``Shutdown()``: context manager turning SIGINT/SIGTERM into an event (``wait(timeout)``, ``requested``).
- ``StreamStats``: per-stream counters (received, rejected in total and by reason, handler errors, sequence
  gaps, bytes) and rates over a sliding window; ``snapshot()`` is a plain dict.
- ``Receiver`` / ``subscribe_decoded(session, key, stats, handler, stream=, decoder=)``: the one subscriber
  path of the peers: timestamps each sample on receipt, decodes it with an :mod:`edge.wire` decoder, checks
  its origin if asked (``verify``), counts rejections by reason (never raised in the Zenoh thread), and calls
  ``handler(Received)``; an exception of the handler is a handler error (a bug), never a rejection.
- ``declare_presence(session, keys, device)``: the peer's liveliness token (``P/U/<device>/alive``).
- ``HealthReporter(session, keys, device, stats, status=None, extra_counters=None)``: publishes
  :class:`edge.wire.Health` at 1 Hz (``status() -> (status, message)``, ``extra_counters() -> dict``).
- ``serve_clock(session, key, clock)``: answers clock probes with the device clock (``clock() -> s``).
- ``ClockClient(session, key, sync=None)``: a thread probing a device in LSL bursts (8 probes 64 ms apart
  every 2 s by default) and feeding an :class:`edge.clock_sync.ClockSync` (``client.sync``; read its
  mapping under ``client.lock`` or via ``client.to_local(device_t)``).

Zenoh 1.10 notes learned here: a ``Query`` answered later from another thread must be released
(``with query: query.reply(...)``) or the querier's ``get`` waits for its timeout; declare a peer's
liveliness token after its subscribers, so "present" means "receiving".

Local clock everywhere: ``time.monotonic()`` (system-wide CLOCK_MONOTONIC on Linux, so processes on one
host share it).
"""

from __future__ import annotations

import argparse
import bisect
import itertools
import json
import logging
import math
import re
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from edge import wire
from edge.clock_sync import ClockSync, ProbeResult
from edge.keys import Keys

LOG = logging.getLogger(__name__)

now = time.monotonic


# --------------------------------------------------------------------------------------------- flags
def add_zenoh_arguments(parser: argparse.ArgumentParser, default_mode: str = "peer") -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("-m", "--mode", choices=list(ZENOH_MODES), default=None,
                   help=f"zenoh session mode (default: {default_mode})")
    g.add_argument("-e", "--connect", metavar="ENDPOINT", action="append", default=[],
                   help="endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)")
    g.add_argument("-l", "--listen", metavar="ENDPOINT", action="append", default=[],
                   help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    g.add_argument("-c", "--config", metavar="FILE", help="zenoh JSON5 configuration file")
    g.add_argument("--no-multicast-scouting", action="store_true", help="disable multicast scouting")
    g.add_argument("--cfg", metavar="KEY:VALUE", action="append", default=[],
                   help="any zenoh config key, VALUE in JSON5, e.g. 'transport/unicast/max_links:2' (repeatable)")
    parser.set_defaults(zenoh_default_mode=default_mode)


def add_key_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("keys")
    g.add_argument("--prefix", default="gazegrasp", help="key prefix (default: gazegrasp)")
    g.add_argument("--user", default="default", help="user (rig) name in the keys (default: default)")


def keys_from_args(args: argparse.Namespace) -> Keys:
    """The keys of ``--prefix``/``--user`` (a parser that had :func:`add_key_arguments`)."""
    return Keys(prefix=args.prefix, user=args.user)


ZENOH_MODES = ("peer", "client", "router")
LOOPBACK_LISTEN = "tcp/127.0.0.1:0"  # a free loopback port, chosen by the OS


def parse_cfg_item(item: str) -> tuple[str, str]:
    """``"KEY:VALUE"`` (``--cfg``) -> ``(KEY, VALUE)``; a :class:`peers.errors.UsageError` without a colon or key."""
    from peers.errors import UsageError

    key, sep, value = item.partition(":")
    if not sep or not key:
        raise UsageError(f"--cfg expects KEY:VALUE, got {item!r}")
    return key, value


@dataclass(frozen=True)
class ZenohOptions:
    """The Zenoh flags of one peer, read once at the argparse boundary (:meth:`from_args`).

    ``mode`` None means the ``-c`` file's mode if a file is given, else ``default_mode`` (``peer``, or ``router``
    for ``gazegrasp router``). ``cfg``: ``(KEY, VALUE)`` pairs, VALUE in JSON5. :meth:`to_config` applies, in
    this order, the config file, then mode/connect/listen/scouting, then ``cfg`` (a later source wins)."""

    mode: str | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config: str | None = None
    multicast_scouting: bool = True
    cfg: tuple[tuple[str, str], ...] = ()
    default_mode: str = "peer"

    def __post_init__(self) -> None:
        for mode in (self.mode, self.default_mode):
            if mode is not None and mode not in ZENOH_MODES:
                raise ValueError(f"zenoh mode {mode!r} is not one of {ZENOH_MODES}")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ZenohOptions:
        """From a namespace parsed by a parser that had :func:`add_zenoh_arguments` (UsageError on a bad --cfg)."""
        return cls(mode=args.mode, connect=tuple(args.connect), listen=tuple(args.listen), config=args.config,
                   multicast_scouting=not args.no_multicast_scouting,
                   cfg=tuple(parse_cfg_item(item) for item in args.cfg), default_mode=args.zenoh_default_mode)

    @classmethod
    def loopback(cls, connect: str | None, mode: str = "peer") -> ZenohOptions:
        """Loopback only, multicast scouting off: connect to ``connect`` (e.g. ``tcp/127.0.0.1:PORT``; None:
        nothing) and, in peer mode, listen on a free loopback port. How the demo, the bench and the tests attach."""
        return cls(mode=mode, connect=(connect,) if connect else (), multicast_scouting=False,
                   listen=(LOOPBACK_LISTEN,) if mode == "peer" else ())

    @property
    def effective_mode(self) -> str | None:
        """The mode the flags set (None: the config file decides)."""
        return self.mode or (None if self.config else self.default_mode)

    def to_config(self) -> zenoh.Config:
        """A ``zenoh.Config`` (UsageError naming the flag when a --cfg value is not accepted)."""
        from peers.errors import UsageError

        config = zenoh.Config.from_file(self.config) if self.config else zenoh.Config()
        if self.effective_mode:
            config.insert_json5("mode", json.dumps(self.effective_mode))
        if self.connect:
            config.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen:
            config.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if not self.multicast_scouting:
            config.insert_json5("scouting/multicast/enabled", "false")
        for key, value in self.cfg:
            try:
                config.insert_json5(key, value)
            except Exception as exc:
                raise UsageError(f"--cfg {key}:{value}: {exc}") from None
        return config

    def unreached_hint(self, config: zenoh.Config | None = None) -> str:
        """What to check when a session reached nobody: the endpoints it tried, TLS, scouting."""
        try:
            endpoints = json.loads((config or self.to_config()).get_json("connect/endpoints")) or []
        except Exception:
            endpoints = []
        hints = [f"is a router or peer running at {', '.join(endpoints)}?" if endpoints else
                 "no -e/--connect endpoint given and multicast scouting found nobody: give -e tcp/HOST:7447"]
        if any(str(e).startswith(("tls/", "quic/")) for e in endpoints) or self.config:
            hints.append(f"are the certificates in {self.config or 'the config'} the ones of this "
                         "deployment (same CA, this device's own)?")
        return "; ".join(hints)


UNREACHED_WARN_S = 5.0  # a session that reached no router or peer by then gets a warning naming the flags


def open_session(options: ZenohOptions, warn_unreached_s: float | None = UNREACHED_WARN_S) -> zenoh.Session:
    """Open a Zenoh session. Use as ``with open_session(ZenohOptions.from_args(args)) as session:``.

    A session Zenoh cannot open (bad ``-c`` file, unreadable certificates, no router for a client) is a
    :class:`peers.errors.RuntimeFailure` (one line, exit 1) naming the flags to check. A session (not a
    router) that has reached no router and no peer after ``warn_unreached_s`` seconds prints one warning
    naming the likely causes (Zenoh keeps trying; the warning is printed once)."""
    from peers.errors import RuntimeFailure

    try:
        config = options.to_config()
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        text = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(exc)).strip()  # drop the Rust source location
        source = f"-c {options.config}" if options.config else "-e/-l/--cfg"
        raise RuntimeFailure(f"cannot open a Zenoh session ({text}); {options.unreached_hint()} (check {source})"
                             ) from None
    if warn_unreached_s is not None and _mode_of(config) != "router":
        _warn_if_unreached(session, options.unreached_hint(config), warn_unreached_s)
    return session


def _mode_of(config: zenoh.Config) -> str:
    try:
        return str(json.loads(config.get_json("mode")))
    except Exception:
        return "peer"


def _warn_if_unreached(session: zenoh.Session, hint: str, after_s: float) -> None:
    def check() -> None:
        try:
            if session.is_closed():
                return
            info = session.info
            if list(info.routers_zid()) or list(info.peers_zid()):
                return
        except Exception:  # session closing under us
            return
        LOG.warning(f"warning: this Zenoh session reached no router and no peer after {after_s:g} s (still trying): "
                    f"{hint}")

    timer = threading.Timer(after_s, check)
    timer.daemon = True
    timer.start()


def open_loopback_session(port: int) -> zenoh.Session:
    """A peer session connected to a router on ``127.0.0.1:port``, listening on a free loopback port, multicast
    scouting off: how the demo and the bench attach their own observers."""
    return open_session(ZenohOptions.loopback(f"tcp/127.0.0.1:{port}"))


# --------------------------------------------------------------------------------------------- shutdown
class Shutdown:
    """SIGINT/SIGTERM -> ``event``; restores the previous handlers on exit. Main thread only."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self._previous: dict[int, Any] = {}
        self.signal: int | None = None

    def _handle(self, signum, _frame) -> None:
        self.signal = signum
        self.event.set()

    def __enter__(self) -> Shutdown:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *_exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    @property
    def requested(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self.event.wait(timeout)


# --------------------------------------------------------------------------------------------- stats
class StreamStats:
    """Per-stream counters and rates (messages/s and samples/s over the last ``window_s``)."""

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._lock = threading.Lock()
        self._s: dict[str, dict[str, Any]] = {}
        self._times: dict[str, deque] = {}
        self.counters: dict[str, int] = {}  # free counters (e.g. "sent.emg", "dropped.emg")

    def _stream(self, stream: str) -> dict[str, Any]:
        s = self._s.get(stream)
        if s is None:
            s = self._s[stream] = {"sent": 0, "received": 0, "rejected": 0, "rejected_by": {},
                                   "handler_errors": 0, "gaps": 0, "missing": 0, "bytes": 0, "samples": 0,
                                   "last_seq": None, "last_error": "", "last_t": None}
            self._times[stream] = deque()
        return s

    def sent(self, stream: str, nbytes: int = 0, samples: int = 1) -> None:
        """A message this peer published (counted and included in the stream's rate)."""
        self.received(stream, nbytes, samples, _field="sent")

    def received(self, stream: str, nbytes: int = 0, samples: int = 1, seq: int | None = None,
                 t: float | None = None, _field: str = "received") -> None:
        with self._lock:
            s = self._stream(stream)
            s[_field] += 1
            s["bytes"] += nbytes
            s["samples"] += samples
            if seq is not None:
                last = s["last_seq"]
                if last is not None and seq != last + 1:
                    s["gaps"] += 1
                    if seq > last + 1:
                        s["missing"] += seq - last - 1
                s["last_seq"] = seq
            if t is not None:
                s["last_t"] = t
            times = self._times[stream]
            tnow = now()
            times.append((tnow, samples))
            while times and times[0][0] < tnow - self.window_s:
                times.popleft()

    def rejected(self, stream: str, detail: str, reason: str | None = None) -> None:
        """A message of ``stream`` refused: counted in total and under ``reason`` (a short name, e.g.
        ``malformed``; default: the one :func:`rejection_reason` reads from a wire error text), ``detail`` kept
        as the stream's last error."""
        reason = reason or rejection_reason(detail)
        with self._lock:
            s = self._stream(stream)
            s["rejected"] += 1
            s["rejected_by"][reason] = s["rejected_by"].get(reason, 0) + 1
            s["last_error"] = detail[:200]

    def handler_error(self, stream: str, detail: str) -> None:
        """This peer's own code failed on a valid message of ``stream`` (a bug, not bad input): counted apart."""
        with self._lock:
            s = self._stream(stream)
            s["handler_errors"] += 1
            s["last_error"] = detail[:200]

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] = self.counters.get(name, 0) + n

    def rates(self) -> dict[str, dict[str, float]]:
        with self._lock:
            tnow = now()
            out = {}
            for stream, times in self._times.items():
                while times and times[0][0] < tnow - self.window_s:
                    times.popleft()
                out[stream] = {"msg_hz": len(times) / self.window_s,
                               "sample_hz": sum(n for _, n in times) / self.window_s}
            return out

    def snapshot(self) -> dict[str, Any]:
        rates = self.rates()
        with self._lock:
            return {"streams": {k: {**v, "rejected_by": dict(v["rejected_by"]), **rates.get(k, {})}
                                for k, v in self._s.items()},
                    "counters": dict(self.counters)}

    def totals(self) -> dict[str, int]:
        """Rejected and handler-error counts summed over the streams (for summaries)."""
        with self._lock:
            return {"rejected": sum(s["rejected"] for s in self._s.values()),
                    "handler_errors": sum(s["handler_errors"] for s in self._s.values())}

    def health_fields(self) -> tuple[dict[str, int], dict[str, float]]:
        """Health counters (``received.S``, ``rejected.S`` (total), ``rejected_by.S.REASON``,
        ``handler_errors.S``, ``gaps.S``, ... where non-zero) and rates (``S``: messages/s)."""
        snap = self.snapshot()
        counters = dict(snap["counters"])
        rates = {}
        for stream, s in snap["streams"].items():
            for name in ("sent", "received", "rejected", "handler_errors", "gaps", "missing"):
                if s[name]:
                    counters[f"{name}.{stream}"] = int(s[name])
            for reason, n in s["rejected_by"].items():
                counters[f"rejected_by.{stream}.{reason}"] = int(n)
            rates[stream] = float(s["msg_hz"])
        return counters, rates


# --------------------------------------------------------------------------------------------- subscribing
Decoder = Callable[[bytes], Any]


class Rejected(Exception):
    """Raised by a message handler for a valid wire message it refuses (e.g. an EMG rate that changed): counted
    as a rejection under ``reason`` (a short name), not as a handler error."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(detail or reason)
        self.reason, self.detail = reason, detail or reason


def rejection_reason(detail: str) -> str:
    """The short reason of an :class:`edge.wire.WireError` text (``"emg: malformed msgpack (...)"`` ->
    ``malformed``): ``oversize``, ``malformed``, ``version``, ``kind``, ``invalid`` (a field out of range, of
    the wrong type or shape, or not finite)."""
    head, _, rest = detail.partition(": ")
    if "." not in head and rest:
        if rest.startswith(("payload of", "payload must be bytes")):
            return "oversize" if rest.startswith("payload of") else "malformed"
        if rest.startswith(("malformed msgpack", "payload must be a msgpack map")):
            return "malformed"
        if rest.startswith("unsupported wire version"):
            return "version"
        if rest.startswith("message kind is"):
            return "kind"
    return "invalid"


@dataclass(frozen=True, slots=True)
class Received:
    """One decoded message as a handler sees it: ``t`` = this machine's monotonic time on receipt (s, taken
    before decoding), ``stream`` the name it is counted under, ``payload`` the raw bytes, ``attachment`` the
    sample's attachment bytes (None without one)."""

    key: str
    stream: str
    msg: Any
    t: float
    payload: bytes
    attachment: bytes | None = None


class Receiver:
    """Decode wire messages, count them in a :class:`StreamStats`, hand the valid ones to ``handler``.

    The one subscriber path of every peer: use it as a Zenoh callback (``session.declare_subscriber(key,
    receiver)``, or :func:`subscribe_decoded`), or call :meth:`receive` with bytes taken off a queue.

    - ``stream`` + ``decoder`` for one key, or ``route(key) -> (stream, decoder) | None`` for a wildcard
      subscription (a key routed to None is ignored, not counted).
    - Rejections, counted by reason and never raised into Zenoh's thread: a :class:`edge.wire.WireError`
      (reason from :func:`rejection_reason`), any other exception of the decoder (``undecodable``), a failed
      ``verify(received) -> reason | None`` (e.g. the command signature: ``origin.<reason>``), and a
      :class:`Rejected` raised by the handler. ``on_reject(stream, reason)`` is told of each.
    - Any other exception of the handler is a bug of this peer, not bad input: counted as a handler error
      (``handler_errors.<stream>`` in health), the first of each stream printed with its traceback.
    """

    def __init__(self, stats: StreamStats, handler: Callable[[Received], None] | None, *,
                 stream: str | None = None, decoder: Decoder | None = None,
                 route: Callable[[str], tuple[str, Decoder] | None] | None = None,
                 verify: Callable[[Received], str | None] | None = None,
                 on_reject: Callable[[str, str], None] | None = None, clock: Callable[[], float] = now) -> None:
        if route is None:
            if stream is None or decoder is None:
                raise TypeError("Receiver needs stream and decoder, or route")
            fixed = (stream, decoder)
            route = lambda _key: fixed  # noqa: E731
        self.stats, self.handler, self.route, self.verify = stats, handler, route, verify
        self.on_reject, self.clock = on_reject, clock
        self._reported: set[str] = set()

    def __call__(self, sample: zenoh.Sample) -> Received | None:
        t = self.clock()
        try:
            payload = sample.payload.to_bytes()
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        except Exception as exc:  # a sample whose bytes cannot be read: never raised into Zenoh's thread
            routed = self.route(str(sample.key_expr))
            if routed is not None:
                self._reject(routed[0], "undecodable", f"{type(exc).__name__}: {exc}")
            return None
        return self.receive(str(sample.key_expr), payload, t, attachment)

    def receive(self, key: str, payload: bytes, t: float, attachment: bytes | None = None) -> Received | None:
        """Decode, count and handle one message received at ``t`` (monotonic s); the message if it was
        accepted (the handler may still have failed on it), None if rejected or not routed."""
        routed = self.route(key)
        if routed is None:
            return None
        stream, decoder = routed
        try:
            msg = decoder(payload)
        except wire.WireError as exc:
            self._reject(stream, rejection_reason(str(exc)), str(exc))
            return None
        except Exception as exc:  # the decoder choked on input it did not foresee: still bad input
            self._reject(stream, "undecodable", f"{type(exc).__name__}: {exc}")
            return None
        rx = Received(key, stream, msg, t, payload, attachment)
        if self.verify is not None:
            try:
                why = self.verify(rx)
            except Exception as exc:  # the check itself failed: this peer's bug, and the message is not trusted
                self._handler_error(stream, exc)
                return None
            if why is not None:
                self._reject(stream, f"origin.{why}", f"origin: {why}")
                return None
        self.stats.received(stream, len(payload), _n_samples(msg), getattr(msg, "seq", None))
        if self.handler is not None:
            try:
                self.handler(rx)
            except Rejected as exc:
                self._reject(stream, exc.reason, exc.detail)
            except Exception as exc:
                self._handler_error(stream, exc)
        return rx

    def _reject(self, stream: str, reason: str, detail: str) -> None:
        self.stats.rejected(stream, detail, reason)
        if self.on_reject is not None:
            try:
                self.on_reject(stream, reason)
            except Exception as exc:
                self._handler_error(stream, exc)

    def _handler_error(self, stream: str, exc: Exception) -> None:
        self.stats.handler_error(stream, f"{type(exc).__name__}: {exc}")
        if stream not in self._reported:  # one traceback per stream; the count says the rest
            self._reported.add(stream)
            traceback.print_exception(exc, file=sys.stderr)


def subscribe_decoded(session: zenoh.Session, key: str, stats: StreamStats,
                      handler: Callable[[Received], None] | None, **options: Any) -> zenoh.Subscriber:
    """``session.declare_subscriber(key, Receiver(stats, handler, **options))`` (options: see :class:`Receiver`)."""
    return session.declare_subscriber(key, Receiver(stats, handler, **options))


def _n_samples(msg: Any) -> int:
    if isinstance(msg, wire.EmgChunk):
        return msg.n_samples
    if isinstance(msg, wire.GazeSamples):
        return len(msg.t)
    return 1


# --------------------------------------------------------------------------------------------- presence, health
def declare_presence(session: zenoh.Session, keys: Keys, device: str) -> zenoh.LivelinessToken:
    return session.liveliness().declare_token(keys.alive(device))


class HealthReporter:
    """Publishes the peer's Health (counters and rates from ``stats``) every ``interval_s`` on a thread."""

    def __init__(self, session: zenoh.Session, keys: Keys, device: str, stats: StreamStats,
                 interval_s: float = 1.0, status: Callable[[], tuple[str, str]] | None = None,
                 extra_counters: Callable[[], dict[str, int]] | None = None) -> None:
        self.session, self.device, self.stats, self.interval_s = session, device, stats, interval_s
        self.status, self.extra_counters = status, extra_counters
        self.key = keys.health(device)
        self.started = now()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"health-{device}", daemon=True)

    def start(self) -> HealthReporter:
        self._thread.start()
        return self

    def message(self) -> wire.Health:
        counters, rates = self.stats.health_fields()
        if self.extra_counters is not None:
            counters.update(self.extra_counters())
        status, text = self.status() if self.status else ("ok", "")
        return wire.Health(self.device, now(), now() - self.started, status, counters, rates, text)

    def publish(self) -> None:
        try:
            self.session.put(self.key, wire.encode_health(self.message()))
        except Exception as exc:  # session closing: not fatal
            LOG.warning(f"health publish failed: {exc!r}")

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.publish()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


# --------------------------------------------------------------------------------------------- clock
def serve_clock(session: zenoh.Session, key: str, clock: Callable[[], float],
                stats: StreamStats | None = None) -> zenoh.Queryable:
    """Queryable answering ClockProbe with ClockReply(t1=receive, t2=reply) on the device ``clock``."""

    def on_query(query: zenoh.Query) -> None:
        t1 = clock()
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            probe = wire.decode_clock_probe(payload)
        except wire.WireError as exc:
            if stats:
                stats.rejected("clock", str(exc))
            query.reply_err(str(exc).encode())
            return
        if stats:
            stats.received("clock", len(payload))
        query.reply(key, wire.encode_clock_reply(wire.ClockReply(probe.id, probe.t0, t1, clock())))

    return session.declare_queryable(key, on_query)


class ClockClient:
    """Probes ``key`` (a device's clock queryable) in bursts and feeds a ClockSync, on a daemon thread.

    ``sync.ready`` turns True on the first good probe (a provisional estimate, see ``run_burst``); ``settled``
    once a whole burst's best probe was used. A session's first query is often slow and lopsided (we measured
    first-probe errors of 1-60 ms on a loaded host, then 0.1 ms), so consumers that write mapped times for good
    (the recorder) wait for ``settled``."""

    def __init__(self, session: zenoh.Session, key: str, sync: ClockSync | None = None, interval_s: float = 2.0,
                 burst: int = 8, spacing_s: float = 0.064, timeout_s: float = 0.5,
                 stats: StreamStats | None = None, stream: str = "clock") -> None:
        self.session, self.key = session, key
        self.sync = sync or ClockSync()
        self.interval_s, self.burst, self.spacing_s, self.timeout_s = interval_s, burst, spacing_s, timeout_s
        self.stats, self.stream = stats, stream
        self.unsynced_interval_s = 0.05  # until the first burst: samples wait for it (a probe to nobody is cheap)
        self.settled = False
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()  # set by stop() and resync(): probe now
        self._next_id = 0
        self._thread = threading.Thread(target=self._run, name=f"clock-{key}", daemon=True)

    def start(self) -> ClockClient:
        self._thread.start()
        return self

    def probe(self) -> ProbeResult | None:
        """One probe (blocking, ≤ timeout). None if the device did not answer validly."""
        self._next_id += 1
        t0 = now()
        try:
            replies = self.session.get(self.key, payload=wire.encode_clock_probe(wire.ClockProbe(self._next_id, t0)),
                                       timeout=self.timeout_s)
            for reply in replies:
                t3 = now()
                if reply.ok is None:
                    continue
                msg = wire.decode_clock_reply(reply.ok.payload.to_bytes())
                if msg.id == self._next_id and msg.t0 == t0:
                    return ProbeResult(t0, msg.t1, msg.t2, t3)
        except wire.WireError as exc:
            if self.stats:
                self.stats.rejected(self.stream, str(exc))
        except Exception as exc:  # session closed while probing
            if not self._stop.is_set():
                LOG.warning(f"clock probe {self.key}: {exc!r}")
        return None

    def run_burst(self) -> bool:
        """One burst of probes. While unsynced, the first good probe is used at once (error <= its rtt / 2,
        ~0.1 ms on a LAN): samples held for the first sync then wait one round trip, not a whole burst."""
        probes = []
        used_first = False
        for i in range(self.burst):
            if self._stop.is_set():
                return False
            p = self.probe()
            if p is None:
                break  # device absent or not answering: don't spend the burst on timeouts
            probes.append(p)
            if i == 0 and not self.sync.ready:
                with self.lock:
                    used_first = self.sync.add_burst([p])
            if i + 1 < self.burst:
                self._stop.wait(self.spacing_s)
        rest = probes[1:] if used_first else probes
        with self.lock:
            used_rest = self.sync.add_burst(rest) if rest else False
            self.settled = self.settled or used_rest
        return used_rest or used_first

    def resync(self) -> None:
        """Forget the estimate (the device restarted: its clock may have stepped) and probe at once; until the
        next burst ``sync.ready`` is False, so consumers hold the device's samples instead of mis-mapping them."""
        with self.lock:
            self.sync = ClockSync(self.sync.params)
            self.settled = False
        self._wake.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            started = now()
            self.run_burst()
            interval = self.interval_s if self.sync.ready else min(self.interval_s, self.unsynced_interval_s)
            self._wake.wait(max(0.0, interval - (now() - started)))
            self._wake.clear()

    def to_local(self, device_t):
        with self.lock:
            return self.sync.to_local(device_t)

    def snapshot(self) -> dict:
        with self.lock:
            return self.sync.snapshot()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=3.0)


class LatencyHistogram:
    """Percentiles of a long-running latency series (seconds) in bounded memory.

    A fixed log-spaced histogram (1 us to 100 s, bins 1 % wide) plus the exact maximum: a day-long session
    (millions of values) keeps a few kB, where a list of floats grows ~32 bytes a value. ``percentile(q)``
    is the upper edge of the bin holding the q-th percentile (within 1 %), never above the maximum.
    """

    _EDGES = [1e-6 * 1.01**i for i in range(1853)]  # ratio 1.01 between edges, to ~100 s

    def __init__(self) -> None:
        self._counts = [0] * (len(self._EDGES) + 1)  # [0]: below 1 us (or negative), [-1]: above 100 s
        self.max = -math.inf
        self.n = 0

    def add(self, value_s: float) -> None:
        self._counts[bisect.bisect_right(self._EDGES, value_s)] += 1
        self.max = max(self.max, value_s)
        self.n += 1

    def percentile(self, q: float) -> float | None:
        if not self.n:
            return None
        i = bisect.bisect_left(list(itertools.accumulate(self._counts)), q / 100.0 * self.n)
        edge = self._EDGES[i] if i < len(self._EDGES) else self.max  # bin i: [EDGES[i-1], EDGES[i])
        return float(min(edge, self.max))

