"""Safety and link logic of a real hand driver as a pure state machine (times in seconds, angles in degrees).

The actuator's :class:`edge.actuator_logic.ActuatorLogic` decides *which* posture (dead man, dwell, ordering);
this decides *how* the hand gets there and what is sent on the serial line, frame by frame:

- **Targets** (:meth:`HandController.set_target`): a :class:`edge.grasp_map.JointTarget` is approached by a
  setpoint that moves at most ``min(target speed, limits.max_speed)`` deg/s (the rate limit on posture changes:
  no jump, however far the new posture is), starting from the measured joint positions; a
  :class:`edge.grasp_map.GripTarget` starts the hand's built-in grip once (speed byte capped at
  ``limits.max_grip_speed``; an exit-API frame goes first when the hand was under joint control) and the hand is
  then only polled (read-only frames, which do not take control of it).
- **Current limit and grip-force cap**: a reply with a joint's ``|current| >= limits.current_limit`` (A), or with
  a finger's largest touch force ``>= limits.force_cap`` (N, ICD calibration; the thumb's sensors guard the thumb
  flexor), latches that joint: its setpoint may no longer close past the position measured then (opening is
  always allowed). A latch holds until the next posture target (it must not release when the current falls,
  which it does as soon as the worm gear holds: that would squeeze, release, squeeze). During a built-in grip a
  trip switches to joint control holding the measured positions (the grip would otherwise keep closing).
- **Link** (``link``): ``connecting`` (port open, no reply yet), ``up`` (replies fresh), ``silent`` (no valid
  reply for ``link.reply_timeout``), ``lost`` (the port failed: reopen no earlier than ``retry_at``, back-off
  doubling from ``link.backoff_initial`` to ``link.backoff_max``). Only while ``up`` are targets sent: otherwise a
  posture target is refused (counted ``refused``; the latest is kept and driven to once the hand answers again,
  so the hand follows what the actuator logic holds *now* — the dead man's safe posture if commands stopped) and
  only read-only polls go out. ``faulted``: ``link.bad_frames_fault`` consecutive malformed or checksum-failing
  frames with no good one (wrong baud rate, stuffing off, a noisy line). ``hot``: the hand's hot/cold bitmask is
  non-zero (its own protection limits a joint).

``next_frames(now) -> bytes`` is what to write at a tick (or right after a target, for latency);
``on_reply(reply, now)``, ``on_bad_frames(n, now)``, ``on_io_error(now)``, ``on_open(now)``, ``tick(now)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from edge import ability_hand as ah
from edge.grasp_map import ABILITY_HAND, GripTarget, HandSpec, Target

FINGER_SENSORS = 6  # touch sensors per finger (index, middle, ring, pinky, thumb): joint f <- sensors 6f..6f+5


@dataclass(frozen=True)
class HandLimits:
    current_limit: float = 1.8  # A, per joint
    force_cap: float = 5.0  # N, the largest touch force of a finger
    max_speed: float = 300.0  # deg/s, joint setpoint speed cap
    max_grip_speed: int = 255  # grip speed byte cap

    def __post_init__(self) -> None:
        if not (self.current_limit > 0 and self.force_cap > 0 and self.max_speed > 0):
            raise ValueError("current_limit, force_cap and max_speed must be > 0")
        if not 1 <= self.max_grip_speed <= 255:
            raise ValueError("max_grip_speed must be 1..255")


@dataclass(frozen=True)
class LinkParams:
    reply_timeout: float = 0.5  # s without a good reply -> silent
    backoff_initial: float = 0.25  # s before the first reopen after a port failure
    backoff_max: float = 4.0
    bad_frames_fault: int = 10

    def __post_init__(self) -> None:
        if not (self.reply_timeout > 0 and 0 < self.backoff_initial <= self.backoff_max and self.bad_frames_fault > 0):
            raise ValueError("reply_timeout, backoff_initial > 0, backoff_max >= backoff_initial, bad_frames_fault > 0")


class HandController:
    """One hand's safety and link state. Not thread-safe: the driver calls it under its lock."""

    def __init__(self, limits: HandLimits | None = None, link: LinkParams | None = None, variant: int = 0,
                 address: int = ah.DEFAULT_ADDRESS, spec: HandSpec = ABILITY_HAND) -> None:
        self.limits, self.params, self.variant, self.address, self.spec = (limits or HandLimits(),
                                                                           link or LinkParams(), variant, address, spec)
        n = len(spec.joints)
        # closing direction per joint: +1 flexes with growing angle, -1 (the thumb rotator) with falling angle
        self.closing = tuple(-1.0 if hi <= 0 else 1.0 for _, hi in spec.joint_ranges)
        self.link = "connecting"
        self.faulted = False
        self.hot_cold = 0
        self.retry_at = -math.inf
        self._backoff = self.params.backoff_initial
        self.last_reply_t = -math.inf
        self._bad_run = 0
        self.desired: tuple[Target, int, str] | None = None  # latest posture target (kept while refused)
        self.active: tuple[Target, int, str] | None = None  # the one being driven
        self.mode = "none"  # "joints" | "grip" | "none"
        self.goal: tuple[float, ...] = (0.0,) * n
        self.speed = 0.0
        self.setpoint: tuple[float, ...] | None = None
        self._step_t = -math.inf
        self._grip_pending = False
        self._api_mode = False  # our last control frame took API control (position targets)
        self.held: list[float | None] = [None] * n  # latched joints: the angle they may not close past
        self.measured: ah.Reply | None = None
        # the smallest raw touch count whose force reaches the cap (4096: the cap is out of the sensors' reach)
        self._force_cap_raw = next((r for r in range(4096) if ah.touch_newtons(r) >= self.limits.force_cap), 4096)
        self._poll = ah.read_only_command(variant, address)  # the same bytes every time: built once
        self._sent: tuple[tuple[float, ...] | None, bytes] = (None, b"")  # last setpoint and its frame
        self.counters = {"replies": 0, "bad_frames": 0, "refused": 0, "limit_current": 0, "limit_force": 0,
                         "io_errors": 0, "reconnects": 0, "silences": 0, "grips_sent": 0}

    # -------------------------------------------------------------------------------------- targets
    @property
    def accepting(self) -> bool:
        return self.link == "up"

    def set_target(self, target: Target, grasp: int, name: str, now: float) -> bool:
        """A new posture: True if it is being driven now, False if refused (link not up; kept for later)."""
        self.desired = (target, grasp, name)
        if not self.accepting:
            self.counters["refused"] += 1
            return False
        self._activate(now)
        return True

    def _activate(self, now: float) -> None:
        assert self.desired is not None
        target, _, _ = self.desired
        self.active = self.desired
        self.held = [None] * len(self.held)
        if isinstance(target, GripTarget):
            self.mode, self._grip_pending = "grip", True
            self.setpoint = None
        else:
            self._joints(target.degrees, target.speed, now)

    def _joints(self, goal: tuple[float, ...], speed: float, now: float) -> None:
        if self.mode != "joints" or self.setpoint is None:
            self.setpoint = self.measured.position if self.measured is not None else tuple(goal)
        self.mode, self.goal, self.speed = "joints", tuple(goal), min(float(speed), self.limits.max_speed)
        self._step_t = now

    # -------------------------------------------------------------------------------------- frames out
    def next_frames(self, now: float) -> bytes:
        """The bytes to write now: a control frame while the link is up, else a read-only poll."""
        if not self.accepting or self.mode == "none":
            return self._poll
        if self.mode == "grip":
            if not self._grip_pending:
                return self._poll
            assert self.active is not None and isinstance(self.active[0], GripTarget)
            grip = self.active[0]
            out = ah.misc_command(ah.EXIT_API_HEADER, self.address) if self._api_mode else b""
            self._grip_pending, self._api_mode = False, False
            self.counters["grips_sent"] += 1
            return out + ah.grip_command(grip.grip, min(grip.speed, self.limits.max_grip_speed), self.address)
        self._step(now)
        self._api_mode = True
        assert self.setpoint is not None
        if self._sent[0] != self.setpoint:  # a held posture sends the same frame period after period
            self._sent = (self.setpoint, ah.position_command(self.setpoint, self.variant, self.address))
        return self._sent[1]

    def _step(self, now: float) -> None:
        assert self.setpoint is not None
        dt = min(max(now - self._step_t, 0.0), 0.1)  # a stalled loop must not make the next step a jump
        self._step_t = now
        reach = self.speed * dt
        out = []
        for i, (s, g) in enumerate(zip(self.setpoint, self.goal, strict=True)):
            s = s + max(-reach, min(reach, g - s))
            held = self.held[i]
            if held is not None and (s - held) * self.closing[i] > 0:
                s = held  # latched: never close past where the limit tripped
            lo, hi = self.spec.joint_ranges[i]
            out.append(max(lo, min(hi, s)))
        self.setpoint = tuple(out)

    # -------------------------------------------------------------------------------------- replies in
    def on_reply(self, reply: ah.Reply, now: float) -> None:
        self.counters["replies"] += 1
        self.measured, self.last_reply_t, self._bad_run, self.faulted = reply, now, 0, False
        self.hot_cold = reply.hot_cold
        if self.link != "up":
            self.link = "up"
            self._backoff = self.params.backoff_initial
            if self.desired is not None:
                self._activate(now)  # the hand answers again: drive to what the actuator holds now
        self._check_limits(reply, now)

    def finger_forces(self, reply: ah.Reply) -> list[float]:
        """Largest touch force (N) per finger joint (index .. pinky, thumb flexor); [] without touch data."""
        if reply.touch is None:
            return []
        return [max(ah.touch_newtons(t) for t in reply.touch[f * FINGER_SENSORS:(f + 1) * FINGER_SENSORS])
                for f in range(len(reply.touch) // FINGER_SENSORS)]

    def _check_limits(self, reply: ah.Reply, now: float) -> None:
        tripped: list[tuple[int, str]] = []
        if reply.current is not None:
            tripped += [(i, "current") for i, c in enumerate(reply.current) if abs(c) >= self.limits.current_limit]
        if reply.touch is not None:  # compared as raw counts (touch_newtons is increasing): no conversion per reply
            touch, cap = reply.touch, self._force_cap_raw
            tripped += [(f, "force") for f in range(len(touch) // FINGER_SENSORS)
                        if max(touch[f * FINGER_SENSORS:(f + 1) * FINGER_SENSORS]) >= cap]
        new = [(i, why) for i, why in tripped if self.held[i] is None]
        if not new or self.mode == "none":
            return
        if self.mode == "grip":  # stop the built-in grip where it is: joint control holding the measured posture
            self._joints(reply.position, self.limits.max_speed, now)
            self.setpoint = reply.position
        setpoint = list(self.setpoint) if self.setpoint is not None else None
        for i, why in new:
            self.held[i] = reply.position[i]
            self.counters[f"limit_{why}"] += 1
            if setpoint is not None and (setpoint[i] - reply.position[i]) * self.closing[i] > 0:
                setpoint[i] = reply.position[i]  # back to where it tripped now, not at the next step
        if setpoint is not None:
            self.setpoint = tuple(setpoint)

    @property
    def limited(self) -> int:
        """Bitmask of latched joints (bit i = joint i)."""
        return sum(1 << i for i, h in enumerate(self.held) if h is not None)

    def on_bad_frames(self, n: int, now: float) -> None:
        if n <= 0:
            return
        self.counters["bad_frames"] += n
        self._bad_run += n
        if self._bad_run >= self.params.bad_frames_fault:
            self.faulted = True

    # -------------------------------------------------------------------------------------- link
    def tick(self, now: float) -> None:
        if self.link == "up" and now - self.last_reply_t > self.params.reply_timeout:
            self.link = "silent"
            self.counters["silences"] += 1

    def on_io_error(self, now: float) -> None:
        """The port failed (unplugged, I/O error, could not be reopened): retry after the back-off."""
        self.counters["io_errors"] += 1
        self.link = "lost"
        self.retry_at = now + self._backoff
        self._backoff = min(self._backoff * 2, self.params.backoff_max)
        self._api_mode = False

    def should_reopen(self, now: float) -> bool:
        return self.link == "lost" and now >= self.retry_at

    def on_open(self, now: float) -> None:
        """The port is open again: wait for the hand to answer before sending any target."""
        if self.link == "lost":
            self.counters["reconnects"] += 1
        self.link = "connecting"
        if self.active is not None and isinstance(self.active[0], GripTarget):
            self._grip_pending = True

    # -------------------------------------------------------------------------------------- reporting
    def target_degrees(self) -> tuple[float, ...] | None:
        """The joint setpoint being sent, or None (a built-in grip runs, or nothing commanded yet)."""
        return self.setpoint if self.mode == "joints" else None

    def status(self, now: float) -> tuple[str, str]:
        """(health status, message) for the actuator's health: "ok" or "degraded" with the reason."""
        problems = []
        if self.link != "up":
            since = now - self.last_reply_t
            detail = {"connecting": "waiting for the hand's first answer", "lost": "serial port lost, reopening",
                      "silent": f"no answer for {since:.1f} s"}[self.link]
            problems.append(f"{detail} (commands refused)")
        if self.faulted:
            problems.append(f"{self._bad_run} bad frames in a row")
        hot = self.hot_cold & ((1 << len(self.spec.joints)) - 1)
        if hot:
            problems.append("hot: " + ", ".join(j for i, j in enumerate(self.spec.joints) if hot >> i & 1))
        if problems:
            return "degraded", "; ".join(problems)
        held = [j for i, j in enumerate(self.spec.joints) if self.held[i] is not None]
        return "ok", ("limited: " + ", ".join(held)) if held else "connected"
