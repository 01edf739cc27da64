"""A real glasses driver under the fusion peer: armband replay + ``glasses --driver tobii-g2`` against our Tobii
simulator (gaze at 100 Hz) + ``fusion``. The fusion peer runs in "fusion" mode; the glasses disappear (the
simulator is closed) -> the glasses peer reports the device lost and withdraws its presence -> fusion goes to
"emg_only"; the glasses come back with another clock -> fusion re-syncs and returns to "fusion".

Slow: ~10 s on an idle 2-core machine, a minute or more loaded (trains a small EMG model, starts four processes)."""

import json
import threading

import pytest

from edge import wire
from edge.keys import Keys
from peers.runtime.loopback import Router, open_test_session, spawn_peer, stop_peer, wait_for
from sim_sources.devices.glasses import TobiiG2Sim

KEYS = Keys()


class GazeStream:
    """The simulator's gaze at 100 Hz on a thread, as the glasses stream it."""

    def __init__(self, sim: TobiiG2Sim) -> None:
        self.sim, self._stop = sim, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.01):
            try:
                self.sim.send_gaze(0.5, 0.5)
            except OSError:
                return

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)


@pytest.mark.slow
def test_fusion_falls_back_to_emg_only_when_the_tobii_glasses_are_lost_and_returns(small_recording_dir, emg_model):
    modes: list[str] = []
    with Router() as router, open_test_session(router.endpoint) as s:
        sub = s.declare_subscriber(KEYS.health("fusion"), lambda m: modes.append(
            json.loads(wire.decode_health(m.payload.to_bytes()).message or "{}").get("mode", "")))
        sim = TobiiG2Sim(offset_s=700.0)
        port = sim.port
        stream = GazeStream(sim)
        procs = [spawn_peer("fusion", "--model", str(emg_model), "--quiet", endpoint=router.endpoint),
                 spawn_peer("glasses", "--driver", "tobii-g2", "--driver-opt", "host=127.0.0.1",
                            "--driver-opt", f"port={port}", "--driver-opt", "video=off", "--frames", "off",
                            endpoint=router.endpoint),
                 spawn_peer("armband", "--data", str(small_recording_dir), "--duration", "120",
                            endpoint=router.endpoint)]
        try:
            wait_for(lambda: modes and modes[-1] == "fusion", 90, what="fusion mode")
            stream.stop()
            sim.close()  # the glasses are gone
            wait_for(lambda: modes[-1] == "emg_only", 20, what="EMG-only fallback")
            sim = TobiiG2Sim(port=port, offset_s=-30.0)  # back at once (within the loss timeout), another clock
            stream = GazeStream(sim)
            wait_for(lambda: modes[-1] == "fusion", 30, what="fusion mode again")
        finally:
            stream.stop()
            sim.close()
            for p in procs:
                stop_peer(p)
            sub.undeclare()
