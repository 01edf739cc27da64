"""Helpers for the secure-profile tests: a generated deployment on a free loopback port, its router as a
subprocess (``gazegrasp router -c DIR/router/zenoh.json5``), device sessions opened from the generated
configs, and a thread-safe sample collector."""

from __future__ import annotations

import json
import subprocess
import threading
from pathlib import Path

import zenoh

from edge.access_control import parse_devices
from peers.runtime.loopback import PEER_ENV, free_port, stop_peer, wait_for, wait_port
from peers.runtime.security import Deployment, write_deployment
from peers.runtime.supervision import spawn

ALL_DEVICES = ("router", "armband", "glasses", "fusion", "actuator", "recorder", "monitor")


def make_deployment(out: Path, user: str = "alice", devices=ALL_DEVICES, mode: str = "peer",
                    port: int | None = None, **kw) -> Deployment:
    return write_deployment(out, user, parse_devices(list(devices)), router=f"127.0.0.1:{port or free_port()}",
                            peer_mode=mode, **kw)


def router_port(dep: Deployment) -> int:
    return int(dep.router.rpartition(":")[2])


class SecureRouter:
    """``gazegrasp router -c <dep>/router/zenoh.json5`` as a subprocess; restartable."""

    def __init__(self, dep: Deployment, device: str = "router"):
        self.dep, self.device = dep, device
        self.proc: subprocess.Popen | None = None

    def start(self) -> SecureRouter:
        self.proc = spawn(["router", "-c", str(self.dep.config_path(self.device)), "--json"], env=PEER_ENV)
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"secure router failed: {self.proc.stderr.read()}")
        self.info = json.loads(line)
        wait_port(router_port(self.dep))
        return self

    def kill(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def stop(self) -> None:
        if self.proc:
            stop_peer(self.proc)

    def __enter__(self) -> SecureRouter:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()


def open_device(dep: Deployment, device: str, **overrides) -> zenoh.Session:
    """A session with ``device``'s generated config; ``overrides`` are ``path=json-value`` replacements."""
    config = zenoh.Config.from_file(str(dep.config_path(device)))
    for key, value in overrides.items():
        config.insert_json5(key.replace("__", "/"), json.dumps(value))
    return zenoh.open(config)


class Collector:
    """Callback target collecting ``(key, payload)`` of samples, thread-safe."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def payloads(self) -> list[bytes]:
        with self._lock:
            return [p for _, p in self.items]


def flush_links(marks: list[tuple[zenoh.Session, str, Collector]], timeout: float = 10.0,
                tag: bytes = b"flush") -> None:
    """The wait of a negative test (something must NOT arrive): each ``(session, key, collector)`` puts a
    permitted marker on ``key``, repeated until ``collector`` has it. A link's messages are handled in order, so
    once the marker is through, whatever that session sent before it has been routed or refused."""
    tags = [b"%s-%d-%s" % (tag, i, key.encode()) for i, (_, key, _) in enumerate(marks)]

    def through() -> bool:
        done = True
        for (session, key, collector), tag in zip(marks, tags, strict=True):
            if tag not in collector.payloads():
                session.put(key, tag)
                done = False
        return done

    wait_for(through, timeout, interval=0.05, what="markers sent after")


# ------------------------------------------------------------------------------------ real peers, secure
TESTS_DIR = Path(__file__).resolve().parent


def peer_env(**extra: str) -> dict[str, str]:
    """Environment of a spawned peer: tests/ importable (``--driver replay_fixtures:armband``)."""
    import os

    path = os.pathsep.join(p for p in (str(TESTS_DIR), PEER_ENV.get("PYTHONPATH", "")) if p)
    return {**PEER_ENV, "PYTHONPATH": path, **extra}


def spawn_secure(dep: Deployment, command: str, device: str, *args: str, **env: str) -> subprocess.Popen:
    """``gazegrasp <command> -c <dep>/<device>/zenoh.json5 --user <user> ARGS`` as a subprocess."""
    return spawn([command, "-c", str(dep.config_path(device)), "--user", dep.user, *args], env=peer_env(**env))


def model_id_of(path: Path) -> str:
    from peers.runtime.model_files import load_model

    return load_model(path).info["model_id"]
