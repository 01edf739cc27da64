"""Clock sync: the pure estimator on simulated probes, and over real Zenoh against real device peers."""

import json
import os

import numpy as np
import pytest

from edge.clock_sync import ClockSync, MonotonicMapper, ProbeResult
from edge.keys import Keys
from peers.runtime import loopback
from peers.runtime.clock import ClockClient, now
from peers.runtime.loopback import Router, open_test_session, spawn_peer, stop_peer, wait_for

loopback.PEER_ENV["PYTHONPATH"] = os.pathsep.join(
    [os.path.dirname(__file__), loopback.PEER_ENV.get("PYTHONPATH", "")])


def _simulate(sync, offset, drift, n_bursts, rng, interval=2.0, asym=0.0):
    truth = lambda L: L + offset + drift * L  # noqa: E731
    for b in range(n_bursts):
        probes = []
        for i in range(8):
            t0 = 100.0 + b * interval + i * 0.064
            up = 1e-4 + rng.exponential(2e-4) + asym
            down = 1e-4 + rng.exponential(2e-4)
            t1 = truth(t0 + up)
            t2 = t1 + 2e-5
            t3 = t0 + up + 2e-5 / (1 + drift) + down
            probes.append(ProbeResult(t0, t1, t2, t3))
        if b == 5:  # one congested burst: every probe slow and asymmetric
            probes = [ProbeResult(p.t0, p.t1 + 0.05, p.t2 + 0.05, p.t3 + 0.1) for p in probes]
        sync.add_burst(probes)
    return truth


@pytest.mark.parametrize("offset,drift", [(5.0, 100e-6), (-3.25, -100e-6), (1234.5, 0.0)])
def test_estimator_recovers_offset_and_drift(offset, drift):
    rng = np.random.default_rng(1)
    sync = ClockSync()
    truth = _simulate(sync, offset, drift, 20, rng)
    assert sync.n_rejected_ == 1  # the congested burst
    L = np.linspace(100.0, 140.0, 50)
    assert np.abs(sync.to_device(L) - truth(L)).max() < 2e-4
    assert np.abs(sync.to_local(truth(L)) - L).max() < 2e-4
    assert sync.drift == pytest.approx(drift, abs=3e-6)


def test_clock_step_restarts_the_fit_drift_and_delay_do_not():
    """A device restarted with another clock is followed from its first burst; +-100 ppm drift, delay noise and
    a congested burst over 60 bursts never count as a step."""
    rng = np.random.default_rng(2)
    for drift in (100e-6, -100e-6):
        sync = ClockSync()
        _simulate(sync, 7.0, drift, 60, rng)
        assert sync.n_steps_ == 0
    sync = ClockSync()
    _simulate(sync, 7.0, 50e-6, 10, rng)
    t0 = 100.0 + 10 * 2.0
    restarted = [ProbeResult(t0 + i * 0.064, t0 + i * 0.064 + 3.0001, t0 + i * 0.064 + 3.0001, t0 + i * 0.064 + 2e-4)
                 for i in range(8)]  # the device came back 3 s behind its old clock
    assert sync.add_burst(restarted)
    assert sync.n_steps_ == 1 and sync.snapshot()["steps"] == 1
    assert sync.offset == pytest.approx(3.0, abs=2e-4) and sync.drift == 0.0
    assert sync.to_local(t0 + 5.0 + 3.0) == pytest.approx(t0 + 5.0, abs=2e-4)


def test_min_rtt_probe_is_kept():
    sync = ClockSync()
    slow = ProbeResult(0.0, 10.004, 10.004, 0.010)  # rtt 10 ms, offset 9.999
    fast = ProbeResult(0.1, 10.1005, 10.1005, 0.101)  # rtt 1 ms, offset 10.0000
    assert sync.add_burst([slow, fast])
    assert sync.offset == pytest.approx(10.0, abs=1e-9)
    assert not sync.add_burst([ProbeResult(1.0, 0.0, 5.0, 1.001)])  # negative rtt: invalid
    assert not sync.add_burst([])


def test_monotonic_mapper_never_goes_back():
    sync = ClockSync()
    sync.add_burst([ProbeResult(0.0, 10.0, 10.0, 0.0)])
    mapper = MonotonicMapper(sync)
    first = mapper(np.array([10.0, 10.5]))
    sync.add_burst([ProbeResult(1.0, 11.01, 11.01, 1.0)])  # offset grows by 10 ms: mapped times jump back
    second = mapper(np.array([10.505, 10.6]))
    assert (np.diff(np.concatenate([first, second])) >= 0).all()


def test_clock_sync_over_zenoh_within_1ms():
    """Two device peers with offsets of seconds and +-100 ppm drift, probed over a real router."""
    devices = {"armband": ("5.0", "100"), "glasses": ("-3.25", "-100")}
    with Router() as router:
        procs = {d: spawn_peer(d, "--driver", f"replay_fixtures:{d}", "--clock-offset", off, "--drift-ppm", ppm,
                               "--duration", "0.2", "--linger", "6", "--json", *(["--frames", "off"] if
                                                                                   d == "glasses" else []),
                               endpoint=router.endpoint) for d, (off, ppm) in devices.items()}
        keys = Keys()
        with open_test_session(router.endpoint, "client") as s:
            clients = {d: ClockClient(s, keys.clock(d), interval_s=0.35, spacing_s=0.01, timeout_s=0.5)
                       for d in devices}
            wait_for(lambda: all(c.probe() is not None for c in clients.values()), 15, what="clocks answering")
            t_begin = now()
            for c in clients.values():
                c.start()
            # 7 bursts each, >= 0.35 s apart: they span >= 2.1 s whatever the machine's load
            wait_for(lambda: all(c.sync.n_bursts_ >= 7 for c in clients.values()), 30, what="7 bursts per clock")
            t_end = now()
            for c in clients.values():
                c.stop()
        summaries = {}
        for d, p in procs.items():
            assert stop_peer(p) == 0
            summaries[d] = json.loads(p.stdout.read().strip().splitlines()[-1])
    for d, (off, ppm) in devices.items():
        sync = clients[d].sync
        assert sync.n_bursts_ >= 6, sync.snapshot()
        w0, r0 = summaries[d]["replay_start_monotonic"], summaries[d]["replay_start_recording"]
        d_ppm = float(ppm) * 1e-6
        L = np.linspace(t_begin + 1.0, t_end, 20)  # after the first bursts
        truth = r0 + (L - w0) + float(off) + d_ppm * (L - w0)
        err = np.abs(sync.to_device(L) - truth)
        print(d, f"max error {err.max() * 1e3:.3f} ms", sync.snapshot())
        assert err.max() < 1e-3, (d, err.max(), sync.snapshot())


def test_drift_waits_for_a_long_enough_span():
    """Bursts 0.3 s apart with 0.2 ms of delay noise: no slope is fitted from them (it would be noise, and
    extrapolated); once the points span min_drift_span_s the 100 ppm drift is fitted."""
    sync = ClockSync()
    drift, offset = 100e-6, 2.0

    def burst(L, e):
        d = L + offset + drift * L + e
        return [ProbeResult(L - 1e-4, d, d, L + 1e-4)]

    noise = [0.0, 2e-4, -2e-4, 2e-4, -2e-4, 0.0, 2e-4]
    for b, e in enumerate(noise):
        sync.add_burst(burst(10.0 + 0.3 * b, e))
    assert sync.drift == 0.0 and sync.n_bursts_ == len(noise)
    assert sync.offset == pytest.approx(offset + drift * 11.8 + noise[-1], abs=1e-12)  # the newest point
    for b in range(1, 11):  # then 2 s apart, with smaller noise: spans 10 s from the 5th
        sync.add_burst(burst(11.8 + 2.0 * b, 2e-5 * (-1) ** b))
        assert (sync.drift == 0.0) == (b < 5)
    assert sync.n_steps_ == 0 and sync.drift == pytest.approx(drift, abs=10e-6)


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_clock_client_waits_for_the_device_and_probes_when_it_appears(mode):
    """No clock queryable: the client does not poll it (its fallback interval is made an hour here), and it
    syncs as soon as the device's queryable is declared (Zenoh's matching status wakes it)."""
    from peers.runtime.clock import serve_clock

    keys = Keys(user="late-clock")
    with Router() as router, open_test_session(router.endpoint, mode) as s, \
            open_test_session(router.endpoint, "peer") as device:
        client = ClockClient(s, keys.clock("fusion"), timeout_s=0.2)
        client.unmatched_interval_s = 3600.0
        client.start()
        try:
            wait_for(lambda: client._next_id >= 1, 10, what="a first probe, to nobody")
            wait_for(lambda: client._nobody_answers(), 10, what="no match known")
            q = serve_clock(device, keys.clock("fusion"), now)
            # only the match can wake it within the hour: it synced because the queryable appeared
            wait_for(lambda: client.sync.ready, 10, what="synced once the device appeared")
            q.undeclare()
        finally:
            client.stop()
