"""``gazegrasp monitor``: live terminal view of one user's system.

Shows: peers present (liveliness tokens, with join/leave events), per-stream message and sample rates,
sequence gaps and missing messages, messages this monitor rejected (with the last reason) and the
rejection counters every peer reports in its health, device clock offsets/drift/RTT (the monitor probes
the armband and glasses clocks itself), the current grasp command and the actuator's posture.

``--json``: instead of the live view, watch for ``--duration`` seconds (default 3) and print one JSON
snapshot (``peers``, ``presence_events``, ``streams``, ``clocks``, ``grasp``, ``posture``, ``rejected``).
``--duration`` also ends the live view. ``--interval`` sets the refresh period.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import deque
from typing import Any

import zenoh

from edge import wire
from edge.keys import STREAMS
from peers.runtime.clock import ClockClient
from peers.runtime.health import declare_presence
from peers.runtime.receiving import Received, Receiver
from peers.runtime.session import ZenohOptions, add_key_arguments, add_zenoh_arguments, keys_from_args, open_session
from peers.runtime.signals import Shutdown
from peers.runtime.stats import StreamStats

_DECODERS = {stream: wire.DECODERS[kind] for stream, (_, kind) in STREAMS.items() if stream != "frame_query"}
_DECODERS["health"] = wire.decode_health


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    add_key_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON snapshot after --duration s")
    parser.add_argument("--duration", type=float, default=None, help="seconds to run (json default 3)")
    parser.add_argument("--interval", type=float, default=1.0, help="refresh period of the live view, s")
    parser.add_argument("--no-clocks", dest="clocks", action="store_false", help="do not probe device clocks")


class Monitor:
    def __init__(self, session: zenoh.Session, keys, probe_clocks: bool = True) -> None:
        self.session, self.keys = session, keys
        self.stats = StreamStats()
        self.lock = threading.Lock()
        self.present: dict[str, dict[str, Any]] = {}
        self.events: deque[dict[str, Any]] = deque(maxlen=1000)  # bounded: a long run with flapping peers
        self.health: dict[str, wire.Health] = {}
        self.grasp: wire.GraspCommand | None = None
        self.posture: wire.PostureEvent | None = None
        self.started = time.monotonic()
        self.clocks = {d: ClockClient(session, keys.clock(d), stats=self.stats, stream=f"clock.{d}")
                       for d in ("armband", "glasses")} if probe_clocks else {}
        self.receiver = Receiver(self.stats, self._on_message, route=self._route)
        self._subs = []

    def start(self) -> Monitor:
        self._subs.append(self.session.liveliness().declare_subscriber(self.keys.alive_all, self._on_alive,
                                                                       history=True))
        self._subs.append(self.session.declare_subscriber(self.keys.all, self._on_sample))
        for client in self.clocks.values():
            client.start()
        return self

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            device, _ = self.keys.parse(str(sample.key_expr))
        except ValueError:
            return
        joined = sample.kind == zenoh.SampleKind.PUT
        t = time.monotonic() - self.started
        with self.lock:
            self.present[device] = {"present": joined, "since_s": t}
            self.events.append({"t_s": round(t, 4), "device": device, "event": "join" if joined else "leave"})

    def _route(self, key: str) -> tuple[str, Any] | None:
        """A key of this user with a known stream -> (``device/stream``, its decoder); others are ignored."""
        try:
            device, stream = self.keys.parse(key)
        except ValueError:
            return None
        decoder = _DECODERS.get(stream)
        return None if decoder is None else (f"{device}/{stream}", decoder)

    def _on_message(self, rx: Received) -> None:
        """Keep the latest health per device, grasp command and posture."""
        msg = rx.msg
        with self.lock:
            if isinstance(msg, wire.Health):
                self.health[rx.stream.split("/", 1)[0]] = msg
            elif isinstance(msg, wire.GraspCommand):
                self.grasp = msg
            elif isinstance(msg, wire.PostureEvent):
                self.posture = msg

    def _on_sample(self, sample: zenoh.Sample) -> tuple[str, str, Any] | None:
        """Decode, count (:class:`peers.runtime.receiving.Receiver`) and keep the latest health/grasp/posture;
        ``(device, stream, message)`` of an accepted message, else None."""
        rx = self.receiver(sample)
        if rx is None:
            return None
        device, stream = rx.stream.split("/", 1)
        return device, stream, rx.msg

    def snapshot(self) -> dict[str, Any]:
        streams = self.stats.snapshot()["streams"]
        with self.lock:
            peers = {d: {**p, "health": None} for d, p in self.present.items()}
            peer_rejections = {}
            for device, h in self.health.items():
                peers.setdefault(device, {"present": None, "since_s": None})["health"] = {
                    "status": h.status, "uptime_s": h.uptime, "message": h.message, "rates": h.rates}
                peer_rejections[device] = {k: v for k, v in h.counters.items() if v and _is_rejection(k)}
            grasp = None if self.grasp is None else {"grasp": self.grasp.grasp, "name": self.grasp.name,
                                                     "t": self.grasp.t, "seq": self.grasp.seq,
                                                     "cues": list(self.grasp.cues), "model_id": self.grasp.model_id}
            posture = None if self.posture is None else {"grasp": self.posture.grasp, "name": self.posture.name,
                                                         "reason": self.posture.reason, "t": self.posture.t}
            events = list(self.events)
        clocks = {d: c.snapshot() for d, c in self.clocks.items()}
        mine = {k: {"rejected": v["rejected"], "by_reason": v["rejected_by"], "handler_errors": v["handler_errors"],
                    "last_error": v["last_error"]} for k, v in streams.items() if v["rejected"] or v["handler_errors"]}
        return {"elapsed_s": time.monotonic() - self.started, "peers": peers, "presence_events": events,
                "streams": {k: {f: v[f] for f in ("msg_hz", "sample_hz", "received", "rejected", "gaps", "missing",
                                                  "bytes")} for k, v in streams.items()},
                "clocks": clocks, "grasp": grasp, "posture": posture,
                "rejected": {"monitor": mine, "peers": peer_rejections}}

    def stop(self) -> None:
        for client in self.clocks.values():
            client.stop()
        for sub in self._subs:
            sub.undeclare()


_REJECTION_COUNTERS = ("actuator.malformed", "actuator.out_of_order", "actuator.stale", "actuator.future")


def _is_rejection(counter: str) -> bool:
    return counter.startswith(("rejected.", "rejected_by.", "handler_errors.")) or counter in _REJECTION_COUNTERS


def render(snap: dict[str, Any], base: str) -> str:
    lines = [f"gazegrasp monitor  {base}  t={snap['elapsed_s']:.1f}s", "", "PEERS"]
    for d, p in sorted(snap["peers"].items()):
        h = p.get("health") or {}
        state = "up" if p.get("present") else ("DOWN" if p.get("present") is False else "?")
        lines.append(f"  {d:<10} {state:<5} {h.get('status', ''):<9} {h.get('message', '')}")
    lines += ["", f"STREAMS {'msg/s':>8} {'samp/s':>9} {'recv':>8} {'gaps':>5} {'miss':>5} {'rej':>5}"]
    for k, s in sorted(snap["streams"].items()):
        lines.append(f"  {k:<22} {s['msg_hz']:8.1f} {s['sample_hz']:9.1f} {s['received']:8d} {s['gaps']:5d} "
                     f"{s['missing']:5d} {s['rejected']:5d}")
    lines += ["", "CLOCKS (device - monitor)"]
    for d, c in snap["clocks"].items():
        if c["ready"]:
            lines.append(f"  {d:<10} offset {c['offset_s']:+.6f} s  drift {c['drift_ppm']:+7.1f} ppm  "
                         f"rtt {c['rtt_s'] * 1e3:.2f} ms")
        else:
            lines.append(f"  {d:<10} (no reply)")
    g, p = snap["grasp"], snap["posture"]
    lines += ["", f"GRASP    {g['name']} (id {g['grasp']}, seq {g['seq']}, cues {'+'.join(g['cues'])})" if g
              else "GRASP    -", f"POSTURE  {p['name']} ({p['reason']})" if p else "POSTURE  -", "", "REJECTED"]
    for k, v in snap["rejected"]["monitor"].items():
        reasons = " ".join(f"{r}={n}" for r, n in sorted(v.get("by_reason", {}).items()))
        errors = f"  handler errors {v['handler_errors']}" if v.get("handler_errors") else ""
        lines.append(f"  monitor {k}: {v['rejected']} ({reasons}){errors}  last: {v['last_error'][:60]}")
    for d, counters in snap["rejected"]["peers"].items():
        for k, v in counters.items():
            lines.append(f"  {d} {k}: {v}")
    lines += ["", "EVENTS"] + [f"  {e['t_s']:8.2f}s {e['device']} {e['event']}" for e in snap["presence_events"][-5:]]
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    keys = keys_from_args(args)
    duration = args.duration if args.duration is not None else (3.0 if args.json else None)
    with Shutdown() as shutdown, open_session(ZenohOptions.from_args(args)) as session:
        monitor = Monitor(session, keys, args.clocks).start()
        token = declare_presence(session, keys, "monitor")  # present = subscribed
        deadline = None if duration is None else time.monotonic() + duration
        try:
            while True:
                wait = args.interval if deadline is None else min(args.interval, max(deadline - time.monotonic(), 0))
                if shutdown.wait(wait):
                    break
                if not args.json:
                    sys.stdout.write("\x1b[2J\x1b[H" + render(monitor.snapshot(), keys.base) + "\n")
                    sys.stdout.flush()
                if deadline is not None and time.monotonic() >= deadline:
                    break
            snap = monitor.snapshot()
        finally:
            monitor.stop()
            token.undeclare()
    if args.json:
        print(json.dumps(snap), flush=True)
    return 0
