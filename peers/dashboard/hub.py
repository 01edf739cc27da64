"""The dashboard's Zenoh side: what it subscribes to, what it computes, and the update messages it builds.

Zenoh callbacks only decode, count (:class:`peers.monitor.Monitor`'s stream statistics) and keep the latest
value or append to a bounded queue; nothing in them waits. One *tick* thread (``update_hz``, default 10 Hz)
does the work: powerline filter -> :class:`edge.onsets.OnsetDetector` (the pipeline's own code, causal and
incremental) over the EMG chunks received since the last tick, min/max decimation of every channel to
``trace_hz`` points/s (:class:`edge.trace_decimation.MinMaxDecimator`), and one *update* message (JSON, the new
points since the previous tick plus the small current state). A *frame* thread pulls the latest scene frame
through the glasses' frame query at ``frame_hz`` at most, and the frame of each segmented fixation
(``P/U/fusion/segment``) with it, at most one every 0.5 s; frames are never subscribed to.

Every buffer is bounded: traces keep ``window_s`` seconds, the command timeline its last 400 changes, alerts,
safety events and onset marks their last 50-100; the EMG queue drops its oldest chunks (counted as
``emg_dropped``) when the tick thread falls behind. A browser that misses updates gets a *full* message (the
whole current window) instead of the backlog: see :mod:`peers.dashboard.server`.

Time axis: dashboard-local monotonic seconds since the dashboard started. EMG sample times (armband clock) are
mapped with ``local = device + offset``, offset the smallest ``receive - last sample time`` seen (the path's
minimum delay; re-taken when the armband's clock steps by more than 1 s), so the mapping never needs the
armband's clock service; commands, cues and fixations are placed at their receive time.
"""

from __future__ import annotations

import base64
import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from edge import wire
from edge.keys import Keys
from edge.onsets import OnsetDetector, OnsetParams
from edge.powerline import PowerlineFilter, PowerlineParams
from edge.taxonomy import GRASPS
from edge.trace_decimation import MinMaxDecimator
from peers.monitor import Monitor
from peers.runtime.receiving import Received

EXPECTED = ("armband", "glasses", "fusion", "actuator")  # what a working rig has; protocol/recorder optional
now = time.monotonic


@dataclass(frozen=True)
class HubParams:
    update_hz: float = 10.0  # update messages per second (browser refresh; 20 is smoother, costs twice the CPU)
    trace_hz: float = 100.0  # EMG min/max points per second per channel
    window_s: float = 10.0  # trace window kept and drawn, s
    frame_hz: float = 2.0  # scene frames pulled per second at most
    probe_clocks: bool = True  # the monitor's clock probes of the armband and glasses (offsets shown)

    def __post_init__(self) -> None:
        if not (0 < self.update_hz <= 60 and 1 <= self.trace_hz <= 1000 and 1 <= self.window_s <= 120
                and 0 <= self.frame_hz <= 25):
            raise ValueError(f"bad dashboard params: {self}")


class DashboardMonitor(Monitor):
    """The terminal monitor's bookkeeping (presence, health, stream stats, clocks) on the dashboard's own keys,
    handing every decoded message to ``on_message(device, stream, msg, t_rx)``."""

    MAX_DEVICES = 64  # distinct device names tracked (a flood of invented names must not grow memory)

    def __init__(self, session: zenoh.Session, keys: Keys, on_message: Callable, probe_clocks: bool) -> None:
        super().__init__(session, keys, probe_clocks)
        self.on_message = on_message
        self.on_presence: Callable[[str, bool], None] | None = None
        self.devices: set[str] = set()
        self.ignored = 0  # samples of devices beyond MAX_DEVICES

    def _known(self, sample: zenoh.Sample) -> bool:
        device = str(sample.key_expr)[len(self.keys.base) + 1:].split("/", 1)[0]
        if device in self.devices:
            return True
        with self.lock:
            if len(self.devices) < self.MAX_DEVICES:
                self.devices.add(device)
                return True
        self.ignored += 1
        return False

    def start(self) -> DashboardMonitor:
        k = self.keys
        self._subs.append(self.session.liveliness().declare_subscriber(k.alive_all, self._on_alive, history=True))
        for key in (k.emg, k.gaze, k.fixation, k.grasp, k.posture, k.cue, k.segment, k.health_all, k.hand):
            self._subs.append(self.session.declare_subscriber(key, self._on_sample))
        for client in self.clocks.values():
            client.start()
        return self

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if not self._known(sample):
            return
        super()._on_alive(sample)
        if self.on_presence is not None:
            try:
                device, _ = self.keys.parse(str(sample.key_expr))
            except ValueError:
                return
            self.on_presence(device, sample.kind == zenoh.SampleKind.PUT)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if self._known(sample):
            super()._on_sample(sample)

    def _on_message(self, rx: Received) -> None:
        """Inside the Monitor's Receiver: a failure here is counted as a handler error, never raised to Zenoh."""
        super()._on_message(rx)
        device, stream = rx.stream.split("/", 1)
        self.on_message(device, stream, rx.msg, rx.t)


def _grasp_name(g: int) -> str:
    return GRASPS[g] if 0 <= g < len(GRASPS) else ("-" if g < 0 else str(g))


def _r(x: float, nd: int = 3) -> float | None:
    return round(float(x), nd) if x is not None and math.isfinite(x) else None


def _hand_state(msg: wire.HandFeedback, t: float) -> dict:
    """The hand panel's state: joint angles and setpoints (degrees), currents (A), touch forces (N), flags."""
    return {"t": t, "seq": msg.seq, "hand": msg.hand, "joints": list(msg.joints), "grasp_name": msg.grasp_name,
            "position": [_r(v, 2) for v in msg.position], "target": [_r(v, 2) for v in msg.target],
            "current": [_r(v, 3) for v in msg.current], "touch": [_r(v, 2) for v in msg.touch],
            "limited": msg.limited, "hot_cold": msg.hot_cold}


class Hub:
    """All the dashboard's state; thread-safe. ``start()``, ``stop()``, ``delta(seq)``, ``full()``."""

    def __init__(self, session: zenoh.Session, keys: Keys, params: HubParams | None = None, truth: Any = None,
                 notify: Callable[[int], None] | None = None) -> None:
        self.session, self.keys, self.p, self.truth = session, keys, params or HubParams(), truth
        self.notify = notify  # called (from the tick thread) with each new update's seq
        self.t0 = now()
        self.lock = threading.Lock()
        self.monitor = DashboardMonitor(session, keys, self._on_message, self.p.probe_clocks)
        self.monitor.on_presence = self._on_presence
        n_trace = int(self.p.window_s * self.p.trace_hz) + 1
        n_ticks = int(self.p.window_s / OnsetParams().step_s) + 1
        self.emg_queue: deque = deque(maxlen=1024)  # ~10 s of 10 ms chunks
        self.emg_dropped = 0
        self.emg_pts: deque = deque(maxlen=n_trace)  # (t, lo (C,), hi (C,)) µV
        self.onset_pts: deque = deque(maxlen=n_ticks)  # (t, avg_rms µV, bollinger)
        self.onset_marks: deque = deque(maxlen=100)  # (t, onset id)
        self.timeline: deque = deque(maxlen=400)  # (t, grasp, name, truth)
        self.alerts: deque = deque(maxlen=50)
        self.safety: deque = deque(maxlen=50)
        self.cmd_ages: deque = deque(maxlen=2000)  # command decision -> received here, ms (same-host clocks)
        self._tl_cursor = 0  # timeline changes already sent in a delta
        self._counts = {"tl": 0}
        self.fs: float | None = None
        self.n_channels = 0
        self._proc: tuple[PowerlineFilter, OnsetDetector, MinMaxDecimator] | None = None
        self._next_t: float | None = None
        self._offset: float | None = None
        self.last_onset_id = 0
        self.grasp: dict | None = None
        self._last_tl: tuple | None = None
        self.posture: dict | None = None
        self.hand: dict | None = None  # a real hand's latest feedback (the hand panel)
        self.cue: dict | None = None
        self.gaze: dict | None = None
        self.fixation: dict | None = None
        self.fixations: deque = deque(maxlen=20)  # recent fixation events by id, for the segment view
        self.scene: dict | None = None  # latest pulled frame
        self.fixation_view: dict | None = None
        self._pending_segment: wire.SegmentResult | None = None
        self._frame_versions = {"scene": 0, "fixation": 0}
        self._health_status: dict[str, tuple[str, str]] = {}
        self.seq = 0
        self.updates: deque = deque(maxlen=int(2 * self.p.update_hz))  # (seq, json): the last 2 s of deltas
        self._full_cache: tuple[int, str] | None = None
        self.frame_counters = {"frame_queries": 0, "frame_failures": 0, "segments": 0}
        self.tick_cpu_s = 0.0
        self.clients: Callable[[], dict] | None = None  # the web side's client counters (shown, and for tests)
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._tick_loop, name="dash-tick", daemon=True),
                         threading.Thread(target=self._frame_loop, name="dash-frames", daemon=True)]

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Hub:
        self.monitor.start()
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=3.0)
        self.monitor.stop()

    def rel(self, t_local: float) -> float:
        return round(t_local - self.t0, 4)

    # ------------------------------------------------------------------ Zenoh callbacks (cheap)
    def _alert(self, level: str, text: str) -> None:
        self.alerts.append({"t": self.rel(now()), "level": level, "text": text[:300]})

    def _on_presence(self, device: str, here: bool) -> None:
        with self.lock:
            self._alert("info" if here else "warn", f"{device} {'joined' if here else 'left'}")

    def _on_message(self, device: str, stream: str, msg: Any, t_rx: float) -> None:
        if stream == "emg":
            if len(self.emg_queue) == self.emg_queue.maxlen:
                self.emg_dropped += 1
            self.emg_queue.append((t_rx, msg))
            return
        with self.lock:
            if stream == "gaze":
                ok = np.flatnonzero(np.asarray(msg.valid))
                if len(ok):
                    x, y = (float(v) for v in msg.xy[ok[-1]])
                    self.gaze = {"x": _r(x, 4), "y": _r(y, 4), "t": self.rel(t_rx)}
            elif stream == "grasp":
                self._on_grasp(msg, t_rx)
            elif stream == "posture":
                self.posture = {"grasp": msg.grasp, "name": msg.name, "reason": msg.reason, "t": self.rel(t_rx),
                                "command_seq": msg.command_seq}
                if msg.reason != "command":
                    self.safety.append({"t": self.rel(t_rx), "text": f"posture {msg.name}: {msg.reason}"})
            elif stream == "hand":
                self.hand = _hand_state(msg, self.rel(t_rx))
            elif stream == "fixation":
                self.fixation = {"id": msg.id, "x": _r(msg.x, 4), "y": _r(msg.y, 4), "t": self.rel(t_rx),
                                 "duration": _r(msg.duration), "onset_id": msg.onset_id}
                self.fixations.append(self.fixation)
            elif stream == "segment":
                self._pending_segment = msg
                self.frame_counters["segments"] += 1
            elif stream == "cue":
                self.cue = {"seq": msg.seq, "phase": msg.phase, "grasp": msg.grasp, "grasp_name": msg.grasp_name,
                            "object": msg.object, "task": msg.task, "repetition": msg.repetition, "event": msg.event,
                            "duration": msg.duration, "run_id": msg.run_id, "t": self.rel(t_rx)}
            elif stream == "health":
                self._on_health(device, msg)

    def _on_grasp(self, msg: wire.GraspCommand, t_rx: float) -> None:
        truth = -1
        if self.truth is not None and "emg" in msg.source_t:
            truth = self.truth.at(msg.source_t["emg"])
        age = t_rx - msg.t  # meaningful when fusion runs on this host (one CLOCK_MONOTONIC): else not shown
        if msg.source_t and 0.0 <= age < 5.0:  # (a safe command answers no samples)
            self.cmd_ages.append(age * 1e3)
        scores = np.asarray(msg.scores, np.float64)
        self.grasp = {"seq": msg.seq, "grasp": msg.grasp, "name": msg.name, "cues": list(msg.cues),
                      "model_id": msg.model_id, "scores": [_r(s, 4) for s in scores],
                      "classes": [_grasp_name(i) for i in range(len(scores))], "truth": truth,
                      "truth_name": _grasp_name(truth) if truth >= 0 else None, "t": self.rel(t_rx)}
        key = (msg.grasp, truth)
        if key != self._last_tl:
            self._last_tl = key
            self.timeline.append((self.rel(t_rx), msg.grasp, msg.name, truth))
            self._counts["tl"] += 1

    def _on_health(self, device: str, h: wire.Health) -> None:
        text = h.message
        if device == "fusion":
            try:
                info = json.loads(h.message)
                text = f"mode {info.get('mode')}" + (f", {info['last_alert']}" if info.get("last_alert") else "")
            except (ValueError, AttributeError, TypeError):
                pass
        prev = self._health_status.get(device)
        if prev != (h.status, text):
            self._health_status[device] = (h.status, text)
            if h.status != "ok" or (prev is not None and prev[0] != "ok"):
                self._alert("warn" if h.status != "ok" else "info", f"{device} {h.status}: {text}")

    # ------------------------------------------------------------------ tick thread
    def _tick_loop(self) -> None:
        period = 1.0 / self.p.update_hz
        next_t = now()
        while not self._stop.is_set():
            next_t += period
            self._stop.wait(max(0.0, next_t - now()))
            if next_t < now() - 1.0:  # fell far behind (suspended): do not burst
                next_t = now()
            c0 = time.thread_time()
            try:
                self.tick()
            except Exception as exc:  # never kill the dashboard: reported as an alert
                with self.lock:
                    self._alert("error", f"dashboard tick: {type(exc).__name__}: {exc}")
            self.tick_cpu_s += time.thread_time() - c0

    def _process_emg(self) -> tuple[list, list, list]:
        """The EMG chunks received since the last tick, contiguous runs concatenated (one filter/onset/decimation
        call per run, not per 10 ms chunk)."""
        emg: list = []
        onset: list = []
        marks: list = []
        run: list = []
        while self.emg_queue:
            t_rx, msg = self.emg_queue.popleft()
            if not np.isfinite(msg.samples).all():
                continue  # never filter or plot a non-finite sample
            fs = float(msg.fs)
            if run and (fs != float(run[-1][1].fs) or msg.samples.shape[1] != run[-1][1].samples.shape[1]
                        or abs(msg.t0 - (run[-1][1].t0 + run[-1][1].n_samples / fs)) > 0.5 / fs):
                self._process_run(run, emg, onset, marks)
                run = []
            run.append((t_rx, msg))
        if run:
            self._process_run(run, emg, onset, marks)
        return emg, onset, marks

    def _process_run(self, run: list, emg: list, onset: list, marks: list) -> None:
        first, last = run[0][1], run[-1][1]
        fs, n_ch = float(first.fs), int(first.samples.shape[1])
        if self._proc is None or fs != self.fs or n_ch != self.n_channels:
            self.fs, self.n_channels = fs, n_ch
            self._proc = (PowerlineFilter(fs, n_ch, PowerlineParams()), OnsetDetector(fs, n_ch, OnsetParams()),
                          MinMaxDecimator(fs, n_ch, self.p.trace_hz))
            self._next_t = None
        for t_rx, msg in run:
            lag = t_rx - (msg.t0 + msg.n_samples / fs)
            if self._offset is None or lag < self._offset or lag - self._offset > 1.0:
                self._offset = lag
        power, onsets, deci = self._proc
        if self._next_t is not None and abs(first.t0 - self._next_t) > 0.1:  # a gap or a restart
            power.reset()
            onsets.reset()
        self._next_t = last.t0 + last.n_samples / fs
        x = np.concatenate([np.asarray(m.samples, np.float64) for _, m in run]) if len(run) > 1 else \
            np.asarray(first.samples, np.float64)
        y = power.process_checked(x)
        offs, track = onsets.push_checked(y)
        base = first.t0 + self._offset - self.t0
        for off, a, b, oid in zip(offs, track.avg_rms, track.bollinger, track.onset_id, strict=True):
            t = round(base + off / fs, 4)
            onset.append((t, _r(a * 1e6, 2), _r(b, 3)))
            if oid != self.last_onset_id:
                self.last_onset_id = int(oid)
                marks.append((t, int(oid)))
        times, lo, hi = deci.push(first.t0, y)
        shift = self._offset - self.t0
        for t, lo_i, hi_i in zip(times, np.round(lo * 1e6, 1).tolist(), np.round(hi * 1e6, 1).tolist(), strict=True):
            emg.append((round(t + shift, 4), lo_i, hi_i))

    def tick(self) -> None:
        emg, onset, marks = self._process_emg()
        with self.lock:
            self.emg_pts.extend(emg)
            self.onset_pts.extend(onset)
            self.onset_marks.extend(marks)
            tl_new = min(self._counts["tl"] - self._tl_cursor, len(self.timeline))
            self._tl_cursor = self._counts["tl"]
            timeline = list(self.timeline)[len(self.timeline) - tl_new:] if tl_new else []
            state = self._state()
            frames = self._frames_changed()
            self.seq += 1
            delta = {"type": "delta", "seq": self.seq, "state": state, "emg": _pack_emg(emg),
                     "onset": _pack_onset(onset), "marks": marks, "timeline": timeline, **frames}
            self.updates.append((self.seq, json.dumps(delta, separators=(",", ":"))))
            seq = self.seq
        if self.notify is not None:
            self.notify(seq)

    def _frames_changed(self) -> dict:
        out = {}
        for name, view in (("scene", self.scene), ("fixation", self.fixation_view)):
            if view is not None and view["version"] != self._frame_versions[name]:
                self._frame_versions[name] = view["version"]
                out[name] = view
        return out

    def _state(self) -> dict:
        """The small current state (under the lock)."""
        snap = self.monitor.snapshot()
        t = now()
        present = {d for d, p in snap["peers"].items() if p.get("present")}
        missing = [d for d in EXPECTED if d not in present]
        actuator_h = self.monitor.health.get("actuator")
        fusion_h = self.monitor.health.get("fusion")
        latency = {"age_ms_p50": None, "age_ms_p99": None}
        if self.cmd_ages:
            ages = np.asarray(self.cmd_ages)
            latency = {"age_ms_p50": _r(np.percentile(ages, 50), 2), "age_ms_p99": _r(np.percentile(ages, 99), 2)}
        if fusion_h is not None:
            latency["fusion_ms_p50"] = _r(fusion_h.rates.get("tick_to_command_ms.p50", math.nan), 3)
            latency["fusion_ms_p99"] = _r(fusion_h.rates.get("tick_to_command_ms.p99", math.nan), 3)
            latency["vision_ms"] = _r(fusion_h.rates.get("vision.latency_ms", math.nan), 1)
        mode = None
        if fusion_h is not None:
            try:
                mode = json.loads(fusion_h.message).get("mode")
            except (ValueError, AttributeError):
                mode = None
        peers = {}
        for d, p in snap["peers"].items():
            h = self.monitor.health.get(d)
            peers[d] = {"present": p.get("present"), "status": h.status if h else None,
                        "message": self._health_status.get(d, ("", ""))[1] if h else "",
                        "uptime_s": _r(h.uptime, 1) if h else None}
        streams = {k: {"msg_hz": _r(v["msg_hz"], 1), "received": v["received"], "gaps": v["gaps"],
                       "missing": v["missing"], "rejected": v["rejected"]} for k, v in snap["streams"].items()}
        clocks = {d: {"ready": c.get("ready"), "offset_ms": _r(c["offset_s"] * 1e3, 3) if c.get("ready") else None,
                      "drift_ppm": _r(c.get("drift_ppm", math.nan), 1) if c.get("ready") else None,
                      "rtt_ms": _r(c.get("rtt_s", math.nan) * 1e3, 2) if c.get("ready") else None}
                  for d, c in snap["clocks"].items()}
        rejected = {f"dashboard {k}": v for k, v in snap["rejected"]["monitor"].items()}
        for d, counters in snap["rejected"]["peers"].items():
            for k, v in counters.items():
                rejected[f"{d} {k}"] = {"rejected": v}
        safety_counters = ({k[len("actuator."):]: v for k, v in actuator_h.counters.items()
                            if k.startswith("actuator.") and v} if actuator_h else {})
        return {"now": self.rel(t), "base": self.keys.base, "peers": peers, "missing": missing, "mode": mode,
                "streams": streams, "clocks": clocks, "rejected": rejected, "alerts": list(self.alerts)[-12:],
                "grasp": self.grasp, "latency": latency, "posture": self.posture, "hand": self.hand,
                "safety": list(self.safety)[-10:],
                "safety_counters": safety_counters, "cue": self.cue, "gaze": self.gaze, "fixation": self.fixation,
                "clients": self.clients() if self.clients is not None else {},
                "dashboard": {"emg_dropped": self.emg_dropped, "ignored_devices": self.monitor.ignored,
                              "window_s": self.p.window_s, "channels": self.n_channels, "fs": self.fs,
                              **self.frame_counters}}

    def delta(self, seq: int) -> str | None:
        with self.lock:
            for s, text in self.updates:
                if s == seq:
                    return text
        return None

    def deltas_since(self, cursor: int, seq: int) -> list[str] | None:
        """The deltas cursor+1..seq in order if all are still kept (a browser a little behind), else None."""
        with self.lock:
            kept = {s: text for s, text in self.updates if cursor < s <= seq}
        return [kept[s] for s in range(cursor + 1, seq + 1)] if len(kept) == seq - cursor else None

    def full(self) -> str:
        """The whole current window as JSON (see :meth:`full_message`)."""
        return self.full_message()[1]

    def full_message(self) -> tuple[int, str]:
        """(seq, JSON) of the whole current window (for a browser that just connected or missed updates);
        built once per update however many browsers ask."""
        with self.lock:
            if self._full_cache is not None and self._full_cache[0] == self.seq:
                return self._full_cache
            msg = {"type": "full", "seq": self.seq, "state": self._state(), "emg": _pack_emg(list(self.emg_pts)),
                   "onset": _pack_onset(list(self.onset_pts)), "marks": list(self.onset_marks),
                   "timeline": list(self.timeline)}
            for name, view in (("scene", self.scene), ("fixation", self.fixation_view)):
                if view is not None:
                    msg[name] = view
            self._full_cache = (self.seq, json.dumps(msg, separators=(",", ":")))
            return self._full_cache

    # ------------------------------------------------------------------ frame thread
    def _query_frame(self, t: float, mode: str) -> wire.SceneFrame | None:
        self.frame_counters["frame_queries"] += 1
        try:
            replies = self.session.get(self.keys.frame_query,
                                       payload=wire.encode_frame_query(wire.FrameQuery(t, mode)), timeout=0.5)
            for reply in replies:
                if reply.ok is not None:
                    return wire.decode_frame(reply.ok.payload.to_bytes())
        except Exception:  # WireError, a closing session: a missed frame, counted
            pass
        self.frame_counters["frame_failures"] += 1
        return None

    def _frame_loop(self) -> None:
        next_scene = next_fix = now()
        while not self._stop.wait(0.05):
            t = now()
            with self.lock:
                glasses_here = bool(self.monitor.present.get("glasses", {}).get("present"))
                seg = None
                if t >= next_fix and self._pending_segment is not None:  # the newest segment, <= 2 per s
                    seg, self._pending_segment = self._pending_segment, None
            if seg is not None:
                next_fix = t + 0.5
                frame = self._query_frame(seg.frame_t, "nearest") if glasses_here else None
                self._set_fixation_view(seg, frame)
            if self.p.frame_hz > 0 and glasses_here and t >= next_scene:
                next_scene = t + 1.0 / self.p.frame_hz
                frame = self._query_frame(1e300, "before")  # the newest frame in the glasses' ring
                if frame is not None:
                    with self.lock:
                        version = (self.scene or {}).get("version", 0) + 1
                        self.scene = {"version": version, "seq": frame.seq, "w": frame.width, "h": frame.height,
                                      "jpeg": base64.b64encode(frame.jpeg).decode(), "t": self.rel(now())}

    def _set_fixation_view(self, seg: wire.SegmentResult, frame: wire.SceneFrame | None) -> None:
        with self.lock:
            fix = next((f for f in reversed(self.fixations) if f["id"] == seg.fixation_id), None)
            version = (self.fixation_view or {}).get("version", 0) + 1
            self.fixation_view = {
                "version": version, "fixation_id": seg.fixation_id, "w": seg.width, "h": seg.height,
                "contour": np.round(np.asarray(seg.contour, np.float64), 4).tolist(),
                "box": [_r(v, 4) for v in seg.box], "cost": _r(seg.cost, 3),
                "gaze": [fix["x"], fix["y"]] if fix else None,
                "jpeg": base64.b64encode(frame.jpeg).decode() if frame is not None else None,
                "t": self.rel(now())}


def _pack_emg(points: list) -> dict:
    return {"t": [p[0] for p in points], "lo": [p[1] for p in points], "hi": [p[2] for p in points]}


def _pack_onset(points: list) -> dict:
    return {"t": [p[0] for p in points], "avg": [p[1] for p in points], "boll": [p[2] for p in points]}
