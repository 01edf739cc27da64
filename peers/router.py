"""``gazegrasp router``: a Zenoh router run from the Python package (no zenohd binary needed).

Default listen endpoint is ``tcp/[::]:7447`` (Zenoh's router default) unless ``-l`` or the ``-c`` file gives
others; the ready line reports the endpoints really configured (e.g. ``tls/0.0.0.0:7447`` under ``-c``). Peers and
clients on other devices connect with ``-e tcp/<router-ip>:7447``. With ``--json`` one line
``{"zid": ..., "listen": [...]}`` is printed on stdout once the router is up (tests wait for it).
Stops cleanly on SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import logging

from peers.runtime.session import ZenohOptions, add_zenoh_arguments, open_session
from peers.runtime.signals import Shutdown

LOG = logging.getLogger(__name__)

ZENOH_ROUTER_DEFAULT_LISTEN = "tcp/[::]:7447"


def listen_endpoints(options: ZenohOptions) -> list[str]:
    """The endpoints the router listens on: from -l, else from the -c file, else Zenoh's router default."""
    try:
        configured = json.loads(options.to_config().get_json("listen/endpoints"))
    except Exception:
        configured = None
    if isinstance(configured, dict):  # per-mode form {"router": [...], "peer": [...]}
        configured = configured.get("router")
    return [str(e) for e in configured] if configured else [ZENOH_ROUTER_DEFAULT_LISTEN]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser, default_mode="router")
    parser.add_argument("--json", action="store_true", help="print one JSON line when ready")


def main(args: argparse.Namespace) -> int:
    options = ZenohOptions.from_args(args)
    with Shutdown() as shutdown, open_session(options) as session:
        info = {"zid": str(session.zid()), "listen": listen_endpoints(options)}
        if args.json:
            print(json.dumps(info), flush=True)
        LOG.info(f"gazegrasp router {info['zid']} listening on {', '.join(info['listen'])}")
        shutdown.wait()
    return 0
