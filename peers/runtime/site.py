"""Several users on one router: joining a deployment's router, removing a user, revoking a lost device.

A *site* is the deployment directory that holds the router (``gazegrasp certs --user alice --out site``).
Other users join it with their own CA (``gazegrasp certs --user bob --out bob --join site``); ``site.json``
in the site lists the users and their deployment directories. For the router this module keeps:

- ``router/ca.pem``: the CA bundle, every user's CA certificate: the router accepts each user's devices;
- ``router/zenoh.json5``: the users' access rules merged (:func:`edge.access_control.merge_acl`): each user's
  rules name only that user's key space and that user's certificate names, so a device of one user can
  neither read nor write any key of another, and each user's fusion peer alone publishes its grasp commands.

A joined user's devices keep their own CA: their certificates are signed by it, and their ``ca.pem`` is it plus
the CA that signed the router's certificate (the site's), so they can verify the router. Devices of two users
never link directly (each side's TLS check fails: neither trusts the other's CA for a peer link). Holders of the
site CA's key can mint the router's name: the site CA is the site's authority (keep its key offline).

Revocation (:func:`revoke`): Zenoh 1.10 has no certificate revocation lists, so a lost device is locked out by
the rules: its certificate name leaves every subject (deny by default: it may still complete a TLS handshake
but is denied every message). The rules live in the router's and in each of that user's devices' configs (peer
mode links devices directly), so those are rewritten and must be redeployed (configs only, certificates
unchanged); other users' devices are untouched. A replacement for the device (same name, ``certs --reuse-ca``)
gets a certificate with the next generation of the name (``gazegrasp:<user>:<device>:g1``): the lost
certificate stays locked out.
"""

from __future__ import annotations

import json
from pathlib import Path

from cryptography.hazmat.primitives import serialization

from edge.access_control import merge_acl, name_generation
from peers.runtime.security import (
    Deployment,
    cert_common_name,
    deployment_acl,
    load_cert,
    load_record,
    write_configs,
    write_deployment,
)

SITE = "site.json"


def _router_device(record: dict) -> str:
    routers = [d for d, r in record["devices"].items() if r == "router"]
    if not routers:
        raise ValueError(f"deployment of {record['user']!r} has no router: not a site")
    return routers[0]


def load_site(site: str | Path) -> dict[str, Path]:
    """User -> deployment directory of every user of the site (the site's own user first)."""
    site = Path(site).resolve()
    record = load_record(site)
    _router_device(record)
    users = {record["user"]: site}
    path = site / SITE
    if path.exists():
        for user, directory in json.loads(path.read_text())["users"].items():
            users.setdefault(user, (site / directory).resolve())
    return users


def _save_site(site: Path, users: dict[str, Path]) -> None:
    (site / SITE).write_text(json.dumps({"users": {u: str(d) for u, d in users.items()}}, indent=1) + "\n")


def write_router(site: str | Path) -> Path:
    """Rewrite the site router's CA bundle and merged access rules from every user's deployment."""
    site = Path(site).resolve()
    users = load_site(site)
    records = {u: load_record(d) for u, d in users.items()}
    router = _router_device(records[next(iter(users))])
    several = len(users) > 1
    acl = merge_acl([deployment_acl(records[u], id_prefix=f"{u}:" if several else "") for u in users])
    bundle, seen = b"", set()
    for directory in users.values():
        pem = load_cert(directory / "ca.pem").public_bytes(serialization.Encoding.PEM)
        if pem not in seen:
            seen.add(pem)
            bundle += pem
    (site / router / "ca.pem").write_bytes(bundle)
    write_configs(site, router_acl=acl)
    return site / router / "zenoh.json5"


def join(site: str | Path, out: str | Path, user: str, devices: dict[str, str], **kw) -> Deployment:
    """A new user's deployment in ``out`` (own CA, no router) joining the site's router; updates the router."""
    site, out = Path(site).resolve(), Path(out).resolve()
    users = load_site(site)
    if user in users and users[user] != out:
        raise ValueError(f"user {user!r} is already in the site ({users[user]})")
    if out == site:
        raise ValueError("--out of a joining user must be its own directory, not the site's")
    owner = load_record(site)
    router = _router_device(owner)
    router_cn = cert_common_name(load_cert(site / router / "cert.pem"))
    router_ca = load_cert(site / "ca.pem").public_bytes(serialization.Encoding.PEM)
    kw.setdefault("prefix", owner["prefix"])
    kw.setdefault("peer_mode", owner["peer_mode"])
    kw.setdefault("verify_name", owner["verify_name"])
    dep = write_deployment(out, user, devices, router=owner["router"], router_cn=router_cn, router_ca_pem=router_ca,
                           **kw)
    users[user] = out
    _save_site(site, {u: d for u, d in users.items() if d != site})
    write_router(site)
    return dep


def remove_user(site: str | Path, user: str) -> dict:
    """Take a joined user off the site: the router no longer trusts that user's CA nor has rules for it."""
    site = Path(site).resolve()
    users = load_site(site)
    if user not in users:
        raise ValueError(f"user {user!r} is not in the site (users: {', '.join(users)})")
    if users[user] == site:
        raise ValueError(f"user {user!r} owns the site's router and cannot be removed from it")
    del users[user]
    _save_site(site, {u: d for u, d in users.items() if d != site})
    write_router(site)
    router = _router_device(load_record(site))
    return {"removed": user, "redeploy": {load_record(site)["user"]: [router]}}


def revoke(site: str | Path, user: str, device: str) -> dict:
    """Lock a lost device out (see the module docstring); returns the devices to redeploy, by user."""
    site = Path(site).resolve()
    users = load_site(site)
    if user not in users:
        raise ValueError(f"user {user!r} is not in the site (users: {', '.join(users)})")
    directory = users[user]
    record = load_record(directory)
    if device not in record["devices"]:
        raise ValueError(f"user {user!r} has no device {device!r} (devices: {', '.join(record['devices'])})")
    if device in record["revoked"]:
        raise ValueError(f"device {device!r} of {user!r} is already revoked")
    if record["devices"][device] == "router":
        raise ValueError("the router cannot be revoked this way: make a new site")
    cn = record["names"][device]
    record["revoked"][device] = name_generation(cn)  # a replacement gets the next one
    (directory / "deployment.json").write_text(json.dumps(record, indent=1) + "\n")
    written = write_configs(directory)
    write_router(site)
    owner = load_record(site)
    redeploy: dict[str, list[str]] = {user: [d for d in written if record["devices"][d] != "router"]}
    redeploy.setdefault(owner["user"], []).insert(0, _router_device(owner))
    return {"revoked": {"user": user, "device": device, "common_name": cn}, "redeploy": redeploy}
