"""Helpers of the glasses driver tests: a running ``gazegrasp glasses --driver ...`` peer and what it publishes."""

from __future__ import annotations

import json
import threading

import numpy as np

from edge import wire
from edge.keys import Keys
from peers.runtime.clock import ClockClient
from peers.runtime.loopback import open_test_session, spawn_peer, stop_peer, wait_for

KEYS = Keys()


class GlassesPeer:
    """Spawns the glasses peer with a driver and collects gaze, frames and health; clock-syncs to it."""

    def __init__(self, endpoint: str, driver: str, opts: dict, *extra: str) -> None:
        self.endpoint = endpoint
        self.gaze: list[wire.GazeSamples] = []
        self.frames: list[wire.SceneFrame] = []
        self.health: list[wire.Health] = []
        self._lock = threading.Lock()
        self.session = open_test_session(endpoint)
        s = self.session
        self.subs = [
            s.declare_subscriber(KEYS.gaze, lambda m: self._add(self.gaze, wire.decode_gaze(m.payload.to_bytes()))),
            s.declare_subscriber(KEYS.frame, lambda m: self._add(self.frames, wire.decode_frame(m.payload.to_bytes()))),
            s.declare_subscriber(KEYS.health("glasses"),
                                 lambda m: self._add(self.health, wire.decode_health(m.payload.to_bytes()))),
        ]
        args = ["--driver", driver]
        for k, v in opts.items():
            args += ["--driver-opt", f"{k}={v}"]
        # --wait-subscribers: the peer reads its driver only once our subscriber is matched (nothing lost to
        # route set-up on a loaded machine)
        self.proc = spawn_peer("glasses", *args, *extra, "--wait-subscribers", "20", "--json", endpoint=endpoint)
        self.clock = ClockClient(s, KEYS.clock("glasses"), interval_s=0.5).start()

    def _add(self, items: list, item) -> None:
        with self._lock:
            items.append(item)

    def samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with self._lock:
            msgs = list(self.gaze)
        if not msgs:
            return np.zeros(0), np.zeros((0, 2), np.float32), np.zeros(0, bool)
        return (np.concatenate([g.t for g in msgs]), np.concatenate([g.xy for g in msgs]),
                np.concatenate([g.valid for g in msgs]))

    def wait_samples(self, n: int, timeout: float = 15.0) -> None:
        wait_for(lambda: len(self.samples()[0]) >= n, timeout, what=f"{n} gaze samples")

    def present(self) -> bool:
        return bool(list(self.session.liveliness().get(KEYS.alive("glasses"), timeout=5.0)))

    def last_health(self) -> wire.Health | None:
        with self._lock:
            return self.health[-1] if self.health else None

    def wait_health(self, predicate, timeout: float = 10.0) -> wire.Health:
        return wait_for(lambda: (h := self.last_health()) is not None and predicate(h) and h, timeout,
                        what="glasses health")

    def wait_synced(self, timeout: float = 10.0) -> None:
        wait_for(lambda: self.clock.snapshot().get("ready") or self.clock.sync.ready, timeout, what="clock sync")

    def stop(self) -> dict:
        self.clock.stop()
        try:
            stop_peer(self.proc)
            out, err = self.proc.communicate(timeout=10)
        finally:
            for sub in self.subs:
                sub.undeclare()
            self.session.close()
        print("glasses peer stderr:", err[-3000:])  # shown by pytest when the test fails
        assert self.proc.returncode == 0, err[-3000:]
        return json.loads(out.strip().splitlines()[-1])


def check_sent(peer: GlassesPeer, sent: list[tuple], clock_tol_s: float = 0.002, t_atol: float = 1e-6) -> None:
    """Every sent (device t, local send t, x, y, valid) arrived once, in order, with its values, and the
    device time maps back to the local send time within ``clock_tol_s`` through the peer's clock. ``t_atol``:
    allowed difference of the published time from the sent one (LSL adds its clock-sync correction)."""
    t, xy, valid = peer.samples()
    assert len(t) == len(sent), (len(t), len(sent))
    seqs = [g.seq for g in peer.gaze]
    assert seqs == list(range(len(seqs)))
    exp = np.asarray([s[0] for s in sent])
    np.testing.assert_allclose(t, exp, rtol=0, atol=t_atol)
    exp_valid = np.asarray([bool(s[4]) for s in sent])
    np.testing.assert_array_equal(valid, exp_valid)
    exp_xy = np.asarray([(s[2], s[3]) for s in sent], np.float32)
    np.testing.assert_allclose(xy[exp_valid], exp_xy[exp_valid], atol=1e-6)
    local = np.asarray([s[1] for s in sent])
    mapped = np.asarray(peer.clock.to_local(t))
    err = np.abs(mapped - local)
    assert err.max() <= clock_tol_s, f"clock mapping error max {err.max() * 1e3:.2f} ms"
