"""mTLS over real Zenoh: who can connect to a user's deployment, and as whom."""

from __future__ import annotations

import json

import pytest
import zenoh

from edge.access_control import common_name
from edge.keys import Keys
from peers.runtime.loopback import wait_for
from peers.runtime.security import TlsFiles, load_cert, load_key, make_device_cert, tls_section, write_cert, write_key
from tests.secure_util import Collector, SecureRouter, make_deployment, open_device, router_port

KEYS = Keys(user="alice")


def _config(mode: str, connect: str, tls: dict | None, listen: list[str] = ()) -> zenoh.Config:
    config = {"mode": mode, "connect": {"endpoints": [connect]}, "listen": {"endpoints": list(listen)},
              "scouting": {"multicast": {"enabled": False}}}
    if tls is not None:
        config["transport"] = {"link": {"tls": tls}}
    return zenoh.Config.from_json5(json.dumps(config))


@pytest.fixture(scope="module")
def alice(tmp_path_factory):
    """Alice's deployment, its router running, her actuator subscribed to grasp commands."""
    root = tmp_path_factory.mktemp("tls")
    dep = make_deployment(root / "alice", devices=("router", "fusion", "actuator", "armband"))
    bob = make_deployment(root / "bob", user="bob", devices=("router", "fusion"), port=router_port(dep))
    # a certificate from Alice's own CA, but for a device her access rules don't know
    ca_key, ca_cert = load_key(dep.out / "ca.key"), load_cert(dep.out / "ca.pem")
    key, cert = make_device_cert(ca_key, ca_cert, "alice", "intruder")
    (root / "intruder").mkdir()
    write_key(key, root / "intruder" / "key.pem")
    write_cert(cert, root / "intruder" / "cert.pem")
    intruder = TlsFiles(str(dep.out / "ca.pem"), str(root / "intruder" / "cert.pem"),
                        str(root / "intruder" / "key.pem"))
    with SecureRouter(dep) as router:
        actuator = open_device(dep, "actuator")
        received = Collector()
        sub = actuator.declare_subscriber(KEYS.grasp, received)
        try:
            yield {"dep": dep, "bob": bob, "intruder": intruder, "router": router, "actuator": actuator,
                   "received": received, "endpoint": f"tls/{dep.router}"}
        finally:
            sub.undeclare()
            actuator.close()


def test_router_links_are_authenticated_by_certificate_name(alice):
    fusion = open_device(alice["dep"], "fusion")
    try:
        wait_for(lambda: fusion.info.routers_zid(), timeout=5, what="fusion linked to router")
        names = {link.auth_identifier for link in fusion.info.links()}
        assert common_name("alice", "router") in names

        def delivered() -> bool:  # declarations propagate asynchronously: repeat until the actuator has it
            fusion.put(KEYS.grasp, b"from-fusion")
            return b"from-fusion" in alice["received"].payloads()

        wait_for(delivered, timeout=5, interval=0.1, what="command")
    finally:
        fusion.close()


def test_plain_tcp_and_certless_clients_cannot_connect(alice):
    port = router_port(alice["dep"])
    with pytest.raises(zenoh.ZError):
        zenoh.open(_config("client", f"tcp/127.0.0.1:{port}", None))
    with pytest.raises(zenoh.ZError):  # TLS, trusts the CA, but presents no client certificate
        zenoh.open(_config("client", alice["endpoint"], {"root_ca_certificate": str(alice["dep"].out / "ca.pem")}))


def test_another_users_certificate_cannot_connect_or_publish(alice):
    bob_fusion = alice["bob"].out / "fusion"
    bob_tls = tls_section(TlsFiles(str(alice["bob"].out / "ca.pem"), str(bob_fusion / "cert.pem"),
                                   str(bob_fusion / "key.pem")))
    with pytest.raises(zenoh.ZError):
        zenoh.open(_config("client", alice["endpoint"], bob_tls))
    # Bob's CA also trusting... nothing: even with Alice's CA as root, Bob's certificate is refused by Alice.
    cross = dict(bob_tls, root_ca_certificate=str(alice["dep"].out / "ca.pem"))
    with pytest.raises(zenoh.ZError):
        zenoh.open(_config("client", alice["endpoint"], cross))
    # a peer does open (peers start alone) but never gets a link, so its commands go nowhere
    with zenoh.open(_config("peer", alice["endpoint"], cross, ["tls/127.0.0.1:0"])) as peer:
        peer.put(KEYS.grasp, b"from-bob")
        with open_device(alice["dep"], "fusion") as control:  # opened after it, linked: Bob's had its time
            wait_for(lambda: control.info.routers_zid(), 10, what="a legitimate device linked")
        assert not peer.info.routers_zid() and not peer.info.peers_zid()
    assert b"from-bob" not in alice["received"].payloads()


def test_unknown_device_of_the_same_ca_connects_but_may_do_nothing(alice):
    armband = open_device(alice["dep"], "armband")
    tls = tls_section(alice["intruder"])
    intruder = zenoh.open(_config("client", alice["endpoint"], tls))
    try:
        seen, control = Collector(), Collector()
        sub = intruder.declare_subscriber(KEYS.emg, seen)
        fusion = open_device(alice["dep"], "fusion")
        control_sub = fusion.declare_subscriber(KEYS.emg, control)

        def armband_delivered() -> bool:  # after the intruder's put and its subscription, the armband's samples
            intruder.put(KEYS.grasp, b"from-intruder")  # reach a legitimate subscriber
            armband.put(KEYS.emg, b"emg")
            return b"emg" in control.payloads()

        wait_for(armband_delivered, timeout=10, interval=0.1, what="the armband's samples at a legitimate device")
        control_sub.undeclare()
        fusion.close()
        assert b"from-intruder" not in alice["received"].payloads()
        assert seen.payloads() == []
        sub.undeclare()
    finally:
        intruder.close()
        armband.close()


def test_expired_certificate_is_refused(alice, tmp_path):
    dep = alice["dep"]
    key, cert = make_device_cert(load_key(dep.out / "ca.key"), load_cert(dep.out / "ca.pem"), "alice", "fusion",
                                 days=-1)  # not_valid_after is a day in the past
    write_key(key, tmp_path / "key.pem")
    write_cert(cert, tmp_path / "cert.pem")
    tls = tls_section(TlsFiles(str(dep.out / "ca.pem"), str(tmp_path / "cert.pem"), str(tmp_path / "key.pem")))
    with pytest.raises(zenoh.ZError):
        zenoh.open(_config("client", alice["endpoint"], tls))
