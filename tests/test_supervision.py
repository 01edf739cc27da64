"""peers.runtime.supervision with real processes: a router and a monitor peer started as ``gazegrasp`` processes, their
presence seen by an Observer, stopped with SIGINT and their exit codes collected; a peer that dies while being
waited for fails the wait early with its log; a process that ignores SIGINT is escalated to a kill."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest

from edge import wire
from edge.keys import Keys
from peers.runtime.supervision import Observer, Peer, free_port, loopback_flags, stop_process, wait_for, wait_port

KEYS = Keys()


def test_peers_start_are_seen_present_and_stop_with_their_exit_codes(tmp_path):
    port = free_port()
    router = Peer("router", ["router", "-l", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--json"])
    monitor = None
    try:
        ready = json.loads(router.wait_line(lambda line: line.startswith("{"), timeout=30.0))
        assert ready["listen"] == [f"tcp/127.0.0.1:{port}"]
        wait_port(port)
        with Observer(port) as observer:
            assert "monitor" not in observer.alive()
            monitor = Peer("monitor", ["monitor", *loopback_flags(port), "--json", "--duration", "60"], tmp_path)
            observer.wait_alive({"monitor"}, [router, monitor], timeout=30.0)
            assert "monitor" in observer.alive()
            # the observer keeps each device's latest health (the monitor publishes none: a fake one here)
            observer.session.put(KEYS.health("fusion"), wire.encode_health(
                wire.Health("fusion", 1.0, 1.0, "ok", {}, {}, "")))
            observer.session.put(KEYS.health("armband"), b"not msgpack")
            wait_for(lambda: "fusion" in observer.health and observer.rejected, 10, what="health and a rejection")
            assert observer.health["fusion"].status == "ok"
            assert observer.rejected == 1
            assert monitor.stop(timeout=20.0) == 0
            assert monitor.returncode == 0 and monitor.signaled and not monitor.killed
            assert monitor.log is not None and monitor.log.exists()
            wait_for(lambda: "monitor" not in observer.alive(), 15, interval=0.1, what="the monitor gone")
        assert router.stop(timeout=20.0) == 0
        assert "listening on tcp/127.0.0.1" in router.tail()  # no log dir: stderr collected
    finally:
        for p in (monitor, router):
            if p is not None and p.returncode is None:
                p.kill()


def test_waiting_for_a_peer_that_exits_fails_early_with_its_log(tmp_path):
    port = free_port()
    router = Peer("router", ["router", "-l", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--json"], tmp_path)
    try:
        router.wait_line(timeout=30.0)
        with Observer(port) as observer:
            broken = Peer("fusion", ["fusion", *loopback_flags(port), "--model", str(tmp_path / "missing.npz")],
                          tmp_path)
            # early, because it exited (a timeout would say "did not come up"), whatever the machine's load
            with pytest.raises(RuntimeError, match="fusion exited with [12]") as err:
                observer.wait_alive({"fusion"}, [router, broken], timeout=120.0)
            assert "missing.npz" in str(err.value)  # the log's tail is in the message
            assert broken.stop() in (1, 2)
            with pytest.raises(RuntimeError, match=r"did not come up in 1 s"):
                observer.wait_alive({"actuator"}, [router], timeout=1.0)
    finally:
        assert router.stop(timeout=20.0) == 0


def test_stop_escalates_to_a_kill_when_sigint_is_ignored():
    code = "import signal, sys, time; signal.signal(signal.SIGINT, signal.SIG_IGN); print('up', flush=True); " \
           "time.sleep(60)"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "up"
    called = []
    # escalated, not waited out: the child would exit 0 by itself after its 60 s
    assert stop_process(proc, signal.SIGINT, timeout=0.5, grace=0, before_kill=called.append) is False
    assert proc.returncode == -signal.SIGKILL and called == [proc]
    quick = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    assert stop_process(quick, signal.SIGTERM, timeout=10.0) is True
    assert quick.returncode == -signal.SIGTERM
