"""The actuator's safety logic as a pure state machine (commands and clock ticks in, posture changes out).

Rules (all times seconds on the actuator's clock unless said otherwise):

- **Start**: the hand starts in the safe posture (``safe_grasp``, default 0 = rest/open).
- **Malformed**: a command whose grasp id is outside the taxonomy, whose name does not match the id, or
  whose time is not finite is rejected and counted (``malformed``). (Undecodable payloads are counted by
  the shell before they get here, in the same counter.)
- **Out of order**: commands are ordered by ``(t, seq)``: their own time ``t`` (the fusion clock, which
  keeps running across fusion restarts), then the sequence number for commands emitted at the same time
  (the fusion peer may emit several ticks in one poll). A command not after the newest accepted one is
  ignored (``out_of_order``): duplicates, replays, late arrivals. A restarted fusion peer starts again at
  seq 0 but at a later ``t``, so it is followed.
- **Stale / future**: if the shell can map the command time to the actuator clock (``t_local``, via clock
  sync), a command older than ``max_age_s`` on arrival is ignored (``stale``), and one dated more than
  ``max_future_s`` ahead of the actuator clock is ignored (``future``: it would otherwise lock out every
  real command as out of order). Without a mapping: while commands flow (the newest accepted one is younger
  than the dead-man timeout), a command whose time jumps ahead of the newest accepted one by more than the
  actuator time elapsed since plus ``max_future_s`` is ignored (``future``); and when the dead man trips the
  ordering is re-anchored, so the next command is accepted whatever its time (a fusion peer restarted on
  another clock is followed again; a forged command can at worst hold the lock for one dead-man period).
- **Dead man**: with no accepted command for ``deadman_s``, the hand goes to the safe posture immediately
  (no dwell: safety first) and a ``deadman`` change is emitted once (``deadman_trips``).
- **Dwell**: after a change the hand holds its posture at least ``min_dwell_s``; a different grasp commanded
  meanwhile becomes *pending* and is applied at the first tick/command after the dwell, if it is still the
  latest command and the command is still fresh. Going to the safe posture by dead man ignores the dwell.

``on_command(...) -> Change | None``; ``tick(now) -> Change | None``; ``next_due() -> float``: the earliest time
at which ``tick`` can do anything (the dead-man deadline while it has something to undo, the end of the dwell
while a change is pending; ``inf``: nothing until the next command), so a shell can sleep until then instead of
polling; ``counters`` (dict).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from edge.taxonomy import GRASPS


@dataclass(frozen=True)
class ActuatorParams:
    deadman_s: float = 0.5  # no fresh command for this long -> safe posture
    min_dwell_s: float = 0.3  # hold a posture at least this long before changing to another grasp
    max_age_s: float = 0.25  # a command older than this on arrival (when its age is known) is stale
    max_future_s: float = 0.25  # a command dated this far ahead of the actuator clock (or of the command flow)
    safe_grasp: int = 0  # rest / open hand

    def __post_init__(self) -> None:
        if not (self.deadman_s > 0 and self.min_dwell_s >= 0 and self.max_age_s > 0 and self.max_future_s > 0):
            raise ValueError("deadman_s, max_age_s and max_future_s must be > 0, min_dwell_s >= 0")
        if not 0 <= self.safe_grasp < len(GRASPS):
            raise ValueError(f"safe_grasp {self.safe_grasp} is not a grasp id")


@dataclass(frozen=True)
class Change:
    t: float  # actuator time of the change
    grasp: int
    name: str
    reason: str  # "command" | "deadman" | "start" | "shutdown"
    command_seq: int = -1


@dataclass
class ActuatorLogic:
    params: ActuatorParams = field(default_factory=ActuatorParams)
    grasps: tuple[str, ...] = GRASPS

    def __post_init__(self) -> None:
        self.grasp = self.params.safe_grasp
        self.changed_at = -math.inf
        self.last_accept_local = -math.inf  # actuator time of the newest accepted command
        self.last_cmd_t = -math.inf  # command time (fusion clock) of the newest accepted command
        self.last_cmd_seq = -1
        self.pending: tuple[int, int] | None = None  # (grasp, seq) waiting for the dwell
        self.counters = {"accepted": 0, "malformed": 0, "out_of_order": 0, "stale": 0, "future": 0,
                         "held_by_dwell": 0, "deadman_trips": 0, "changes": 0}

    def start(self, now: float) -> Change:
        """The initial (safe) posture, as a change to drive the hand into."""
        self.changed_at = now
        return Change(now, self.grasp, self.grasps[self.grasp], "start")

    def reject_malformed(self) -> None:
        self.counters["malformed"] += 1

    def on_command(self, now: float, t: float, grasp: int, name: str, seq: int = -1,
                   t_local: float | None = None) -> Change | None:
        """A decoded grasp command arrived at actuator time ``now``. ``t_local``: its time on our clock, if known."""
        if not (isinstance(grasp, int) and 0 <= grasp < len(self.grasps)) or name != self.grasps[grasp] \
                or not math.isfinite(t):
            self.counters["malformed"] += 1
            return None
        if t_local is not None and t_local - now > self.params.max_future_s:
            self.counters["future"] += 1
            return None
        since = now - self.last_accept_local
        if since <= self.params.deadman_s and t - self.last_cmd_t > since + self.params.max_future_s:
            self.counters["future"] += 1  # jumps ahead of the command flow
            return None
        if (t, seq) <= (self.last_cmd_t, self.last_cmd_seq):
            self.counters["out_of_order"] += 1
            return None
        if t_local is not None and now - t_local > self.params.max_age_s:
            self.counters["stale"] += 1
            return None
        self.counters["accepted"] += 1
        self.last_cmd_t, self.last_cmd_seq, self.last_accept_local = t, seq, now
        if grasp == self.grasp:
            self.pending = None
            return None
        self.pending = (grasp, seq)
        return self._apply_pending(now)

    def _apply_pending(self, now: float) -> Change | None:
        if self.pending is None:
            return None
        if now - self.changed_at < self.params.min_dwell_s:
            self.counters["held_by_dwell"] += 1
            return None
        grasp, seq = self.pending
        self.pending = None
        return self._change(now, grasp, "command", seq)

    def _change(self, now: float, grasp: int, reason: str, seq: int = -1) -> Change:
        self.grasp, self.changed_at = grasp, now
        self.counters["changes"] += 1
        return Change(now, grasp, self.grasps[grasp], reason, seq)

    def tick(self, now: float) -> Change | None:
        """Call periodically (e.g. every 10 ms): dead man and pending changes."""
        if now - self.last_accept_local > self.params.deadman_s:
            self.pending = None
            self.last_cmd_t, self.last_cmd_seq = -math.inf, -1  # re-anchor the ordering (see module doc)
            if self.grasp != self.params.safe_grasp:
                self.counters["deadman_trips"] += 1
                return self._change(now, self.params.safe_grasp, "deadman")
            return None
        if self.pending is not None and now - self.changed_at >= self.params.min_dwell_s:
            return self._apply_pending(now)
        return None

    def next_due(self) -> float:
        """The earliest time at which :meth:`tick` may change anything (``inf``: not before the next command).

        Before it, ``tick`` is a no-op; at or after it the shell must call ``tick`` (the dead-man rule is strict,
        ``now - last > deadman_s``, so a tick exactly at the dead-man deadline may still find nothing to do)."""
        due = math.inf
        if self.grasp != self.params.safe_grasp or self.pending is not None or self.last_cmd_t != -math.inf:
            due = self.last_accept_local + self.params.deadman_s  # trip, drop the pending change, re-anchor
        if self.pending is not None:
            due = min(due, self.changed_at + self.params.min_dwell_s)
        return due

    def shutdown(self, now: float) -> Change | None:
        """Go to the safe posture before the process exits."""
        self.pending = None
        if self.grasp == self.params.safe_grasp:
            return None
        return self._change(now, self.params.safe_grasp, "shutdown")
