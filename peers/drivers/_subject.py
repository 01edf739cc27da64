"""Shared shell of the closed-loop synthetic subject drivers (``--driver subject`` of the armband and glasses).

The driver opens its own Zenoh session (``connect=ENDPOINT``, repeatable as a comma list; ``mode``), subscribes
to the protocol cues (``P/U/protocol/cue``; ``prefix``/``user`` options), maps each cue's time from the protocol
peer's clock to this machine's with :class:`peers.runtime.clock.ClockClient` probes of ``P/U/protocol/clock`` (the
receive time until the first probe burst), and hands the cue to a
:class:`sim_sources.closed_loop.ClosedLoopSubject` on a worker thread (generation never runs in Zenoh's
callback). Both drivers derive every segment from the same cue and seed, so armband and glasses in different
processes play the same subject. The device clock is ``time.monotonic() + clock_offset``.
"""

from __future__ import annotations

import logging
import queue
import threading
import time

from edge import wire
from edge.keys import Keys
from peers.drivers import Option
from peers.runtime.stats import StreamStats
from sim_sources.closed_loop import ClosedLoopSubject

LOG = logging.getLogger(__name__)


def _floats(text: str) -> float:
    return float(text)


OPTIONS = {
    "connect": Option("", "Zenoh endpoint(s) to reach the protocol peer, comma separated (default: scouting)"),
    "mode": Option("peer", "Zenoh mode of the driver's own session (peer or client)"),
    "prefix": Option("gazegrasp", "key prefix of the cues"),
    "user": Option("default", "user of the cues"),
    "subject": Option("S001", "synthetic subject id (part of the seed)"),
    "seed": Option(0, "session seed: same seed, same subject", int),
    "emg_fs": Option(2000.0, "EMG rate, Hz", _floats),
    "channels": Option(12, "EMG channels (1-12)", int),
    "grasp_s": Option(4.5, "grasp length the subject expects before the first grasp cue, s", _floats),
    "clock_offset": Option(0.0, "device clock minus this machine's monotonic clock, s", _floats),
}


class CueFollower:
    """Zenoh session + cue subscription + protocol clock probes, feeding a ClosedLoopSubject."""

    def __init__(self, subject: ClosedLoopSubject, connect: str, mode: str, prefix: str, user: str,
                 clock_offset: float) -> None:
        # imported here, not at the top: keeps start-up fast
        import zenoh

        from peers.runtime.clock import ClockClient
        from peers.runtime.receiving import subscribe_decoded
        from peers.runtime.session import LOOPBACK_LISTEN, ZenohOptions, open_session

        self.subject, self.clock_offset = subject, clock_offset
        endpoints = [e.strip() for e in connect.split(",") if e.strip()]
        options = ZenohOptions(mode=mode, connect=tuple(endpoints), listen=(LOOPBACK_LISTEN,) if endpoints else (),
                               multicast_scouting=not endpoints)
        self.keys = Keys(prefix=prefix, user=user)
        self.session = open_session(options)
        self.jobs: queue.Queue = queue.Queue()
        self.stats = StreamStats()  # cues received and rejected (malformed), by reason
        self.errors = 0  # cues the subject failed to follow
        self.clock = ClockClient(self.session, self.keys.clock("protocol"), interval_s=2.0).start()
        self._thread = threading.Thread(target=self._run, name="cue-follower", daemon=True)
        self._thread.start()
        self.sub = subscribe_decoded(self.session, self.keys.cue, self.stats, lambda rx: self.jobs.put((rx.msg, rx.t)),
                                     stream="cue", decoder=wire.decode_cue)
        self._zenoh = zenoh

    def device_time(self) -> float:
        return time.monotonic() + self.clock_offset

    def _run(self) -> None:
        while True:
            job = self.jobs.get()
            if job is None:
                return
            cue, t_rx = job
            local = t_rx
            if self.clock.sync.ready:
                mapped = float(self.clock.to_local(cue.t))
                if abs(mapped - t_rx) < 1.0:  # a clock the protocol stepped since the last burst: trust receipt
                    local = mapped
            try:
                self.subject.on_cue(cue, local + self.clock_offset)
            except Exception as exc:  # a bad cue must not stop the subject
                self.errors += 1
                LOG.warning(f"subject driver: cue {cue.seq} failed: {exc!r}")

    def counters(self) -> dict[str, int]:
        return {**{f"subject.{k}": v for k, v in self.subject.counts.items()}, "subject.cue_errors": self.errors,
                "subject.cue_rejected": self.stats.totals()["rejected"]}

    def close(self) -> None:
        self.jobs.put(None)
        self._thread.join(timeout=5.0)
        self.clock.stop()
        try:
            self.sub.undeclare()
            self.session.close()
        except Exception:
            pass


def make_subject(options: dict, emg: bool) -> tuple[ClosedLoopSubject, CueFollower]:
    subject = ClosedLoopSubject(options["subject"], options["seed"], options["emg_fs"], options["channels"],
                                emg=emg, grasp_s=options["grasp_s"])
    follower = CueFollower(subject, options["connect"], options["mode"], options["prefix"], options["user"],
                           options["clock_offset"])
    subject.rest(follower.device_time(), ("start",))
    return subject, follower


class FollowerDriver:
    """What the armband and glasses ``subject`` drivers share: the follower's device clock, pacing a release
    to the time its samples are due, counters and closing. Subclasses set ``subject``/``follower`` with
    :func:`make_subject` and call ``super().__init__()``."""

    follower: CueFollower

    def __init__(self) -> None:
        self.last_release_wall: float | None = None
        self._closed = False

    def clock(self) -> float:
        return self.follower.device_time()

    @property
    def done(self) -> bool:
        return self._closed

    def _wait_until(self, due: float, timeout_s: float) -> bool:
        """Sleep until device time ``due`` if that is within ``timeout_s`` (True, release recorded), else
        sleep ``timeout_s`` and return False."""
        wait = due - self.clock()
        if wait > timeout_s:
            time.sleep(timeout_s)
            return False
        if wait > 0:
            time.sleep(wait)
        self.last_release_wall = due - self.follower.clock_offset
        return True

    def counters(self) -> dict[str, int]:
        return self.follower.counters()

    def close(self) -> None:
        self._closed = True
        self.follower.close()
