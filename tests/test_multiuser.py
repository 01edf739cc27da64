"""Several users on one router (``gazegrasp certs --join``), revocation of a lost device (``--revoke``), and
certificates that must be refused: over real Zenoh sessions and a real router process, secure profile."""

from __future__ import annotations

import datetime
import json
import shutil

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from edge.access_control import common_name, parse_devices
from edge.keys import Keys
from peers.cli import main
from peers.runtime import site
from peers.runtime.loopback import free_port, wait_for
from peers.runtime.security import (
    Deployment,
    TlsFiles,
    load_cert,
    load_key,
    load_record,
    make_device_cert,
    tls_section,
    write_cert,
    write_key,
)
from tests.secure_util import Collector, SecureRouter, flush_links, make_deployment, open_device

A, B = Keys(user="alice"), Keys(user="bob")
DEVICES = ("router", "armband", "glasses", "fusion", "actuator", "monitor")
REMOTE = zenoh.Locality.REMOTE


def _two_users(tmp_path) -> tuple[Deployment, Deployment]:
    alice = make_deployment(tmp_path / "alice", devices=DEVICES)
    bob = site.join(alice.out, tmp_path / "bob", "bob", parse_devices(list(DEVICES[1:])))
    return alice, bob


def every_key(keys: Keys) -> list[str]:
    """One key of every kind in a user's space (streams, commands, presence, clocks, health)."""
    return [keys.emg, keys.gaze, keys.frame, keys.frame_query, keys.fixation, keys.grasp, keys.posture, keys.cue,
            keys.model, *(keys.clock(d) for d in ("armband", "glasses", "fusion")),
            *(keys.health(d) for d in DEVICES[1:]), *(keys.alive(d) for d in DEVICES[1:])]


def _config(tls: TlsFiles, connect: str, listen: tuple[str, ...] = (), mode: str = "client") -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps({
        "mode": mode, "connect": {"endpoints": [connect]}, "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"protocols": ["tls"], "tls": tls_section(tls)}}}))


def test_join_merges_ca_bundle_and_rules_for_the_router(tmp_path, capsys):
    out_a, out_b = tmp_path / "alice", tmp_path / "bob"
    assert main(["certs", "--user", "alice", "--out", str(out_a), "--router", f"127.0.0.1:{free_port()}"]) == 0
    assert main(["certs", "--user", "bob", "--out", str(out_b), "--join", str(out_a), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "router" not in summary["devices"] and summary["router"] == load_record(out_a)["router"]
    bundle = (out_a / "router" / "ca.pem").read_bytes()
    assert bundle.count(b"BEGIN CERTIFICATE") == 2
    assert {c.subject for c in x509.load_pem_x509_certificates(bundle)} == {
        load_cert(out_a / "ca.pem").subject, load_cert(out_b / "ca.pem").subject}
    # bob's devices trust bob's CA (their peers) and the CA of the router's certificate
    trust = x509.load_pem_x509_certificates((out_b / "fusion" / "ca.pem").read_bytes())
    assert [c.subject for c in trust] == [load_cert(out_b / "ca.pem").subject, load_cert(out_a / "ca.pem").subject]
    acl = json.loads((out_a / "router" / "zenoh.json5").read_text())["access_control"]
    names = {n for s in acl["subjects"] for n in s["cert_common_names"]}
    assert {common_name("alice", "fusion"), common_name("bob", "fusion"), common_name("bob", "armband")} <= names
    bob_rules = [r for r in acl["rules"] if r["id"].startswith("bob:")]
    assert bob_rules and all(k.startswith("gazegrasp/bob/") for r in bob_rules for k in r["key_exprs"])
    zenoh.Config.from_file(str(out_a / "router" / "zenoh.json5"))
    # bob's configs know alice's router by its name, with rights in bob's space only
    bob_acl = json.loads((out_b / "fusion" / "zenoh.json5").read_text())["access_control"]
    router = [s for s in bob_acl["subjects"] if s["id"] == "router"]
    assert router[0]["cert_common_names"] == [common_name("alice", "router")]
    # remove bob again: the router no longer trusts bob's CA
    assert main(["certs", "--remove-user", "bob", "--out", str(out_a)]) == 0
    assert (out_a / "router" / "ca.pem").read_bytes().count(b"BEGIN CERTIFICATE") == 1
    assert "bob:" not in (out_a / "router" / "zenoh.json5").read_text()
    assert main(["certs", "--remove-user", "alice", "--out", str(out_a)]) == 2  # owns the router
    assert main(["certs", "--revoke", "carol", "fusion", "--out", str(out_a)]) == 2
    assert main(["certs", "--user", "bob", "--out", str(out_a / "x"), "--join", str(tmp_path / "nosuch")]) == 2


def test_two_users_on_one_router_are_isolated_on_every_key(tmp_path):
    alice, bob = _two_users(tmp_path)
    with SecureRouter(alice):
        sa = {d: open_device(alice, d) for d in DEVICES[1:]}
        sb = {d: open_device(bob, d) for d in DEVICES[1:]}
        subs, tokens, queryables = [], [], []
        try:
            seen_a, seen_b, cmds_a = Collector(), Collector(), Collector()
            subs += [sa["monitor"].declare_subscriber(A.all, seen_a), sb["monitor"].declare_subscriber(B.all, seen_b),
                     sa["actuator"].declare_subscriber(A.grasp, cmds_a)]
            # bob's devices try to read alice's keys: exact keys and the whole space, samples and presence
            stolen = {d: Collector() for d in sb}
            for d in sb:
                subs.append(sb[d].declare_subscriber(A.all, stolen[d]))
                subs += [sb[d].declare_subscriber(k, stolen[d]) for k in every_key(A)]
                subs.append(sb[d].liveliness().declare_subscriber(A.alive_all, stolen[d], history=True))
            alive_a = Collector()
            subs.append(sa["monitor"].liveliness().declare_subscriber(A.alive_all, alive_a, history=True))
            tokens += [sa[d].liveliness().declare_token(A.alive(d)) for d in sa]
            queryables += [sa["armband"].declare_queryable(A.clock("armband"), lambda q: q.reply(q.key_expr, b"A")),
                           sb["armband"].declare_queryable(B.clock("armband"), lambda q: q.reply(q.key_expr, b"B"))]
            legit_a = [("fusion", A.grasp), ("armband", A.emg), ("glasses", A.gaze), ("glasses", A.frame),
                       ("fusion", A.fixation), ("actuator", A.posture), *((d, A.health(d)) for d in sa)]

            def delivered() -> bool:  # both users' own paths work (declarations propagate asynchronously)
                for device, key in legit_a:
                    sa[device].put(key, b"a:" + key.encode())
                sb["fusion"].put(B.grasp, b"b:grasp")
                sb["armband"].put(B.emg, b"b:emg")
                return len(set(seen_a.payloads())) == len(legit_a) and len(set(seen_b.payloads())) == 2 \
                    and b"a:" + A.grasp.encode() in cmds_a.payloads()

            wait_for(delivered, timeout=10, interval=0.2, what="each user's own samples")
            # bob's devices write every key of alice (and alice's devices every key of alice they may not)
            for d in sb:
                for k in every_key(A):
                    sb[d].put(k, b"forged-by-bob-" + d.encode(), allowed_destination=REMOTE)
                tokens.append(sb[d].liveliness().declare_token(A.alive(d)))
            for d in ("armband", "glasses", "actuator", "monitor"):
                sa[d].put(A.grasp, b"forged-grasp-by-alice-" + d.encode(), allowed_destination=REMOTE)
            replies_b = [r for d in sb for r in sb[d].get(A.clock("armband"), timeout=0.5)]
            replies_own = [r.ok.payload.to_bytes() for r in sb["fusion"].get(B.clock("armband"), timeout=2) if r.ok]
            # every forging session's own health put after its forgeries is through: those were routed or refused
            flush_links([(sb[d], B.health(d), seen_b) for d in sb]
                        + [(sa[d], A.health(d), seen_a) for d in ("armband", "glasses", "actuator", "monitor")])
            for d in sb:  # (a session's own token matches its own liveliness subscriber locally)
                assert [k for k, _ in stolen[d].items if k != A.alive(d)] == [], d
            assert {k for k, _ in alive_a.items} == {A.alive(d) for d in sa}  # none of bob's forged tokens
            assert not [p for p in seen_a.payloads() if b"forged" in p]
            assert set(cmds_a.payloads()) == {b"a:" + A.grasp.encode()}  # alice's fusion alone commands her hand
            assert replies_b == [] and replies_own == [b"B"]
            # no direct link between the users' devices (neither trusts the other's CA for a peer link)
            for d in sb:
                assert {str(z) for z in sb[d].info.peers_zid()}.isdisjoint({str(s.zid()) for s in sa.values()})
        finally:
            for x in [*subs, *tokens, *queryables]:
                x.undeclare()
            for s in [*sa.values(), *sb.values()]:
                s.close()


def _self_signed(cn: str, key: ec.EllipticCurvePrivateKey) -> x509.Certificate:
    now = datetime.datetime.now(datetime.timezone.utc)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])
    return (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(hours=1))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost")]), critical=False)
            .sign(key, hashes.SHA256()))


def test_refused_certificates_on_a_shared_router(tmp_path):
    """Another user's certificate at a user's peer, an expired one, a self-signed one with the right name."""
    alice, bob = _two_users(tmp_path)
    endpoint = f"tls/{alice.router}"
    with SecureRouter(alice):
        port = free_port()
        fusion = open_device(alice, "fusion", listen__endpoints=[f"tls/127.0.0.1:{port}"])
        try:
            bob_arm = TlsFiles(str(bob.out / "armband" / "ca.pem"), str(bob.out / "armband" / "cert.pem"),
                               str(bob.out / "armband" / "key.pem"))
            with pytest.raises(zenoh.ZError):  # bob's device straight at alice's fusion peer
                zenoh.open(_config(bob_arm, f"tls/127.0.0.1:{port}"))
            ca_key, ca = load_key(alice.out / "ca.key"), load_cert(alice.out / "ca.pem")
            key, cert = make_device_cert(ca_key, ca, "alice", "armband", days=-1)  # expired
            write_key(key, tmp_path / "exp.key")
            write_cert(cert, tmp_path / "exp.pem")
            with pytest.raises(zenoh.ZError):
                zenoh.open(_config(TlsFiles(str(alice.out / "ca.pem"), str(tmp_path / "exp.pem"),
                                            str(tmp_path / "exp.key")), endpoint))
            key = ec.generate_private_key(ec.SECP256R1())  # self-signed, alice's fusion's name
            write_key(key, tmp_path / "self.key")
            write_cert(_self_signed(common_name("alice", "fusion"), key), tmp_path / "self.pem")
            self_signed = TlsFiles(str(alice.out / "ca.pem"), str(tmp_path / "self.pem"), str(tmp_path / "self.key"))
            with pytest.raises(zenoh.ZError):
                zenoh.open(_config(self_signed, endpoint))
            with pytest.raises(zenoh.ZError):
                zenoh.open(_config(self_signed, f"tls/127.0.0.1:{port}"))
        finally:
            fusion.close()


def test_revoked_device_is_locked_out_and_the_others_keep_working_after_a_router_restart(tmp_path):
    alice, bob = _two_users(tmp_path)
    lost = tmp_path / "lost-glasses"  # what the lost device still holds: its files as deployed
    shutil.copytree(alice.out / "glasses", lost)
    lost_config = json.loads((lost / "zenoh.json5").read_text())
    lost_config["transport"]["link"]["tls"].update(root_ca_certificate=str(lost / "ca.pem"),
                                                   connect_certificate=str(lost / "cert.pem"),
                                                   connect_private_key=str(lost / "key.pem"),
                                                   listen_certificate=str(lost / "cert.pem"),
                                                   listen_private_key=str(lost / "key.pem"))
    (lost / "zenoh.json5").write_text(json.dumps(lost_config))
    result = site.revoke(alice.out, "alice", "glasses")
    assert result["redeploy"] == {"alice": ["router", "armband", "fusion", "actuator", "monitor"]}
    assert "bob" not in result["redeploy"]
    assert main(["certs", "--revoke", "alice", "glasses", "--out", str(alice.out)]) == 2  # already revoked
    router = SecureRouter(alice).start()  # restarted with the new config
    sessions = []
    try:
        monitor_a, monitor_b = open_device(alice, "monitor"), open_device(bob, "monitor")
        armband_a, armband_b, fusion_a = open_device(alice, "armband"), open_device(bob, "armband"), \
            open_device(alice, "fusion")
        glasses = zenoh.open(zenoh.Config.from_file(str(lost / "zenoh.json5")))
        sessions += [monitor_a, monitor_b, armband_a, armband_b, fusion_a, glasses]
        seen_a, seen_b, to_fusion, to_lost = Collector(), Collector(), Collector(), Collector()
        subs = [monitor_a.declare_subscriber(A.all, seen_a), monitor_b.declare_subscriber(B.all, seen_b),
                fusion_a.declare_subscriber(A.gaze, to_fusion), glasses.declare_subscriber(A.emg, to_lost),
                glasses.declare_subscriber(A.all, to_lost)]

        def others_work() -> bool:
            armband_a.put(A.emg, b"a-emg")
            armband_b.put(B.emg, b"b-emg")
            glasses.put(A.gaze, b"lost-gaze", allowed_destination=REMOTE)
            return b"a-emg" in seen_a.payloads() and b"b-emg" in seen_b.payloads()

        wait_for(others_work, timeout=10, interval=0.2, what="alice's and bob's devices after the restart")
        for i in range(5):  # each round's control: alice's armband's sample, put after the lost one's, arrives
            glasses.put(A.gaze, b"lost-gaze", allowed_destination=REMOTE)
            glasses.put(A.health("glasses"), b"lost-health", allowed_destination=REMOTE)
            flush_links([(armband_a, A.emg, seen_a)], tag=b"round%d" % i)
        assert to_lost.items == [] and to_fusion.items == []
        assert not [p for p in seen_a.payloads() if p.startswith(b"lost")]
        # the replacement: same name, next generation of its certificate name; the lost one stays out
        assert main(["certs", "--user", "alice", "--out", str(alice.out), "--reuse-ca", "--devices", "glasses"]) == 0
        assert load_record(alice.out)["names"]["glasses"] == common_name("alice", "glasses", 1)
        router.stop()
        router = SecureRouter(alice).start()
        monitor2 = open_device(alice, "monitor")
        new_glasses = open_device(alice, "glasses")
        sessions += [monitor2, new_glasses]
        seen2 = Collector()
        subs.append(monitor2.declare_subscriber(A.gaze, seen2))

        def replacement_works() -> bool:
            new_glasses.put(A.gaze, b"new-gaze")
            glasses.put(A.gaze, b"lost-gaze", allowed_destination=REMOTE)
            return b"new-gaze" in seen2.payloads()

        wait_for(replacement_works, timeout=10, interval=0.2, what="the replacement glasses")
        glasses.put(A.gaze, b"lost-gaze", allowed_destination=REMOTE)
        flush_links([(new_glasses, A.gaze, seen2)])  # the replacement's gaze, put after it, is through
        assert b"lost-gaze" not in seen2.payloads()
        for s in subs:
            s.undeclare()
    finally:
        for s in sessions:
            s.close()
        router.stop()


def test_certificate_name_generations_and_merged_rules():
    from edge.access_control import acl_config, merge_acl, name_generation, parse_common_name, same_device

    assert common_name("alice", "glasses", 2) == "gazegrasp:alice:glasses:g2"
    assert parse_common_name("gazegrasp:alice:glasses:g2") == ("alice", "glasses")
    assert name_generation("gazegrasp:alice:glasses:g2") == 2 and name_generation(common_name("a", "b")) == 0
    assert same_device("gazegrasp:alice:fusion:g1", common_name("alice", "fusion"))
    assert not same_device(common_name("bob", "fusion"), common_name("alice", "fusion"))
    for bad in ("gazegrasp:alice:glasses:2", "gazegrasp:alice:glasses:g0", "x:alice:glasses"):
        with pytest.raises(ValueError):
            parse_common_name(bad)
    a = acl_config(A, {"fusion": "fusion"}, id_prefix="alice:")
    b = acl_config(B, {"fusion": "fusion"}, id_prefix="bob:", names={"fusion": "gazegrasp:bob:fusion:g3"})
    merged = merge_acl([a, b])
    assert len(merged["rules"]) == len(a["rules"]) + len(b["rules"])
    assert {n for s in merged["subjects"] for n in s["cert_common_names"]} == {
        "gazegrasp:alice:fusion", "gazegrasp:bob:fusion:g3"}
    with pytest.raises(ValueError, match="duplicate"):
        merge_acl([acl_config(A, {"fusion": "fusion"}), acl_config(B, {"fusion": "fusion"})])
