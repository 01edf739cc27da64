"""A fleet of peers on loopback, started in order and watched: router, then the compute side, then the devices.

:class:`LoopbackFleet` (a context manager) is the one way the commands that run the whole system (``demo``,
``bench``) and the benchmarks start it:

    with LoopbackFleet(run_dir) as fleet:           # router on a free port; waits until it accepts connections;
        fleet.start("fusion", ["fusion", *fleet.flags, "--model", path])   # then the observer's session
        fleet.wait_present({"fusion"})              # liveliness presence, failing early if a peer exits
        fleet.start_replay_devices(plan_path, start, [*fleet.flags, "--json"])
        ...
    fleet.codes                                     # every peer's exit code, router last

Stopping (on exit, or :meth:`LoopbackFleet.stop`): the device peers may first end by themselves (``device_wait_s``),
then every peer but the router gets SIGINT at once (they stop in parallel), each is collected, the router last,
and the observer's session is closed (what it received stays readable).

:class:`SystemObserver`: the observer the demo and the bench use (grasp commands, fixations, postures).
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from peers.runtime import supervision
from peers.runtime.supervision import Peer, free_port, loopback_endpoint, loopback_flags, wait_port
from sim_sources.replay_plan import PLAN_ENV, START_ENV

#: the router accepts connections within this, s (a loaded 2-core machine starts an interpreter slowly)
ROUTER_START_TIMEOUT_S = 60.0
#: fusion (model and backbone load, warm-up) and the actuator must be present within this, s
PEER_START_TIMEOUT_S = 120.0
#: each peer's exit after SIGINT is awaited this long before it is terminated, s
PEER_STOP_TIMEOUT_S = 20.0
#: device peers end by themselves after replay + linger: wait this long before signalling them, s
DEVICE_EXIT_WAIT_S = 5.0
#: how long a replay may overrun its planned duration before a watch gives up, s
REPLAY_OVERRUN_S = 30.0
#: wait for the last commands in flight after a replay, s (many ticks at 10 ms)
IN_FLIGHT_S = 0.5
#: the device peers of a replay plan (``sim_sources.replay_plan``'s drivers)
DEVICES = ("armband", "glasses")


class SystemObserver(supervision.Observer):
    """The demo's own Zenoh session: records grasp commands, fixations, health and postures as received."""

    def __init__(self, port: int) -> None:
        super().__init__(port)
        wire = self.wire
        self.commands: list[tuple[float, Any]] = []  # (receipt time, command)
        self.fixations: list[Any] = []
        self.postures: list[Any] = []

        def handler(rx) -> None:
            with self.lock:
                if rx.stream == "grasp":
                    self.commands.append((rx.t, rx.msg))
                elif rx.stream == "fixation":
                    self.fixations.append(rx.msg)
                else:
                    self.postures.append(rx.msg)

        self.subs += [self._sub(key, stream, decoder, handler)
                      for key, stream, decoder in ((self.keys.grasp, "grasp", wire.decode_grasp),
                                                   (self.keys.fixation, "fixation", wire.decode_fixation),
                                                   (self.keys.posture, "posture", wire.decode_posture))]


class LoopbackFleet:
    """The system's peers as ``gazegrasp`` processes around one loopback router (module doc).

    ``run_dir``: where each peer's stderr log goes (``NAME.log``); ``port``: the router's (default a free one);
    ``observer``: the :class:`peers.runtime.supervision.Observer` class of :attr:`observer`; ``device_wait_s``: how long
    the device peers are given to end by themselves before the fleet is stopped.
    """

    def __init__(self, run_dir: Path, port: int | None = None, observer: type[supervision.Observer] = SystemObserver,
                 device_wait_s: float = 0.0, stop_timeout_s: float = PEER_STOP_TIMEOUT_S) -> None:
        self.run_dir = Path(run_dir)
        self.port = port or free_port()
        self.endpoint = loopback_endpoint(self.port)
        self.flags = loopback_flags(self.port)  # a peer's flags: connect to the router, stay on loopback
        self.peers: dict[str, Peer] = {}
        self.codes: dict[str, int] = {}
        self.observer: Any = None
        self._observer_class, self.device_wait_s, self.stop_timeout_s = observer, device_wait_s, stop_timeout_s
        self._stopped = False

    def __enter__(self) -> LoopbackFleet:
        try:
            router = self.start("router", ["router", "-l", self.endpoint, "--no-multicast-scouting"])
            try:
                wait_port(self.port, ROUTER_START_TIMEOUT_S)
            except TimeoutError as exc:
                raise RuntimeError(f"{exc}; router exit {router.returncode}:\n{router.tail()}") from None
            self.observer = self._observer_class(self.port)
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *_exc) -> None:
        self.stop()

    def start(self, name: str, argv: Sequence[str], env: dict[str, str] | None = None) -> Peer:
        """Start ``gazegrasp ARGV...`` as peer ``name`` (``env``: extra environment variables)."""
        self.peers[name] = Peer(name, list(argv), self.run_dir, env)
        return self.peers[name]

    def wait_present(self, names: str | Iterable[str], timeout: float = PEER_START_TIMEOUT_S) -> None:
        """Wait until the devices ``names`` are present (liveliness tokens); ``RuntimeError`` with the log's tail as
        soon as one of the fleet's peers exits meanwhile, or after ``timeout`` s."""
        self.observer.wait_alive(names, self.peers.values(), timeout)

    def start_replay_devices(self, plan_path: Path, start: float, common: Sequence[str],
                             armband: Sequence[str] = (), glasses: Sequence[str] = ("--frames", "query")) -> None:
        """The armband and glasses peers replaying the plan at ``plan_path`` from the shared instant ``start``
        (monotonic s); ``common``: both peers' flags, ``armband``/``glasses``: each one's own."""
        env = {PLAN_ENV: str(plan_path), START_ENV: repr(start)}
        self.start("armband", ["armband", "--driver", "sim_sources.replay_plan:armband", *common, *armband], env)
        self.start("glasses", ["glasses", "--driver", "sim_sources.replay_plan:glasses", *glasses, *common], env)

    def stop(self) -> dict[str, int]:
        """Stop every peer (module doc); their exit codes (also :attr:`codes`). Idempotent."""
        if self._stopped:
            return self.codes
        self._stopped = True
        if self.device_wait_s > 0:
            for name in DEVICES:  # they end by themselves after the replay (+ linger)
                if name in self.peers and not self.peers[name].killed:
                    try:
                        self.peers[name].proc.wait(self.device_wait_s)
                    except subprocess.TimeoutExpired:
                        pass
        rest = [p for name, p in reversed(self.peers.items()) if name != "router"]
        for p in rest:  # signal all, then collect: they stop in parallel
            p.interrupt()
        for p in rest:
            self.codes[p.name] = p.stop(timeout=self.stop_timeout_s)
        if "router" in self.peers:
            self.codes["router"] = self.peers["router"].stop(timeout=self.stop_timeout_s)
        if self.observer is not None:
            self.observer.close()
        return self.codes
