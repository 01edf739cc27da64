"""``gazegrasp certs``: a user's CA, one certificate per device, and the secure-profile Zenoh configs.

Example (loopback)::

    gazegrasp certs --user alice --out secure/alice
    gazegrasp router -c secure/alice/router/zenoh.json5
    gazegrasp armband -c secure/alice/armband/zenoh.json5 --user alice ...

Layout written (see :mod:`peers.security`): ``ca.pem``, ``ca.key`` (keep it offline), and per device
``<device>/ca.pem``, ``<device>/cert.pem``, ``<device>/key.pem`` (0600), ``<device>/zenoh.json5`` (+
``actuator/fusion-cert.pem``). Copy each device's directory to that device (``--deploy-dir`` sets the
directory the configs name there).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from edge.access_control import ROLE_NAMES, common_name, parse_devices
from peers.security import DEFAULT_ROUTER_PORT, load_cert, load_key, write_deployment

DEFAULT_DEVICES = "router,armband,glasses,fusion,actuator,recorder,monitor,protocol,admin"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--user", required=True, help="user (rig) the certificates are for (a key chunk)")
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--devices", default=DEFAULT_DEVICES,
                        help=f"comma-separated device names, each optionally NAME:ROLE, roles {ROLE_NAMES} "
                             f"(default {DEFAULT_DEVICES})")
    parser.add_argument("--prefix", default="gazegrasp", help="key prefix (default gazegrasp)")
    parser.add_argument("--router", default=f"127.0.0.1:{DEFAULT_ROUTER_PORT}",
                        help="HOST:PORT the devices connect to (default 127.0.0.1:7447)")
    parser.add_argument("--router-listen", default=None,
                        help="HOST:PORT the router listens on (default: 0.0.0.0 or loopback, --router's port)")
    parser.add_argument("--peer-listen", default="127.0.0.1:0",
                        help="HOST:PORT peers listen on for direct links (default 127.0.0.1:0; use 0.0.0.0:0 "
                             "across devices)")
    parser.add_argument("--host", action="append", default=[], metavar="DEVICE=NAME",
                        help="extra certificate name/address of a device (repeatable), e.g. router=10.0.0.2")
    parser.add_argument("--mode", choices=("peer", "client"), default="peer",
                        help="devices' Zenoh mode: peer (direct links, rules in every node) or client (star)")
    parser.add_argument("--deploy-dir", default=None,
                        help="directory a device's files will live in on the device; {device} is replaced by the "
                             "device name, e.g. /etc/gazegrasp/{device} (default: OUT/<device>, absolute)")
    parser.add_argument("--no-verify-name", action="store_true",
                        help="don't check the peer's address against its certificate names (the CA and "
                             "the access rules still apply); for devices with changing addresses")
    parser.add_argument("--days", type=float, default=825.0, help="device certificate validity (days)")
    parser.add_argument("--reuse-ca", action="store_true", help="keep OUT/ca.pem + ca.key, re-issue devices")
    parser.add_argument("--force", action="store_true", help="overwrite an existing CA in OUT")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")


def _hosts(specs: list[str]) -> dict[str, tuple[str, ...]]:
    out: dict[str, list[str]] = {}
    for spec in specs:
        device, sep, name = spec.partition("=")
        if not sep or not device or not name:
            raise ValueError(f"--host expects DEVICE=NAME, got {spec!r}")
        out.setdefault(device, []).append(name)
    return {k: tuple(v) for k, v in out.items()}


def main(args: argparse.Namespace) -> int:
    try:
        devices = parse_devices([d.strip() for d in args.devices.split(",") if d.strip()])
        hosts = _hosts(args.host)
        ca = None
        if (args.out / "ca.pem").exists():
            if args.reuse_ca:
                ca = (load_key(args.out / "ca.key"), load_cert(args.out / "ca.pem"))
            elif not args.force:
                raise ValueError(f"{args.out / 'ca.pem'} exists: pass --reuse-ca to keep it or --force to replace")
        dep = write_deployment(args.out, args.user, devices, prefix=args.prefix, router=args.router,
                               router_listen=args.router_listen, peer_listen=args.peer_listen, hosts=hosts,
                               deploy_dir=args.deploy_dir, verify_name=not args.no_verify_name,
                               peer_mode=args.mode, days=args.days, ca=ca)
    except (ValueError, OSError) as exc:
        print(f"gazegrasp certs: {exc}", file=sys.stderr)
        return 2
    summary = {"user": dep.user, "out": str(dep.out), "ca": str(dep.out / "ca.pem"), "router": dep.router,
               "devices": {d: {"role": r, "common_name": common_name(dep.user, d),
                               "config": str(dep.config_path(d))} for d, r in dep.devices.items()}}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"CA for user {dep.user!r}: {summary['ca']} (keep {dep.out / 'ca.key'} off the devices)")
        for d, info in summary["devices"].items():
            print(f"  {d:10s} {info['role']:9s} {info['common_name']:32s} -c {info['config']}")
    return 0
