"""``gazegrasp dashboard``: a live web page of one user's system, served by a Zenoh peer of its own.

The page shows the peers present and their health, per-stream rates, gaps and rejections, device clock
offsets, degraded modes and alerts; EMG traces of every channel (min/max decimated here to ``--trace-hz``),
AvgRmsEmg with the Bollinger score and onset marks (:mod:`edge.onsets`, computed here causally); the latest
scene frame (pulled through the glasses' frame query at ``--frame-hz`` at most) with the gaze point and the
fixation, and the last segmented fixation's frame with its contour and the CNN patch box (from
``P/U/fusion/segment``); the grasp command timeline (with the true grasp beside it when ``--truth`` names the
replayed recording or replay plan), the current command's class scores, cues and model id, command latency
percentiles; the actuator's posture and safety events; the protocol's cue (large) when a protocol peer runs.
Details: :mod:`peers.dashboard.hub` (Zenoh side), :mod:`peers.dashboard.server` (web side).

Options: the zenoh-python flags, ``--prefix``/``--user``; ``--http HOST:PORT`` (default 127.0.0.1:8080; port 0
picks a free one; the URL is printed on stderr); ``--token T`` (``auto``: a random one, printed; or
``$GAZEGRASP_DASHBOARD_TOKEN``) is required to bind anywhere but loopback, and then every data request needs
it (the page asks for it, or takes ``#token=T`` from its URL); ``--duration S`` stops after S s; ``--json``
prints a summary on exit.

Cheap for the system: its own process; subscriptions never block (callbacks only decode and keep the latest
value or append to a bounded queue), frames are pulled at a bounded rate (never the 25 Hz stream), and a slow
or disconnected browser skips updates instead of queueing them.
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import json
import logging
import os
import resource
import secrets
import signal
import socket
import threading
import time

from peers.runtime.errors import UsageError
from peers.runtime.health import HealthReporter, declare_presence
from peers.runtime.session import ZenohOptions, add_key_arguments, add_zenoh_arguments, keys_from_args, open_session
from peers.runtime.stats import StreamStats

LOG = logging.getLogger(__name__)

TOKEN_ENV = "GAZEGRASP_DASHBOARD_TOKEN"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # imported here, not at the top: keeps start-up fast
    from peers.dashboard.hub import HubParams

    add_zenoh_arguments(parser)
    add_key_arguments(parser)
    d = HubParams()
    parser.add_argument("--http", default="127.0.0.1:8080", metavar="HOST:PORT",
                        help="address of the web page (default 127.0.0.1:8080; any other host needs --token)")
    parser.add_argument("--token", default=None,
                        help=f"access token for the page's data ('auto': random, printed; default ${TOKEN_ENV})")
    parser.add_argument("--truth", metavar="PATH", default=None,
                        help="the replayed recording (directory/.mat) or replay plan (.json): true grasp shown")
    parser.add_argument("--truth-clock-offset", type=float, default=0.0, metavar="S",
                        help="the armband replay's --clock-offset (device time - recording time), s")
    parser.add_argument("--update-hz", type=float, default=d.update_hz, help="page updates per second")
    parser.add_argument("--trace-hz", type=float, default=d.trace_hz, help="EMG points per second per channel")
    parser.add_argument("--window", type=float, default=d.window_s, help="trace window, s")
    parser.add_argument("--frame-hz", type=float, default=d.frame_hz, help="scene frames pulled per second at most")
    parser.add_argument("--max-clients", type=int, default=64, help="browsers served at once")
    parser.add_argument("--send-timeout", type=float, default=10.0, metavar="S",
                        help="close a browser connection whose update is not taken within S s (stalled)")
    parser.add_argument("--no-clocks", dest="clocks", action="store_false", help="do not probe device clocks")
    parser.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: until a signal)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on exit")


def parse_http(value: str) -> tuple[str, int]:
    host, sep, port = str(value).rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UsageError(f"--http expects HOST:PORT (e.g. 127.0.0.1:8080), got {value!r}")
    return host, int(port)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def resolve_token(given: str | None, host: str) -> str | None:
    """The access token: ``--token`` as ``given`` (None: from the environment), ``auto`` draws one."""
    token = given if given is not None else os.environ.get(TOKEN_ENV) or None
    if token == "auto":
        token = secrets.token_urlsafe(18)
    if token is not None and (len(token) < 8 or not token.isprintable() or " " in token):
        raise UsageError("--token must be at least 8 printable characters without spaces")
    if token is None and not is_loopback(host):
        raise UsageError(f"--http {host}: serving beyond this machine needs --token (or --token auto)")
    return token


def _bind(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise UsageError(f"--http {host}:{port}: cannot listen ({exc.strerror or exc})") from None
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def _server_class():
    # imported here, not at the top: keeps start-up fast
    import uvicorn

    class Server(uvicorn.Server):
        """uvicorn's server, stopping on SIGINT/SIGTERM without re-raising the signal afterwards (uvicorn does,
        for embedding applications): a stopped dashboard exits 0 like every peer."""

        @contextlib.contextmanager
        def capture_signals(self):
            def stop(_signum, _frame) -> None:
                self.should_exit = True

            previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
            try:
                yield
            finally:
                for sig, handler in previous.items():
                    signal.signal(sig, handler)

    return Server


def main(args: argparse.Namespace) -> int:
    try:
        # imported here, not at the top: keeps start-up fast
        import uvicorn

        from peers.dashboard.server import build_app
    except ImportError as exc:
        raise UsageError(f"the dashboard needs its extra: pip install 'gazegrasp[dashboard]' ({exc})") from None
    # imported here, not at the top: keeps start-up fast
    from peers.dashboard.hub import Hub, HubParams

    _Server = _server_class()

    host, port = parse_http(args.http)
    token = resolve_token(args.token, host)
    try:
        params = HubParams(update_hz=args.update_hz, trace_hz=args.trace_hz, window_s=args.window,
                           frame_hz=args.frame_hz, probe_clocks=args.clocks)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.max_clients < 1 or args.duration < 0 or not args.send_timeout > 0:
        raise UsageError("--max-clients must be >= 1, --duration >= 0 and --send-timeout > 0")
    keys = keys_from_args(args)
    truth = None
    if args.truth:
        # imported here, not at the top: keeps start-up fast
        from peers.dashboard.truth import TruthLabels

        truth = TruthLabels.load(args.truth, args.truth_clock_offset)
    sock = _bind(host, port)
    url_host = f"[{host}]" if ":" in host else host
    url = f"http://{url_host}:{sock.getsockname()[1]}/"
    started, cpu0 = time.monotonic(), time.process_time()
    with open_session(ZenohOptions.from_args(args)) as session:
        hub = Hub(session, keys, params, truth).start()
        presence = declare_presence(session, keys, "dashboard")
        app = build_app(hub, token, send_timeout_s=args.send_timeout, max_clients=args.max_clients, hosts=(host,))
        health = HealthReporter(session, keys, "dashboard", StreamStats(), extra_counters=lambda: {
            **{f"clients.{k}": v for k, v in app.state.clients.snapshot().items()}, "emg_dropped": hub.emg_dropped,
            **hub.frame_counters}).start()
        server = _Server(uvicorn.Config(app, log_level="warning", access_log=False, ws="websockets-sansio",
                                               ws_max_size=64 * 1024, ws_ping_interval=20.0, ws_ping_timeout=20.0,
                                         timeout_graceful_shutdown=3.0))
        LOG.info(f"dashboard: serving {keys.base} on {url}" + (f"#token={token}" if token else ""))
        if args.duration > 0:
            timer = threading.Timer(args.duration, lambda: setattr(server, "should_exit", True))
            timer.daemon = True
            timer.start()
        try:
            server.run(sockets=[sock])
        finally:
            health.stop()
            presence.undeclare()
            hub.stop()
            sock.close()
    wall = time.monotonic() - started
    summary = {"device": "dashboard", "url": url, "wall_s": wall,
               "cpu_pct": 100.0 * (time.process_time() - cpu0) / wall if wall > 0 else None,
               "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
               "updates": hub.seq, "tick_cpu_s": hub.tick_cpu_s, "emg_dropped": hub.emg_dropped,
               "clients": app.state.clients.snapshot(), **hub.frame_counters}
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0
