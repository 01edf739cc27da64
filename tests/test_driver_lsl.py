"""``gazegrasp armband --driver lsl`` against a real pylsl StreamOutlet in this process (machine-local LSL)."""

import threading
import time
import uuid

import numpy as np
import pytest
import zenoh

from peers.runtime.loopback import wait_for
from tests.armband_watch import ArmbandWatch

pylsl = pytest.importorskip("pylsl")

FS = 2000.0
N_CH = 12


def make_outlet(name: str, source_id: str, n_channels: int = N_CH, unit: str = "microvolts"):
    info = pylsl.StreamInfo(name, "EMG", n_channels, FS, pylsl.cf_float32, source_id)
    chans = info.desc().append_child("channels")
    for i in range(n_channels):
        ch = chans.append_child("channel")
        ch.append_child_value("label", f"EMG{i + 1}")
        ch.append_child_value("unit", unit)
        ch.append_child_value("type", "EMG")
    return pylsl.StreamOutlet(info, 20)


def value_uv(k: np.ndarray) -> np.ndarray:
    """Sample values in µV (exact in float32): distinct per channel and sample."""
    k = np.asarray(k)
    return (((k[:, None] % 4000) - 2000) + 3 * np.arange(N_CH)[None, :]).astype(np.float32)


class Pusher:
    """Pushes samples k0, k0+1, ... in 10 ms chunks at FS, stamped t0 + k / FS on the LSL clock (capture times)."""

    def __init__(self, outlet, t0: float, k0: int = 0, nan_at=(), back_at=()) -> None:
        self.outlet, self.t0, self.k = outlet, t0, k0
        self.nan_at, self.back_at = set(nan_at), set(back_at)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def run(self) -> None:
        while not self.stop.is_set():
            k = np.arange(self.k, self.k + 20)
            due = self.t0 + (k[-1] + 1) / FS
            while pylsl.local_clock() < due:
                time.sleep(0.0005)
            x = value_uv(k)
            ts = self.t0 + k / FS
            for i, kk in enumerate(k):
                if kk in self.nan_at:
                    x[i, 4] = np.nan
                if kk in self.back_at:
                    ts[i] = ts[i] - 0.05
            self.outlet.push_chunk(x, ts.tolist())
            self.k += 20

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *_exc):
        self.stop.set()
        self.thread.join()


def test_lsl_peer_units_clock_gaps_faults_and_outlet_loss(router):
    """µV -> V, every sample in order, synced times (<= 2 ms); a NaN sample and a backwards timestamp are
    rejected, a 100 ms hole is one counted gap; the outlet closed -> lost in health and presence; a new
    outlet of the same source -> back, the outage one more gap."""
    name = f"gg-test-emg-{uuid.uuid4().hex[:8]}"
    with ArmbandWatch(router.endpoint) as w:
        outlet = make_outlet(name, name)
        w.spawn("--driver", "lsl", "--driver-opt", f"name={name}", "--driver-opt", "timeout=0.5")
        wait_for(outlet.have_consumers, 20, what="the peer's inlet")
        t0 = pylsl.local_clock() + 0.05
        with Pusher(outlet, t0, nan_at=[300], back_at=[900]) as p:
            w.wait_samples(1500)
            p.k += 200  # 100 ms hole: samples never sent
            w.wait_samples(3000)
        n_first = w.n_samples()
        wait_for(lambda: zenoh.SampleKind.PUT in w.presence, 5, what="presence")
        del outlet, p  # the outlet disappears
        w.wait_health(lambda h: h.status == "degraded" and "device lost" in h.message)
        wait_for(lambda: zenoh.SampleKind.DELETE in w.presence, 5, what="presence withdrawn")
        outlet = make_outlet(name, name)  # the source returns
        t1 = pylsl.local_clock() + 0.05
        k1 = int(np.ceil((t1 - t0) * FS))
        with Pusher(outlet, t0, k0=k1):
            wait_for(lambda: w.presence.count(zenoh.SampleKind.PUT) >= 2, 15, what="presence back")
            w.wait_samples(n_first + 1000)
            back = w.wait_health(lambda h: h.status == "ok" and h.counters.get("emg.gaps", 0) >= 2)
        assert w.stop() == 0
        x, t = w.samples()
        local = w.to_local(t)
        seqs = [c.seq for c in w.chunks]
    assert seqs == list(range(len(seqs)))
    assert x.shape[1] == N_CH
    k = np.round((t - t0) * FS).astype(int)  # sample index from the published time
    assert np.all(np.diff(k) > 0)
    np.testing.assert_array_equal(x, (value_uv(k).astype(np.float64) * 1e-6).astype(np.float32))  # volts
    assert 300 not in k and 900 not in k  # the NaN sample and the backwards stamp: never published
    err = local - (t0 + k / FS)  # capture time on the LSL clock == this process's monotonic clock
    assert np.abs(err).max() <= 2e-3, np.abs(err).max()
    c = back.counters
    assert c["emg.rejected_nan"] == 1 and c["emg.rejected_backwards"] == 1
    assert c["emg.gaps"] == 2 and c["device.lost"] >= 1
    assert c["emg.gap_samples"] >= 200 + 100  # the hole, and the outage


def test_lsl_driver_refuses_changed_channel_count_and_missing_units():
    from peers.drivers.lsl_emg import LslEmgDriver

    name = f"gg-test-emg-{uuid.uuid4().hex[:8]}"
    outlet = make_outlet(name, name, n_channels=4, unit="")
    driver = LslEmgDriver(pylsl, name=name, type="EMG", timeout=0.5)
    driver.start()
    try:
        wait_for(lambda: "no unit" in driver.lost_reason, 10, what="refused for missing units")
        assert not driver.connected
    finally:
        driver.close()
    driver = LslEmgDriver(pylsl, name=name, type="EMG", timeout=0.5, unit="mV")
    driver.start()
    try:
        wait_for(outlet.have_consumers, 10, what="inlet")
        outlet.push_chunk(np.ones((5, 4), np.float32), (pylsl.local_clock() - np.arange(5)[::-1] / FS).tolist())
        chunk = wait_for(lambda: driver.read(0.05), 5, what="a chunk")
        np.testing.assert_array_equal(chunk.samples, np.full((chunk.n_samples, 4), 1e-3, np.float32))  # mV
        del outlet
        wait_for(lambda: not driver.connected, 10, what="lost")
        other = make_outlet(name, name, n_channels=6)  # comes back with another layout
        wait_for(lambda: driver.counters().get("emg.rejected_stream", 0) >= 1, 15, what="refused stream")
        assert not driver.connected and "restart the peer" in driver.lost_reason
        del other
    finally:
        driver.close()


def test_lsl_driver_with_liblsl_dejitter_on_a_gap_free_stream():
    """dejitter=liblsl (liblsl's own smoothing) on a gap-free stream: every sample, times on the LSL clock."""
    from peers.drivers.lsl_emg import LslEmgDriver

    name = f"gg-test-emg-{uuid.uuid4().hex[:8]}"
    outlet = make_outlet(name, name)
    driver = LslEmgDriver(pylsl, name=name, type="", timeout=1.0, dejitter="liblsl")
    driver.start()
    try:
        wait_for(outlet.have_consumers, 10, what="inlet")
        t0 = pylsl.local_clock() + 0.05
        with Pusher(outlet, t0) as p:
            wait_for(lambda: p.k >= FS, 30, what="1 s of samples pushed")  # counted, whatever the machine's load
            p.stop.set()
        chunks = []
        while (c := driver.read(0.3)) is not None:
            chunks.append(c)
    finally:
        driver.close()
    x = np.concatenate([c.samples for c in chunks])
    t = np.concatenate([c.times() for c in chunks])
    k = np.round((t - t0) * FS).astype(int)
    np.testing.assert_array_equal(k, np.arange(k[0], k[0] + len(k)))  # contiguous, in order
    np.testing.assert_array_equal(x, (value_uv(k).astype(np.float64) * 1e-6).astype(np.float32))
    assert np.abs(t - (t0 + k / FS)).max() <= 2e-3
