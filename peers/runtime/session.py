"""The Zenoh session of a peer: its flags, :class:`ZenohOptions`, :func:`open_session`, :func:`open_loopback_session`.

Flags (zenoh-python example conventions) — ``add_zenoh_arguments(parser)``:
``-m/--mode peer|client|router``, ``-e/--connect ENDPOINT`` (repeatable), ``-l/--listen ENDPOINT``
(repeatable), ``-c/--config FILE`` (JSON5 Zenoh config), ``--no-multicast-scouting``, ``--cfg KEY:VALUE``
(repeatable; VALUE is JSON5, e.g. ``--cfg 'transport/unicast/max_links:2'``). Precedence: config file, then
mode/connect/listen/scouting flags, then ``--cfg``. ``add_key_arguments(parser)``: ``--prefix``, ``--user``.
argparse stays at the boundary: a command's ``main(args)`` turns the flags into ``ZenohOptions.from_args(args)``
(a frozen dataclass; ``ZenohOptions.loopback(endpoint)`` for the demo, bench and tests) and
``keys_from_args(args)``; nothing below reads an ``argparse.Namespace``.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import threading
from dataclasses import dataclass

import zenoh

from edge.keys import Keys

LOG = logging.getLogger(__name__)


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
    """``"KEY:VALUE"`` (``--cfg``) -> ``(KEY, VALUE)``; a :class:`peers.runtime.errors.UsageError` without a colon
    or key."""
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.errors import UsageError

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
        # imported here, not at the top: keeps start-up fast
        from peers.runtime.errors import UsageError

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
    :class:`peers.runtime.errors.RuntimeFailure` (one line, exit 1) naming the flags to check. A session (not a
    router) that has reached no router and no peer after ``warn_unreached_s`` seconds prints one warning
    naming the likely causes (Zenoh keeps trying; the warning is printed once)."""
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.errors import RuntimeFailure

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
