"""Access-control rules: the pure generator, and the rules enforced by real Zenoh sessions over mTLS."""

from __future__ import annotations

import pytest
import zenoh

from edge.access_control import (
    ROLE_NAMES,
    acl_config,
    capabilities,
    common_name,
    parse_common_name,
    parse_devices,
    role_of,
)
from edge.keys import Keys
from peers.runtime.loopback import wait_for
from tests.secure_util import Collector, SecureRouter, make_deployment, open_device

KEYS = Keys(user="alice")
REMOTE = zenoh.Locality.REMOTE  # forged puts: only what other sessions would receive counts


def test_common_name_round_trip_and_rejects_bad_names():
    assert common_name("alice", "fusion") == "gazegrasp:alice:fusion"
    assert parse_common_name("gazegrasp:alice:fusion") == ("alice", "fusion")
    assert parse_common_name(common_name("S.001", "recorder2")) == ("S.001", "recorder2")
    for bad in ("alice:fusion", "gazegrasp:alice", "other:alice:fusion", "gazegrasp:a/b:fusion"):
        with pytest.raises(ValueError):
            parse_common_name(bad)
    with pytest.raises(ValueError):
        common_name("al*ce", "fusion")


def test_roles_and_device_specs():
    assert role_of("recorder2") == "recorder" and role_of("fusion") == "fusion"
    with pytest.raises(ValueError):
        role_of("toaster")
    assert parse_devices(["router", "rec2:recorder", "armband"]) == {
        "router": "router", "rec2": "recorder", "armband": "armband"}
    for bad in (["x:nope"], ["fusion", "fusion"], ["a/b"]):
        with pytest.raises(ValueError):
            parse_devices(bad)


def _allowed(acl: dict, device: str, message: str, flow: str) -> set[str]:
    policy = next(p for p in acl["policies"] if p["subjects"] == [device])
    rules = {r["id"]: r for r in acl["rules"]}
    return {k for rid in policy["rules"] for k in rules[rid]["key_exprs"]
            if message in rules[rid]["messages"] and flow in rules[rid]["flows"]}


def test_only_the_owner_may_publish_each_stream():
    devices = {d: d for d in ROLE_NAMES}
    acl = acl_config(KEYS, devices)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert all(r["permission"] == "allow" for r in acl["rules"])
    assert len({r["id"] for r in acl["rules"]}) == len(acl["rules"])
    assert {s["cert_common_names"][0] for s in acl["subjects"]} == {common_name("alice", d) for d in ROLE_NAMES}
    owners = {KEYS.grasp: "fusion", KEYS.fixation: "fusion", KEYS.emg: "armband", KEYS.gaze: "glasses",
              KEYS.frame: "glasses", KEYS.posture: "actuator"}
    for key, owner in owners.items():
        publishers = {d for d in ROLE_NAMES if d != "router" and key in _allowed(acl, d, "put", "ingress")}
        assert publishers == {owner}, key
    # health and presence only under the device's own name
    for d in ROLE_NAMES[1:]:
        assert _allowed(acl, d, "put", "ingress") & {KEYS.health(x) for x in ROLE_NAMES} == {KEYS.health(d)}
        assert _allowed(acl, d, "liveliness_token", "ingress") == {KEYS.alive(d)}
    assert _allowed(acl, "actuator", "put", "egress") == {KEYS.grasp}  # the actuator reads commands only
    # every key stays inside the user's space: another user's keys are denied by default
    for rule in acl["rules"]:
        assert all(k.startswith("gazegrasp/alice/") for k in rule["key_exprs"]), rule
    # a second recorder is an observer, not a publisher of someone else's stream
    acl2 = acl_config(KEYS, {"router": "router", "recorder2": "recorder"})
    assert _allowed(acl2, "recorder2", "put", "ingress") == {KEYS.health("recorder2")}


def test_capabilities_reject_unknown_role():
    with pytest.raises(ValueError):
        capabilities(KEYS, "x", "superuser")


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_rules_enforced_over_real_zenoh(tmp_path, mode):
    """Permitted puts/queries/tokens arrive; forged ones from other valid devices of the same user don't."""
    dep = make_deployment(tmp_path / "dep", mode=mode,
                          devices=("router", "armband", "glasses", "fusion", "actuator", "monitor"))
    with SecureRouter(dep):
        s = {d: open_device(dep, d) for d in ("fusion", "actuator", "armband", "glasses", "monitor")}
        try:
            to_actuator, to_fusion, to_monitor = Collector(), Collector(), Collector()
            subs = [s["actuator"].declare_subscriber(KEYS.grasp, to_actuator),
                    s["fusion"].declare_subscriber(KEYS.emg, to_fusion),
                    s["fusion"].declare_subscriber(KEYS.gaze, to_fusion),
                    s["monitor"].declare_subscriber(KEYS.all, to_monitor)]
            alive = Collector()
            subs.append(s["monitor"].liveliness().declare_subscriber(KEYS.alive_all, alive, history=True))
            tokens = [s["armband"].liveliness().declare_token(KEYS.alive("armband")),
                      s["armband"].liveliness().declare_token(KEYS.alive("fusion"))]  # forged presence
            queryables = [s["glasses"].declare_queryable(KEYS.frame_query, lambda q: q.reply(KEYS.frame_query, b"G")),
                          s["armband"].declare_queryable(KEYS.frame_query, lambda q: q.reply(KEYS.frame_query, b"A"))]
            legit = [("fusion", KEYS.grasp, b"grasp-ok"), ("armband", KEYS.emg, b"emg-ok"),
                     ("glasses", KEYS.gaze, b"gaze-ok")]

            def all_delivered() -> bool:  # declarations propagate asynchronously: repeat until the paths exist
                for device, key, payload in legit:
                    s[device].put(key, payload)
                return (b"grasp-ok" in to_actuator.payloads() and len(set(to_fusion.payloads())) == 2
                        and len(set(to_monitor.payloads())) == 3)

            wait_for(all_delivered, timeout=8, interval=0.1, what="permitted samples")
            s["armband"].put(KEYS.grasp, b"forged-by-armband", allowed_destination=REMOTE)
            s["monitor"].put(KEYS.grasp, b"forged-by-monitor", allowed_destination=REMOTE)
            s["glasses"].put(KEYS.grasp, b"forged-by-glasses", allowed_destination=REMOTE)
            s["glasses"].put(KEYS.emg, b"emg-forged-by-glasses", allowed_destination=REMOTE)
            s["fusion"].put(KEYS.frame, b"frame-forged-by-fusion", allowed_destination=REMOTE)
            s["actuator"].put(KEYS.gaze, b"gaze-forged-by-actuator", allowed_destination=REMOTE)
            s["actuator"].put(KEYS.health("fusion"), b"health-forged-by-actuator", allowed_destination=REMOTE)
            for device, key, payload in legit:
                s[device].put(key, payload + b"-after")
            wait_for(lambda: b"grasp-ok-after" in to_actuator.payloads() and b"emg-ok-after" in to_fusion.payloads()
                     and b"gaze-ok-after" in to_monitor.payloads(), timeout=5, what="samples after the forged ones")
            replies = [r.ok.payload.to_bytes() for r in s["fusion"].get(KEYS.frame_query, timeout=2) if r.ok]
            denied_query = [r for r in s["actuator"].get(KEYS.frame_query, timeout=1)]
            assert set(to_actuator.payloads()) == {b"grasp-ok", b"grasp-ok-after"}
            assert set(to_fusion.payloads()) == {b"emg-ok", b"gaze-ok", b"emg-ok-after", b"gaze-ok-after"}
            assert set(to_monitor.payloads()) == {p + x for p in (b"emg-ok", b"gaze-ok", b"grasp-ok")
                                                  for x in (b"", b"-after")}
            assert replies == [b"G"]
            assert denied_query == []
            assert [k for k, _ in alive.items] == [KEYS.alive("armband")]
        finally:
            for x in [*subs, *tokens, *queryables]:
                x.undeclare()
            for session in s.values():
                session.close()
