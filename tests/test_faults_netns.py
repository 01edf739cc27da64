"""Silent link loss in a network namespace the test creates (root only; skipped otherwise; marker ``slow``).

The armband runs in its own namespace behind a veth pair (10.77.N.2 <-> 10.77.N.1) as a Zenoh client of the
router; everything else runs on loopback. Taking the armband's end of the link down drops its packets without
any FIN/RST: the fusion peer must notice from the data alone (EMG stale -> safe commands), presence must go
within the Zenoh lease (10 s default), and when the link comes back the armband reconnects by itself and
commands resume. Figures (``pytest -s``): ``LINKLOSS {...}``.

    python3 -m pytest -m slow tests/test_faults_netns.py -s
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import pytest
import zenoh

from edge.keys import Keys
from peers.runtime.loopback import free_port, wait_for
from peers.runtime.stand_in_model import emg_only_model
from tests.secure_util import SecureRouter, make_deployment, open_device, peer_env, spawn_secure
from tests.test_faults import Watch, _first

KEYS = Keys(user="alice")
LEASE_S = 10.0  # Zenoh default transport/link/tx/lease


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


@pytest.fixture
def netns():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 for a network namespace")
    n = os.getpid() % 200 + 20
    ns, host_if, dev_if = f"gg{n}", f"ggh{n}", f"ggd{n}"
    try:
        _ip("netns", "add", ns)
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"cannot create a network namespace: {exc.stderr!r}")
    try:
        _ip("link", "add", host_if, "type", "veth", "peer", "name", dev_if)
        _ip("link", "set", dev_if, "netns", ns)
        _ip("addr", "add", f"10.77.{n}.1/24", "dev", host_if)
        _ip("link", "set", host_if, "up")
        for args in (("addr", "add", f"10.77.{n}.2/24", "dev", dev_if), ("link", "set", dev_if, "up"),
                     ("link", "set", "lo", "up")):
            _ip("netns", "exec", ns, "ip", *args)
        yield {"ns": ns, "dev_if": dev_if, "host": f"10.77.{n}.1", "device": f"10.77.{n}.2"}
    finally:
        subprocess.run(["ip", "link", "del", host_if], capture_output=True)
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _edit(path, edit) -> None:
    config = json.loads(path.read_text())
    edit(config)
    path.write_text(json.dumps(config, indent=2))


@pytest.mark.slow
def test_silent_link_loss_of_the_armband(tmp_path, netns):
    port = free_port()
    dep = make_deployment(tmp_path / "dep", port=port, devices=("router", "armband", "fusion", "actuator", "monitor"),
                          hosts={"router": (netns["host"],), "armband": (netns["device"],)})
    _edit(dep.config_path("router"), lambda c: c["listen"].update(
        endpoints=[f"tls/127.0.0.1:{port}", f"tls/{netns['host']}:{port}"]))

    def armband_client(c):
        c.update(mode="client", listen={"endpoints": []})
        c["connect"]["endpoints"] = [f"tls/{netns['host']}:{port}"]

    _edit(dep.config_path("armband"), armband_client)
    model = emg_only_model(tmp_path / "model.npz")
    router = SecureRouter(dep).start()
    watch = Watch()
    actuator, monitor = open_device(dep, "actuator"), open_device(dep, "monitor")
    presence: list[tuple[float, str]] = []
    subs = [actuator.declare_subscriber(KEYS.grasp, watch.on_command),
            monitor.liveliness().declare_subscriber(
                KEYS.alive("armband"), lambda s: presence.append((time.monotonic(), str(s.kind))), history=True)]
    fusion = spawn_secure(dep, "fusion", "fusion", "--model", str(model), "--no-vision", "--quiet")
    cmd = ["ip", "netns", "exec", netns["ns"], sys.executable, "-m", "peers.cli", "armband", "-c",
           str(dep.config_path("armband")), "--user", "alice", "--driver", "replay_fixtures:armband"]
    armband = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=peer_env(GG_TEST_DURATION="300"))
    figures = {}
    try:
        wait_for(lambda: watch.commands_after(0, lambda c: c.cues), timeout=40, interval=0.1, what="commands")
        assert presence and presence[-1][1] == str(zenoh.SampleKind.PUT)
        t_down = time.monotonic()
        _ip("netns", "exec", netns["ns"], "ip", "link", "set", netns["dev_if"], "down")
        wait_for(lambda: watch.commands_after(t_down, lambda c: not c.cues), timeout=5, what="safe commands")
        figures["link_down_to_safe_commands_s"] = _first(watch.commands_after(t_down, lambda c: not c.cues)) - t_down
        wait_for(lambda: [p for p in presence if p[0] > t_down and p[1] == str(zenoh.SampleKind.DELETE)],
                 timeout=LEASE_S + 5, interval=0.05, what="armband presence gone")
        figures["link_down_to_presence_gone_s"] = next(t for t, k in presence if t > t_down and
                                                       k == str(zenoh.SampleKind.DELETE)) - t_down
        assert figures["link_down_to_presence_gone_s"] < LEASE_S + 2.0
        t_up = time.monotonic()
        _ip("netns", "exec", netns["ns"], "ip", "link", "set", netns["dev_if"], "up")
        wait_for(lambda: watch.commands_after(t_up, lambda c: c.cues), timeout=20, interval=0.05,
                 what="commands after the link is back")
        figures["link_up_to_commands_s"] = _first(watch.commands_after(t_up, lambda c: c.cues)) - t_up
        assert fusion.poll() is None and armband.poll() is None
        print("LINKLOSS", json.dumps({k: round(v, 3) for k, v in figures.items()}))
    finally:
        for proc in (armband, fusion):
            proc.kill()
            proc.wait()
        for sub in subs:
            sub.undeclare()
        actuator.close()
        monitor.close()
        router.kill()
