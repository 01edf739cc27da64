"""A peer that reaches nothing says so: no router, refused TLS, nobody subscribed; the router reports the
endpoints it really listens on."""

from __future__ import annotations

import subprocess
import sys

from peers.runtime.loopback import free_port, loopback_flags
from tests.secure_util import SecureRouter, make_deployment, peer_env, spawn_secure


def test_client_without_router_fails_in_one_line():
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    r = subprocess.run([sys.executable, "-m", "peers.cli", "monitor", "-m", "client", "-e", endpoint,
                        "--no-multicast-scouting", "--duration", "5"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "cannot open a Zenoh session" in lines[0] and endpoint in lines[0]
    assert "Traceback" not in r.stderr and ".rs:" not in r.stderr


def test_replay_into_the_void_warns_and_does_not_exit_0():
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # no router: the peer reaches nobody, nobody subscribes
    cmd = [sys.executable, "-m", "peers.cli", "armband", *loopback_flags(endpoint), "--driver",
           "replay_fixtures:armband", "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=peer_env(GG_TEST_DURATION="6.5"))
    assert r.returncode == 1, r.stderr
    assert "reached no router and no peer after 5 s" in r.stderr and endpoint in r.stderr
    assert "no subscriber for gazegrasp/default/armband/emg after 5 s" in r.stderr
    assert "nothing was delivered" in r.stderr


def test_router_ready_line_names_the_tls_endpoint_and_wrong_certificates_are_named(tmp_path):
    alice = make_deployment(tmp_path / "alice", devices=("router", "armband", "monitor"))
    other = make_deployment(tmp_path / "other", devices=("router", "monitor"))  # another CA
    with SecureRouter(alice) as router:
        assert router.info["listen"] and all(e.startswith("tls/") for e in router.info["listen"])
        # a monitor holding another deployment's certificates, pointed at alice's router
        cfg = other.config_path("monitor")
        cfg.write_text(cfg.read_text().replace(other.router, alice.router))
        proc = spawn_secure(other, "monitor", "monitor", "--duration", "7")
        _, err = proc.communicate(timeout=60)
        assert "reached no router and no peer" in err and "certificates" in err, err
