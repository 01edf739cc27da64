"""``gazegrasp protocol``: the cue peer of calibration day (runs an acquisition protocol, publishes its cues).

    gazegrasp protocol -e tcp/ROUTER:7447 --user alice [--protocol FILE.json | --tasks 0 9 48 --repetitions 4
                       --grasp-s 4.5 --rest-s 3.5 --pause-s 3 --lead-in-s 2] [--wait-for recorder armband]

Default: the paper's protocol as MeganePro ran it (75 tasks x 4 repetitions, grasp 4.5 s, rest 3.5 s, 3 s
between task blocks; values and sources in :mod:`edge.protocol`). ``--protocol FILE`` loads a JSON object with
the fields of :class:`edge.protocol.ProtocolSpec` (``tasks``: indices into the paper's task list, see
``gazegrasp protocol --list-tasks``); command-line values override the file's.

Publishes every cue (:class:`edge.wire.ProtocolCue`, one per phase start and per keyboard event) on
``P/U/protocol/cue``; serves its clock on ``P/U/protocol/clock`` (the cue times are on it); presence
``P/U/protocol/alive``; health ``P/U/protocol/health`` at 1 Hz (counters: cues, pauses, skips, aborts; message:
the current phase and countdown).

The subject's view: on a terminal, a full-screen panel redrawn 10 times a second (task, object, phase in large
letters, countdown, repetition, progress); otherwise one line per cue on stdout. Keys on a terminal (no Enter
needed): ``p`` or space pause/resume, ``s`` skip, ``a`` or ``q`` abort; from a pipe, lines ``pause``, ``resume``,
``skip``, ``abort`` (or their first letter). Each is a cue, so it is recorded. Ctrl-C / SIGTERM aborts (an
``abort`` cue is published first). Exit 0 when the protocol ended or was aborted; 1 when ``--wait-for`` peers
did not appear within ``--wait-timeout``; 2 on a bad option or protocol file. ``--clock-offset S`` runs the
peer's clock S seconds ahead of this machine's monotonic clock (a protocol machine with another clock; tests).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
import sys
import threading
import time
from typing import Any

import zenoh

from edge import wire
from edge.protocol import ProtocolError, ProtocolRunner, ProtocolSpec, planned_duration
from edge.taxonomy import GRASPS, protocol_tasks
from peers.runtime.arguments import add_list_argument
from peers.runtime.clock import serve_clock
from peers.runtime.errors import UsageError
from peers.runtime.health import HealthReporter, declare_presence
from peers.runtime.session import ZenohOptions, add_key_arguments, add_zenoh_arguments, keys_from_args, open_session
from peers.runtime.signals import Shutdown
from peers.runtime.stats import StreamStats

LOG = logging.getLogger(__name__)

KEY_EVENTS = {"p": "toggle", " ": "toggle", "pause": "pause", "r": "resume", "resume": "resume", "s": "skip",
              "skip": "skip", "a": "abort", "q": "abort", "abort": "abort"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    add_key_arguments(parser)
    parser.add_argument("--protocol", metavar="FILE", default=None, help="protocol JSON (ProtocolSpec fields)")
    add_list_argument(parser, "--tasks", item=int, what="task indices", example="0,9,48", default=None,
                      help="task indices of the paper's protocol (default: all 75; see --list-tasks)")
    parser.add_argument("--repetitions", type=int, default=None, help="repetitions per task (default 4)")
    parser.add_argument("--grasp-s", type=float, default=None, help="grasp phase, seconds (default 4.5)")
    parser.add_argument("--rest-s", type=float, default=None, help="rest phase, seconds (default 3.5)")
    parser.add_argument("--pause-s", type=float, default=None, help="extra rest between tasks, s (default 3)")
    parser.add_argument("--lead-in-s", type=float, default=None, help="rest before the first task, s (default 2)")
    add_list_argument(parser, "--wait-for", what="peer names", example="recorder,armband,glasses", default=[],
                      optional_values=True, help="start once these peers are present")
    parser.add_argument("--wait-timeout", type=float, default=60.0, help="give up waiting after S seconds")
    parser.add_argument("--view", choices=["auto", "screen", "lines", "none"], default="auto",
                        help="subject's view: full-screen panel on a terminal (auto), one line per cue, or none")
    parser.add_argument("--clock-offset", type=float, default=0.0,
                        help="protocol clock = monotonic + S seconds (a machine whose clock differs; tests)")
    parser.add_argument("--list-tasks", action="store_true", help="print the paper's task list and exit")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on exit")


def spec_from_args(args: argparse.Namespace) -> ProtocolSpec:
    """The protocol: the file's (or the default), overridden by the options given. Errors -> UsageError."""
    try:
        base = ProtocolSpec.from_file(args.protocol) if args.protocol else ProtocolSpec()
        fields = base.to_json()
        overrides = {"tasks": None if args.tasks is None else tuple(args.tasks), "repetitions": args.repetitions,
                     "grasp_s": args.grasp_s, "rest_s": args.rest_s, "block_pause_s": args.pause_s,
                     "lead_in_s": args.lead_in_s}
        fields.update({k: v for k, v in overrides.items() if v is not None})
        if isinstance(fields["tasks"], list):
            fields["tasks"] = tuple(fields["tasks"])
        return ProtocolSpec(**fields)
    except ProtocolError as exc:
        raise UsageError(str(exc)) from None


# --------------------------------------------------------------------------------------------- keyboard
class Keyboard:
    """Keyboard events on a thread: single keys on a terminal (cbreak mode), lines from a pipe."""

    def __init__(self, stream=None) -> None:
        self.stream = stream or sys.stdin
        self.events: queue.Queue[str] = queue.Queue()
        self._old = None
        self.tty = bool(self.stream is not None and hasattr(self.stream, "isatty") and self.stream.isatty())
        self._thread = threading.Thread(target=self._run, name="keyboard", daemon=True)

    def start(self) -> Keyboard:
        if self.stream is None or self.stream.closed:
            return self
        if self.tty:
            # imported here, not at the top: termios and tty exist on Unix only (optional: a terminal)
            import termios
            import tty

            fd = self.stream.fileno()
            self._old = termios.tcgetattr(fd)
            tty.setcbreak(fd)
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            if self.tty:
                fd = self.stream.fileno()
                while True:
                    ch = os.read(fd, 1).decode(errors="ignore").lower()
                    if not ch:
                        return
                    if ch in KEY_EVENTS:
                        self.events.put(KEY_EVENTS[ch])
            else:
                for line in self.stream:
                    word = line.strip().lower()
                    if word in KEY_EVENTS:
                        self.events.put(KEY_EVENTS[word])
        except (OSError, ValueError):  # stdin closed
            return

    def close(self) -> None:
        if self._old is not None:
            # imported here, not at the top: termios and tty exist on Unix only (optional: a terminal)
            import termios

            termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._old)
            self._old = None


# --------------------------------------------------------------------------------------------- view
def _big(text: str) -> str:
    return " ".join(text.upper())


def render_screen(runner: ProtocolRunner, t: float, connected: dict[str, bool]) -> str:
    """The subject's panel (plain text with ANSI clear-screen), for the current state at time ``t``."""
    step = runner.current
    done, total = runner.progress
    lines = ["\x1b[H\x1b[2J", "gazegrasp calibration  -  follow the instruction", ""]
    if runner.finished:
        lines += ["   " + _big("session over"), "", "   Thank you."]
    elif step is None:
        lines += ["   " + _big("get ready")]
    else:
        phase = "paused" if runner.paused else step.phase
        if step.phase == "grasp":
            lines += ["   " + _big(phase), "", f"   {GRASPS[step.grasp].replace('_', ' ')}  -  "
                      f"{step.object.replace('_', ' ')}", f"   {step.description}"]
        else:
            nxt = f"next: {step.description} (repetition {step.repetition})" if step.task >= 0 else "next: end"
            lines += ["   " + _big(phase), "", "   relax, hand on the table", f"   {nxt}"]
        countdown = "--" if runner.paused else f"{runner.remaining(t):4.1f} s"
        lines += ["", f"   countdown {countdown}    repetition {step.repetition}    movement {done}/{total}"]
    peers = "  ".join(f"{d}:{'up' if ok else 'DOWN'}" for d, ok in connected.items())
    lines += ["", f"   [p/space] pause/resume  [s] skip  [a/q] abort      {peers}"]
    return "\n".join(lines) + "\n"


def cue_line(cue: wire.ProtocolCue) -> str:
    what = f"{cue.grasp_name} / {cue.object}" if cue.phase == "grasp" else \
        (f"next {cue.object} rep {cue.repetition}" if cue.task >= 0 else "")
    return f"[{cue.seq:4d}] {cue.event:<6} {cue.phase:<5} {cue.duration:5.1f} s  task {cue.task:3d}  {what}"


# --------------------------------------------------------------------------------------------- peer
class ProtocolPeer:
    def __init__(self, session: zenoh.Session, keys, spec: ProtocolSpec, view: str, clock=time.monotonic) -> None:
        self.session, self.keys, self.view, self.clock = session, keys, view, clock
        self.runner = ProtocolRunner(spec)
        self.stats = StreamStats()
        self.pub = session.declare_publisher(keys.cue, congestion_control=zenoh.CongestionControl.BLOCK,
                                             reliability=zenoh.Reliability.RELIABLE)
        self.counts = {"cues": 0, "pause": 0, "resume": 0, "skip": 0, "abort": 0}
        self.lock = threading.Lock()
        self.watch = {}

    def publish(self, cues: list[wire.ProtocolCue]) -> None:
        for cue in cues:
            payload = wire.encode_cue(cue)
            self.pub.put(payload)
            self.stats.sent("cue", len(payload))
            self.counts["cues"] += 1
            if cue.event in self.counts:
                self.counts[cue.event] += 1
            if self.view == "lines":
                print(cue_line(cue), flush=True)

    def key(self, event: str, t: float) -> None:
        r = self.runner
        if event == "toggle":
            event = "resume" if r.paused else "pause"
        self.publish(getattr(r, event)(t))

    def status(self) -> tuple[str, str]:
        step = self.runner.current
        if self.runner.finished:
            return "ok", "finished"
        if step is None:
            return "ok", "waiting to start"
        state = "paused" if self.runner.paused else step.phase
        return "ok", json.dumps({"phase": state, "task": step.task, "repetition": step.repetition,
                                 "remaining_s": round(self.runner.remaining(self.clock()), 2)})

    def present(self, devices: list[str]) -> dict[str, bool]:
        out = {}
        for dev in devices:
            try:
                out[dev] = any(r.ok is not None for r in self.session.liveliness().get(self.keys.alive(dev),
                                                                                      timeout=0.5))
            except Exception:
                out[dev] = False
        return out


def main(args: argparse.Namespace) -> int:
    offset = float(args.clock_offset)

    def now() -> float:  # the peer's clock: cue times and the clock queryable
        return time.monotonic() + offset

    if args.list_tasks:
        for i, task in enumerate(protocol_tasks()):
            print(f"{i:3d}  {GRASPS[task.grasp]:<24} {task.description}")
        return 0
    spec = spec_from_args(args)
    view = args.view
    if view == "auto":
        view = "screen" if sys.stdout.isatty() else "lines"
    keys = keys_from_args(args)
    keyboard = Keyboard(sys.stdin if sys.stdin is not None else None)
    with Shutdown() as shutdown, open_session(ZenohOptions.from_args(args)) as session:
        peer = ProtocolPeer(session, keys, spec, view, now)
        clock_q = serve_clock(session, keys.clock("protocol"), now, peer.stats)
        health = HealthReporter(session, keys, "protocol", peer.stats, status=peer.status,
                                extra_counters=lambda: {f"{k}": v for k, v in peer.counts.items()}).start()
        token = declare_presence(session, keys, "protocol")
        LOG.info(f"protocol: {len(spec.task_list)} tasks x {spec.repetitions} repetitions, "
                 f"{planned_duration(spec) / 60:.1f} min planned, cues on {keys.cue}")
        rc = 0
        try:
            deadline = now() + args.wait_timeout
            while args.wait_for and not shutdown.requested:
                up = peer.present(args.wait_for)
                if all(up.values()):
                    break
                if now() > deadline:
                    LOG.error(f"gazegrasp protocol: peers not present after {args.wait_timeout:.0f} s: "
                              f"{[d for d, ok in up.items() if not ok]}")
                    rc = 1
                    break
                shutdown.wait(0.2)
            if rc == 0 and not shutdown.requested:
                keyboard.start()
                peer.publish(peer.runner.start(now()))
                last_draw = last_presence = 0.0
                connected: dict[str, bool] = {}
                while not peer.runner.finished:
                    if shutdown.requested:
                        peer.publish(peer.runner.abort(now()))
                        break
                    t = now()
                    try:
                        while True:
                            peer.key(keyboard.events.get_nowait(), now())
                    except queue.Empty:
                        pass
                    peer.publish(peer.runner.poll(t))
                    if view == "screen" and t - last_draw >= 0.1:
                        if args.wait_for and t - last_presence >= 2.0:
                            connected, last_presence = peer.present(args.wait_for), t
                        sys.stdout.write(render_screen(peer.runner, t, connected))
                        sys.stdout.flush()
                        last_draw = t
                    shutdown.wait(0.01)
                if view == "screen":
                    sys.stdout.write(render_screen(peer.runner, now(), connected))
                time.sleep(0.3)  # let the last cue reach the subscribers before the session closes
        finally:
            keyboard.close()
            health.publish()
            health.stop()
            token.undeclare()
            clock_q.undeclare()
    summary: dict[str, Any] = {"run_id": peer.runner.run_id, **peer.counts,
                               "finished": peer.runner.finished, "aborted": peer.counts["abort"] > 0}
    print(json.dumps(summary) if args.json else f"protocol: {json.dumps(summary)}",
          file=sys.stdout if args.json else sys.stderr, flush=True)
    return rc
