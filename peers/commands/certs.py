"""``gazegrasp certs``: a user's CA, one certificate per device, and the secure-profile Zenoh configs.

Example (loopback)::

    gazegrasp certs --user alice --out secure/alice
    gazegrasp router -c secure/alice/router/zenoh.json5
    gazegrasp armband -c secure/alice/armband/zenoh.json5 --user alice ...

Several users on one router (:mod:`peers.runtime.site`)::

    gazegrasp certs --user bob --out secure/bob --join secure/alice   # bob's CA and devices, alice's router
    gazegrasp certs --revoke bob glasses --out secure/alice            # lock out a lost device
    gazegrasp certs --remove-user bob --out secure/alice               # take a user off the router

``--revoke`` and ``--remove-user`` take the site (the deployment holding the router) as ``--out`` and print
which devices must be redeployed (their ``zenoh.json5``; certificates are unchanged).

Layout written (see :mod:`peers.runtime.security`): ``ca.pem``, ``ca.key`` (keep it offline), and per device
``<device>/ca.pem``, ``<device>/cert.pem``, ``<device>/key.pem`` (0600), ``<device>/zenoh.json5`` (+
``actuator/fusion-cert.pem``). Copy each device's directory to that device (``--deploy-dir`` sets the
directory the configs name there).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from edge.access_control import ROLE_NAMES, parse_devices
from peers.runtime import site
from peers.runtime.security import DEFAULT_ROUTER_PORT, RECORD, load_cert, load_key, load_record, write_deployment

DEFAULT_DEVICES = "router,armband,glasses,fusion,actuator,recorder,monitor,protocol,admin"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--user", default=None, help="user (rig) the certificates are for (a key chunk)")
    parser.add_argument("--out", required=True, type=Path,
                        help="output directory (with --revoke / --remove-user: the site, which holds the router)")
    parser.add_argument("--devices", default=None,
                        help=f"comma-separated device names, each optionally NAME:ROLE, roles {ROLE_NAMES} "
                             f"(default {DEFAULT_DEVICES}; with --join the same without the router)")
    parser.add_argument("--join", type=Path, default=None, metavar="SITE",
                        help="the new user's devices use the router of the deployment SITE (CA bundle and access "
                             "rules of SITE's router updated)")
    parser.add_argument("--revoke", nargs=2, metavar=("USER", "DEVICE"), default=None,
                        help="lock out a lost device of USER in the site --out; prints the devices to redeploy")
    parser.add_argument("--remove-user", metavar="USER", default=None, help="take USER off the site --out")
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


def _site_change(args: argparse.Namespace) -> int:
    """--revoke / --remove-user on the site --out: what changed and what to redeploy."""
    if args.revoke:
        result = site.revoke(args.out, *args.revoke)
        what = f"revoked {result['revoked']['common_name']}"
    else:
        result = site.remove_user(args.out, args.remove_user)
        what = f"removed user {args.remove_user!r} from the router"
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{what}; redeploy these devices' zenoh.json5 (certificates unchanged), then restart them:")
        for user, devices in result["redeploy"].items():
            print(f"  {user}: {', '.join(devices)}")
        if args.revoke:
            print(f"a replacement: gazegrasp certs --user {args.revoke[0]} --out <its deployment> --reuse-ca "
                  f"--devices {args.revoke[1]} (a new generation of its certificate name)")
    return 0


def main(args: argparse.Namespace) -> int:
    try:
        if args.revoke or args.remove_user:
            if args.revoke and args.remove_user:
                raise ValueError("--revoke and --remove-user are separate changes: one at a time")
            return _site_change(args)
        if not args.user:
            raise ValueError("--user is required (except with --revoke / --remove-user)")
        default = ",".join(d for d in DEFAULT_DEVICES.split(",") if d != "router") if args.join else DEFAULT_DEVICES
        devices = parse_devices([d.strip() for d in (args.devices or default).split(",") if d.strip()])
        hosts = _hosts(args.host)
        ca = None
        if (args.out / "ca.pem").exists():
            if args.reuse_ca:
                ca = (load_key(args.out / "ca.key"), load_cert(args.out / "ca.pem"))
            elif not args.force:
                raise ValueError(f"{args.out / 'ca.pem'} exists: pass --reuse-ca to keep it or --force to replace")
        kw = dict(prefix=args.prefix, peer_listen=args.peer_listen, hosts=hosts, deploy_dir=args.deploy_dir,
                  verify_name=not args.no_verify_name, peer_mode=args.mode, days=args.days, ca=ca)
        if args.join:
            dep = site.join(args.join, args.out, args.user, devices, **kw)
        else:
            if ca is not None and (args.out / RECORD).exists() and load_record(args.out).get("router_cn"):
                raise ValueError(f"{args.out} uses another deployment's router: pass --join SITE")
            dep = write_deployment(args.out, args.user, devices, router=args.router,
                                   router_listen=args.router_listen, **kw)
            if (args.out / site.SITE).exists():
                site.write_router(args.out)  # other users' rules stay in the router's config
    except (ValueError, OSError) as exc:
        print(f"gazegrasp certs: {exc}", file=sys.stderr)
        return 2
    summary = {"user": dep.user, "out": str(dep.out), "ca": str(dep.out / "ca.pem"), "router": dep.router,
               "devices": {d: {"role": r, "common_name": load_record(dep.out)["names"][d],
                               "config": str(dep.config_path(d))} for d, r in dep.devices.items()}}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"CA for user {dep.user!r}: {summary['ca']} (keep {dep.out / 'ca.key'} off the devices)")
        for d, info in summary["devices"].items():
            print(f"  {d:10s} {info['role']:9s} {info['common_name']:32s} -c {info['config']}")
        if args.join:
            print(f"router of {args.join} updated (CA bundle, merged rules): redeploy its router directory and "
                  "restart the router")
    return 0
