"""``gazegrasp certs``: files, certificate contents, and the command-origin signature check."""

from __future__ import annotations

import json
import stat

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID

from edge.access_control import common_name
from peers.cli import main
from peers.runtime.security import (
    CommandSigner,
    CommandVerifier,
    cert_common_name,
    check_issued_by,
    load_cert,
    make_ca,
    make_device_cert,
    write_cert,
    write_key,
)


def test_certs_command_writes_ca_device_certs_and_configs(tmp_path, capsys):
    out = tmp_path / "alice"
    rc = main(["certs", "--user", "alice", "--out", str(out), "--devices", "router,armband,fusion,rec2:recorder",
               "--router", "10.0.0.2:7447", "--host", "router=10.0.0.2", "--host", "router=hub.local",
               "--deploy-dir", "/etc/gazegrasp", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary["devices"]) == {"router", "armband", "fusion", "rec2"}
    assert summary["devices"]["rec2"] == {"role": "recorder", "common_name": "gazegrasp:alice:rec2",
                                         "config": str(out / "rec2" / "zenoh.json5")}
    ca = load_cert(out / "ca.pem")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert stat.S_IMODE((out / "ca.key").stat().st_mode) == 0o600
    for device in summary["devices"]:
        cert = load_cert(out / device / "cert.pem")
        check_issued_by(cert, ca)
        assert cert_common_name(cert) == common_name("alice", device)
        assert stat.S_IMODE((out / device / "key.pem").stat().st_mode) == 0o600
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(eku)
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        config = json.loads((out / device / "zenoh.json5").read_text())
        zenoh.Config.from_file(str(out / device / "zenoh.json5"))  # Zenoh accepts it
        tls = config["transport"]["link"]["tls"]
        assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
        assert tls["root_ca_certificate"] == "/etc/gazegrasp/ca.pem"
        assert tls["connect_certificate"] == tls["listen_certificate"] == "/etc/gazegrasp/cert.pem"
        assert load_cert(out / device / "ca.pem") == ca
        assert config["transport"]["link"]["protocols"] == ["tls"]
        assert config["access_control"]["default_permission"] == "deny"
        assert config["scouting"]["multicast"]["enabled"] is False
        endpoints = config["listen"]["endpoints"] + config["connect"]["endpoints"]
        assert endpoints and all(e.startswith("tls/") for e in endpoints)
    router_cert = load_cert(out / "router" / "cert.pem")
    san = router_cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "hub.local" in san.get_values_for_type(x509.DNSName)
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "10.0.0.2"}
    router_cfg = json.loads((out / "router" / "zenoh.json5").read_text())
    assert router_cfg["mode"] == "router" and router_cfg["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]
    assert json.loads((out / "fusion" / "zenoh.json5").read_text())["connect"]["endpoints"] == ["tls/10.0.0.2:7447"]

    # an existing CA is never silently replaced; --reuse-ca keeps it
    assert main(["certs", "--user", "alice", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["certs", "--user", "alice", "--out", str(out), "--devices", "router,glasses", "--reuse-ca"]) == 0
    assert load_cert(out / "ca.pem") == ca
    check_issued_by(load_cert(out / "glasses" / "cert.pem"), ca)
    assert main(["certs", "--user", "alice", "--out", str(out), "--devices", "router,glasses", "--reuse-ca",
                 "--deploy-dir", "/opt/gg/{device}"]) == 0
    tls = json.loads((out / "glasses" / "zenoh.json5").read_text())["transport"]["link"]["tls"]
    assert tls["listen_private_key"] == "/opt/gg/glasses/key.pem"


def test_actuator_gets_the_fusion_certificate(tmp_path):
    assert main(["certs", "--user", "bob", "--out", str(tmp_path / "bob")]) == 0
    out = tmp_path / "bob"
    assert (out / "actuator" / "fusion-cert.pem").read_bytes() == (out / "fusion" / "cert.pem").read_bytes()
    assert not (out / "actuator" / "key.pem").read_bytes() == (out / "fusion" / "key.pem").read_bytes()


def test_certs_command_rejects_bad_input(tmp_path, capsys):
    base = ["certs", "--user", "alice", "--out", str(tmp_path / "x")]
    assert main([*base, "--devices", "armband,fusion"]) == 2  # no router
    assert main([*base, "--devices", "router,toaster"]) == 2
    assert main([*base, "--host", "nosuch=1.2.3.4"]) == 2
    assert main(["certs", "--user", "a/b", "--out", str(tmp_path / "y")]) == 2
    assert "router" in capsys.readouterr().err


def test_command_signature_accepts_fusion_only(tmp_path):
    ca_key, ca = make_ca("alice")
    other_key, other_ca = make_ca("bob")
    fusion_key, fusion_cert = make_device_cert(ca_key, ca, "alice", "fusion")
    armband_key, armband_cert = make_device_cert(ca_key, ca, "alice", "armband")
    bob_key, bob_cert = make_device_cert(other_key, other_ca, "bob", "fusion")
    for name, (k, c) in {"fusion": (fusion_key, fusion_cert), "armband": (armband_key, armband_cert),
                         "bob": (bob_key, bob_cert)}.items():
        write_key(k, tmp_path / f"{name}.key")
        write_cert(c, tmp_path / f"{name}.pem")
    write_cert(ca, tmp_path / "ca.pem")
    verifier = CommandVerifier(tmp_path / "fusion.pem", tmp_path / "ca.pem", common_name("alice", "fusion"),
                               expected_model="m1")
    payload = b"\x81\xa1v\x01 a command"
    good = CommandSigner(tmp_path / "fusion.key").sign(payload)
    assert verifier.check(payload, good, "m1") is None
    assert verifier.check(payload, good, "m2") == "wrong-model"
    assert verifier.check(payload, None, "m1") == "unsigned"
    assert verifier.check(payload + b"x", good, "m1") == "bad-signature"
    assert verifier.check(payload, CommandSigner(tmp_path / "armband.key").sign(payload), "m1") == "bad-signature"
    assert verifier.check(payload, CommandSigner(tmp_path / "bob.key").sign(payload), "m1") == "bad-signature"
    assert verifier.check(payload, b"garbage", "m1") == "bad-signature"
    with pytest.raises(ValueError, match="not issued"):
        CommandVerifier(tmp_path / "bob.pem", tmp_path / "ca.pem", "gazegrasp:bob:fusion")
    with pytest.raises(ValueError, match="common name"):
        CommandVerifier(tmp_path / "armband.pem", tmp_path / "ca.pem", common_name("alice", "fusion"))
