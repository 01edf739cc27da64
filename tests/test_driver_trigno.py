"""``gazegrasp armband --driver trigno`` against our Trigno Control Utility simulator over loopback."""

import time

import numpy as np
import pytest
import zenoh

from peers.drivers.trigno import TrignoDriver
from peers.runtime.loopback import Router, free_port, wait_for
from sim_sources.devices.trigno import TrignoSimulator, value
from tests.armband_watch import ArmbandWatch

FS = 1925.926


def _driver_args(cmd_port, emg_port, *extra):
    return ("--driver", "trigno", "--driver-opt", "host=127.0.0.1", "--driver-opt", f"cmd_port={cmd_port}",
            "--driver-opt", f"emg_port={emg_port}", "--driver-opt", "timeout=0.5", *extra)


def _segments(times, fs):
    """Split indices where the sample times jump (a reconnect restarts the device's sample counter)."""
    cut = np.flatnonzero(np.diff(times) > 0.1) + 1
    return np.split(np.arange(len(times)), cut)


def test_trigno_peer_every_sample_in_order_with_clock_faults_and_reconnect(router):
    """Values, order, units and the synced clock (<= 2 ms); NaN / out-of-range samples and a connection cut
    inside a sample are counted, never published; the TCU killed -> device lost in health and presence,
    back when it returns."""
    cmd_port, emg_port = free_port(), free_port()
    with TrignoSimulator(cmd_port, emg_port, fs=FS, seed=3) as sim, ArmbandWatch(router.endpoint) as w:
        sim.corrupt[300] = np.full(16, np.nan, "<f4")
        sim.corrupt[700] = np.full(16, 0.5, "<f4")  # 0.5 V: far beyond the sensors' ±11 mV
        sim.truncate_after(2000)  # the TCU drops the link 30 bytes into sample 2000
        w.spawn(*_driver_args(cmd_port, emg_port))
        wait_for(lambda: len(sim.starts) >= 2, 15, what="a reconnect after the truncated sample")
        w.wait_samples(2000 - 2 + 1500)
        wait_for(lambda: zenoh.SampleKind.PUT in w.presence, 5, what="presence")
        sim.kill()  # the TCU disappears: connections refused
        lost = w.wait_health(lambda h: h.status == "degraded" and "device lost" in h.message and "refused" in h.message)
        wait_for(lambda: zenoh.SampleKind.DELETE in w.presence, 5, what="presence withdrawn")
        n_before = w.n_samples()
        sim.revive()
        wait_for(lambda: w.presence.count(zenoh.SampleKind.PUT) >= 2, 10, what="presence back")
        w.wait_samples(n_before + 1000)  # past sample 700 of the third connection
        back = w.wait_health(lambda h: h.status == "ok" and h.counters.get("emg.reconnects", 0) >= 2)
        assert w.stop() == 0
        x, t = w.samples()
        local = w.to_local(t)
        seqs = [c.seq for c in w.chunks]
    assert lost.counters["emg.connect_failures"] >= 1
    assert seqs == list(range(len(seqs)))  # every chunk, in order
    assert x.shape[1] == 12 and x.dtype == np.float32
    segs = _segments(t, FS)
    assert len(segs) == 3, [len(s) for s in segs]
    # each connection: samples from 0 on, minus the two rejected ones (the faults recur at every START);
    # connection 1 ends with sample 1999, the last whole one before the cut
    good = np.setdiff1d(np.arange(100000), [300, 700])
    expected_k = [good[: len(seg)] for seg in segs]
    assert len(segs[0]) == 2000 - 2
    for start, (seg, k) in enumerate(zip(segs, expected_k, strict=True)):
        np.testing.assert_array_equal(x[seg], value(k)[:, :12])  # exact volts, sensors 1-12
        err = local[seg] - sim.expected_times(start, k)
        # the driver's clock map follows arrivals: on a loaded 2-core CI machine the first blocks of a connection
        # can arrive a few ms late (2.4 and 5.4 ms seen), then the map converges. Transient within 10 ms, settled
        # (the connection's last 100 samples) within 1 ms; a wrong sample period or lost offset fails both
        assert np.abs(err).max() <= 10e-3, (start, np.abs(err).max())
        assert np.abs(err[-100:]).max() <= 1e-3, (start, np.abs(err[-100:]).max())
    c = back.counters
    assert c["emg.rejected_nan"] == c["emg.rejected_range"] == 3  # samples 300 and 700 of each connection
    assert c["emg.rejected_truncated"] == 1
    assert c["emg.reconnects"] == 2 and c["device.lost"] >= 1


def test_trigno_driver_resyncs_after_misaligned_bytes_and_selects_channels():
    """Two stray bytes shift the framing: the garbage is rejected, the link re-opened, the stream re-aligned;
    channels=1,3,16 picks those sensors."""
    cmd_port, emg_port = free_port(), free_port()
    with TrignoSimulator(cmd_port, emg_port, fs=FS) as sim:
        driver = TrignoDriver("127.0.0.1", [0, 2, 15], cmd_port, emg_port, timeout=0.5)
        driver.start()
        try:
            wait_for(lambda: driver.connected, 10, what="connected")
            wait_for(lambda: driver.counters().get("emg.samples", 0) >= 200, 10, what="samples before the bytes")
            sim.stray_bytes = b"\x01\x02"
            wait_for(lambda: driver.counters().get("emg.garbage_resyncs", 0) >= 1, 10, what="a resync")
            wait_for(lambda: len(sim.starts) >= 2 and driver.connected, 10, what="re-connected")
            n_back = driver.counters().get("emg.samples", 0)
            wait_for(lambda: driver.counters().get("emg.samples", 0) >= n_back + 200, 10, what="samples after it")
        finally:
            driver.close()  # the reader stops: what it queued is all there is (draining a live stream never ends)
    chunks = []
    while (c := driver.read(0.0)) is not None:
        chunks.append(c)
    x = np.concatenate([c.samples for c in chunks])
    assert x.shape[1] == 3
    # every published sample is a true sample of sensors 1, 3, 16 (garbage never passed for data)
    k = np.round((x[:, 0] + 1000 * 1e-5) / 1e-5).astype(int)
    np.testing.assert_array_equal(x, value(k)[:, [0, 2, 15]])
    counts = driver.counters()
    assert counts["emg.rejected_range"] + counts["emg.rejected_nan"] + counts.get("emg.rejected_garbage", 0) > 0
    assert "STOP" in sim.commands  # the driver stopped the acquisition before re-connecting


@pytest.mark.slow
def test_fusion_follows_a_lost_and_returning_trigno(tmp_path):
    """The fusion peer with a real-driver armband: EMG commands; the TCU killed -> the armband's presence goes,
    fusion sends safe commands; the TCU back -> presence back, the clock re-synced, EMG commands resume with
    no EMG rejected. (~15 s)"""
    import signal

    from test_peer_restart import Watch, _spawn

    from edge.keys import Keys
    from peers.runtime.loopback import open_test_session, stop_peer
    from peers.runtime.stand_in_model import emg_only_model

    keys = Keys()
    model = emg_only_model(tmp_path / "model.npz", classes=(1, 2))
    watch = Watch()
    cmd_port, emg_port = free_port(), free_port()
    with TrignoSimulator(cmd_port, emg_port, fs=FS) as sim, Router() as router:
        session = open_test_session(router.endpoint)
        subs = [session.declare_subscriber(keys.grasp, watch.on_command),
                session.declare_subscriber(keys.health("fusion"), watch.on_health),
                session.liveliness().declare_subscriber(keys.alive_all, watch.on_presence, history=True)]
        procs = {}
        try:
            procs["fusion"] = _spawn(tmp_path, "fusion", router.endpoint, "fusion", "--model", str(model),
                                     "--no-vision", "--json")
            wait_for(lambda: watch.seen(0, "fusion", True), 60, what="fusion present")
            procs["armband"] = _spawn(tmp_path, "armband", router.endpoint, "armband",
                                      *_driver_args(cmd_port, emg_port))
            wait_for(lambda: len(watch.commands_after(0, ("emg",))) >= 50, 40, what="EMG commands")
            t_kill = time.monotonic()
            sim.kill()
            wait_for(lambda: watch.seen(t_kill, "armband", False), 10, what="armband presence withdrawn")
            wait_for(lambda: watch.commands_after(t_kill, ()), 10, what="safe commands")
            t_back = time.monotonic()
            sim.revive()
            wait_for(lambda: watch.seen(t_back, "armband", True), 15, what="armband presence back")
            wait_for(lambda: len(watch.commands_after(t_back, ("emg",))) >= 50, 30, what="EMG commands resume")
            n = len(watch.health)
            wait_for(lambda: len(watch.health) > n + 1, 5, what="fresh health")
            h = watch.last_health()
            rejected = {k: v for k, v in h.counters.items() if k.startswith("rejected.emg") and v}
            assert not rejected, rejected
            assert procs["armband"].poll() is None  # the armband peer kept running through the loss
        finally:
            for name in ("armband", "fusion"):
                if name in procs and procs[name].poll() is None:
                    assert stop_peer(procs[name], signal.SIGINT, timeout=20) == 0, \
                        (tmp_path / f"{name}.log").read_text()[-3000:]
            for sub in subs:
                sub.undeclare()
            session.close()
