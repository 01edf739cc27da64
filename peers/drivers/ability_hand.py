"""PSYONIC Ability Hand over its extended UART/RS485 API (``gazegrasp actuator --driver ability-hand``).

The I/O shell around :mod:`edge.ability_hand` (framing, messages) and :class:`edge.hand_control.HandController`
(rate limit, current limit, grip-force cap, link states). Two threads own the serial port (pyserial, the ``hand``
extra): a **writer** that sends one frame per period (``rate`` Hz, default 60: position targets while joint
targets are driven, read-only polls while a built-in grip runs or the hand does not answer; the hand leaves API
mode after 300 ms without a command, so the stream must not stop), and a **reader** that feeds every byte to the
:class:`edge.ability_hand.ReplyParser` and publishes each reply through ``on_feedback_payload`` (the actuator
sets it: the encoded ``hand_feedback`` message, put on ``P/U/actuator/hand``; built with
:class:`edge.wire.HandFeedbackEncoder`, no arrays per reply) and/or ``on_feedback`` (a
:class:`edge.wire.HandFeedback`, for in-process users). ``set_posture`` writes the new posture's first
frame at once, in the caller's thread (command received -> first byte on the line without waiting a period).

Start: the port is opened (a missing port or one that is not a serial device: RuntimeFailure, one line, exit 1),
then the hand must answer within ``connect_timeout`` s (else RuntimeFailure naming the port, address and baud
rate: exit 1); then the safe posture (the map's entry for the actuator's ``--safe-grasp``) is commanded. Exit
(``close``): the safe posture, held until reached or ``exit_hold`` s, then the port is closed.

While running: no valid reply for ``reply_timeout`` s -> degraded health, posture commands refused (counted)
until the hand answers again; a failing port (unplugged adapter) -> degraded, reopened with back-off
(0.25 s doubling to 4 s); malformed and checksum-failing frames and garbage bytes are counted
(``hand.checksum_errors``, ``hand.malformed``, ``hand.garbage_bytes``), never fatal. Health status and message
come from :meth:`health` (connected / lost / silent, faulted, hot joints, limited joints).
"""

from __future__ import annotations

import logging
import math
import os
import select
import threading
import time
from typing import Any

import numpy as np

from edge import ability_hand as ah
from edge import wire
from edge.grasp_map import GraspMap, JointTarget, default_grasp_map
from edge.hand_control import HandController, HandLimits, LinkParams
from peers.drivers import REQUIRED, Option, require
from peers.runtime.errors import RuntimeFailure, UsageError

KIND = "hand"
NAME = "ability-hand"
SUMMARY = "PSYONIC Ability Hand, extended UART/RS485 API with byte stuffing (pyserial)"
EXTRA = "hand"
LOG = logging.getLogger(__name__)
EXIT_TOLERANCE_DEG = 3.0
DEFAULT_RATE = 60.0  # Hz: feedback >= 50 Hz with margin; each cycle costs the peer CPU (benchmarks/bench_hand.py)


def _int_auto(text: str) -> int:
    return int(text, 0)  # 0x50 or 80


def _address(text: str) -> int:
    value = _int_auto(text)
    if not 1 <= value <= 255:
        raise ValueError("the hand address is a byte 1..255 (default 0x50)")
    return value


def _baud(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise ValueError("must be a positive baud rate, e.g. 460800")
    return value


def _positive(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise ValueError("must be a number > 0")
    return value


def _rate(text: str) -> float:
    value = float(text)
    if not 50 <= value <= 1000:
        raise ValueError("the control/feedback rate must be 50..1000 Hz")
    return value


def _variant(text: str) -> int:
    value = int(text)
    if value not in ah.REPLY_LENGTHS:
        raise ValueError("reply variant is 0, 1 or 2")
    return value


OPTIONS = {
    "port": Option(REQUIRED, "serial port of the hand's UART/RS485 adapter, e.g. /dev/ttyUSB0"),
    "baud": Option(ah.DEFAULT_BAUD, "baud rate (the hand's default)", _baud),
    "address": Option(ah.DEFAULT_ADDRESS, "hand address 1..255, decimal or 0x.. (the hand's default 0x50 = 80)",
                      _address),
    "rate": Option(DEFAULT_RATE, "command and feedback rate, Hz (50..1000)", _rate),
    "reply": Option(0, "reply variant: 0 position+current+touch, 1 position+rotor velocity+touch, "
                       "2 position+current+velocity (the caps need current / touch)", _variant),
    "current_limit": Option(HandLimits.current_limit, "per-joint motor current limit, A", _positive),
    "force_cap": Option(HandLimits.force_cap, "grip-force cap: a finger's largest touch force, N", _positive),
    "max_speed": Option(HandLimits.max_speed, "joint speed cap, deg/s (rate limit of posture changes)", _positive),
    "connect_timeout": Option(3.0, "seconds to wait for the hand's first answer at start", _positive),
    "reply_timeout": Option(LinkParams.reply_timeout, "seconds without an answer before health degrades and "
                                                      "commands are refused", _positive),
    "exit_hold": Option(1.0, "seconds to hold the safe posture at exit before closing the port", _positive),
}


_TOUCH_N = np.array(ah.touch_newtons_table(), np.float32)
_TOUCH_F = tuple(float(v) for v in _TOUCH_N)  # the same float32 values as Python floats (the encoder's input)


def _nan6() -> np.ndarray:
    return np.full(ah.N_JOINTS, np.nan, np.float32)


class AbilityHandDriver:
    """A hand driver (``set_posture``, ``close``) with ``health()``, ``connected``, ``counters()`` and the
    ``on_feedback`` hook."""

    name = NAME

    def __init__(self, port: str, baud: int = ah.DEFAULT_BAUD, address: int = ah.DEFAULT_ADDRESS,
                 rate: float = DEFAULT_RATE,
                 reply: int = 0, current_limit: float = HandLimits.current_limit,
                 force_cap: float = HandLimits.force_cap, max_speed: float = HandLimits.max_speed,
                 connect_timeout: float = 3.0, reply_timeout: float = LinkParams.reply_timeout,
                 exit_hold: float = 1.0, grasp_map: GraspMap | None = None,
                 safe_grasp: tuple[int, str] = (0, "rest")) -> None:
        self._serial_mod = require("serial", EXTRA, NAME)
        self.port, self.baud, self.address, self.period = port, baud, address, 1.0 / rate
        self.exit_hold = exit_hold
        self.map = grasp_map or default_grasp_map()
        self.safe = safe_grasp
        self.safe_target = self.map.resolve(safe_grasp[1])
        self.ctrl = HandController(HandLimits(current_limit, force_cap, max_speed),
                                   LinkParams(reply_timeout=reply_timeout), reply, address)
        self.parser = ah.ReplyParser()
        self.on_feedback: Any = None  # callable(wire.HandFeedback)
        self.on_feedback_payload: Any = None  # callable(bytes): the encoded message, set by the actuator
        self._encoder = wire.HandFeedbackEncoder(NAME, ah.JOINTS)
        self.lock = threading.Lock()
        self._answered = threading.Condition(self.lock)
        self._stop = threading.Event()
        self._seq = 0
        self._bad_seen = 0
        self._serial = self._open(first=True)
        self._threads = [threading.Thread(target=self._writer, name="ability-hand-writer", daemon=True),
                         threading.Thread(target=self._reader, name="ability-hand-reader", daemon=True)]
        for t in self._threads:
            t.start()
        self._wait_for_answer(connect_timeout)
        self.set_posture(*safe_grasp)

    # ------------------------------------------------------------------------------------------ port
    def _open(self, first: bool = False):
        try:
            ser = self._serial_mod.Serial(port=self.port, baudrate=self.baud, bytesize=8, parity="N", stopbits=1,
                                          timeout=0, write_timeout=0.05, exclusive=True)  # reads: select
        except (self._serial_mod.SerialException, OSError, ValueError) as exc:
            cause = exc.__context__ if isinstance(exc.__context__, OSError) else exc  # pyserial wraps the OSError
            reason = getattr(cause, "strerror", None) or str(cause)
            if first:
                raise RuntimeFailure(f"{NAME}: cannot open serial port {self.port}: {reason}") from None
            raise
        return ser

    def _fail(self, ser, exc: BaseException) -> None:
        """The port failed under the reader or the writer (called with the lock held)."""
        if self._serial is not ser:
            return
        LOG.warning(f"{NAME}: serial port {self.port} failed ({exc}); reopening with back-off")
        self.ctrl.on_io_error(time.monotonic())
        self._serial = None
        try:
            ser.close()
        except Exception:  # closing a dead port may fail too; it is gone either way
            pass

    def _write_locked(self, frames: bytes) -> None:
        ser = self._serial
        if ser is None or not frames:
            return
        try:
            try:  # one write(2) on the (non-blocking) port: a few dozen bytes fit the tty's buffer
                n = os.write(ser.fileno(), frames)
            except BlockingIOError:
                n = 0
            if n < len(frames):
                ser.write(frames[n:])  # the rest through pyserial, which waits for room (write_timeout)
        except (self._serial_mod.SerialException, OSError) as exc:
            self._fail(ser, exc)

    def _wait_for_answer(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        with self._answered:
            while self.ctrl.link != "up":
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._answered.wait(left)
            up = self.ctrl.link == "up"
        if not up:
            self._shutdown_threads()
            raise RuntimeFailure(f"{NAME}: no answer from the hand on {self.port} (address 0x{self.address:02X}, "
                                 f"{self.baud} baud) within {timeout:g} s; is it powered, in UART mode, with byte "
                                 f"stuffing on (toggles 46 and 47)?")

    # ------------------------------------------------------------------------------------------ threads
    def _writer(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            with self.lock:
                self.ctrl.tick(now)
                if self._serial is None:
                    if self.ctrl.should_reopen(now):
                        try:
                            self._serial = self._open()
                            self.ctrl.on_open(now)
                            LOG.info(f"{NAME}: serial port {self.port} reopened; waiting for the hand to answer")
                        except (self._serial_mod.SerialException, OSError, ValueError):
                            self.ctrl.on_io_error(now)
                else:
                    self._write_locked(self.ctrl.next_frames(now))
            next_t += self.period
            if next_t < now - 3 * self.period:
                next_t = now  # far behind (a stalled machine): start a new schedule rather than burst
            # a plain sleep (cheaper than an Event's wait); close() waits for it at most one period
            time.sleep(max(0.0, next_t - time.monotonic()))

    def _reader(self) -> None:
        while not self._stop.is_set():
            ser = self._serial
            if ser is None:
                self._stop.wait(0.01)
                continue
            try:  # one wake-up and one read(2) per burst of bytes: pyserial's read adds a select and timers
                fd = ser.fileno()
                ready, _, _ = select.select([fd], [], [], 0.05)
                if not ready:
                    continue
                try:
                    data = os.read(fd, 4096)  # the port is non-blocking (pyserial opens it so)
                except BlockingIOError:
                    continue
                if not data:  # readable but nothing to read: the device is gone (as pyserial reports it)
                    raise self._serial_mod.SerialException("device reports readiness to read but returned no data")
            except (self._serial_mod.SerialException, OSError, TypeError, AttributeError, ValueError) as exc:
                with self.lock:  # (TypeError/AttributeError/ValueError: a port closed under the read)
                    self._fail(ser, exc)
                continue
            replies = self.parser.feed(data)
            now = time.monotonic()
            messages = []
            with self._answered:
                c = self.parser.counters
                bad = c["checksum_errors"] + c["malformed"]
                self.ctrl.on_bad_frames(bad - self._bad_seen, now)
                self._bad_seen = bad
                for reply in replies:
                    self.ctrl.on_reply(reply, now)
                    self._seq += 1  # what the message needs of the controller, taken under the lock
                    active = self.ctrl.active
                    messages.append((self._seq, reply, self.ctrl.target_degrees(), self.ctrl.limited,
                                     (active[1], active[2]) if active is not None else self.safe))
                if replies:
                    self._answered.notify_all()
            sink, payload_sink = self.on_feedback, self.on_feedback_payload
            if sink is None and payload_sink is None:
                continue
            for seq, reply, target, limited, grasp in messages:  # built outside the lock: set_posture waits less
                try:
                    if payload_sink is not None:
                        payload_sink(self._feedback_payload(seq, now, reply, target, limited, grasp))
                    if sink is not None:
                        sink(self._feedback(seq, now, reply, target, limited, grasp))
                except Exception as exc:  # a publishing failure must not stop the reader
                    LOG.warning(f"{NAME}: feedback publish failed: {exc!r}")

    def _feedback_payload(self, seq: int, now: float, reply: ah.Reply, target: tuple[float, ...] | None,
                          limited: int, grasp: tuple[int, str]) -> bytes:
        """The encoded message :meth:`_feedback` describes (the same bytes ``encode_hand_feedback`` gives)."""
        touch = [_TOUCH_F[r] for r in reply.touch] if reply.touch is not None else None
        return self._encoder.encode(seq, now, reply.position, reply.current, reply.velocity, touch, target,
                                    reply.hot_cold, limited, *grasp)

    @staticmethod
    def _feedback(seq: int, now: float, reply: ah.Reply, target: tuple[float, ...] | None, limited: int,
                  grasp: tuple[int, str]) -> wire.HandFeedback:
        touch = _TOUCH_N[list(reply.touch)] if reply.touch is not None else np.zeros(0, np.float32)
        return wire.HandFeedback(
            seq, now, NAME, ah.JOINTS, np.array(reply.position, np.float32),
            np.array(reply.current, np.float32) if reply.current is not None else _nan6(),
            np.array(reply.velocity, np.float32) if reply.velocity is not None else _nan6(), touch,
            np.array(target, np.float32) if target is not None else _nan6(), reply.hot_cold, limited, *grasp)

    # ------------------------------------------------------------------------------------------ driver API
    def set_posture(self, grasp: int, name: str) -> None:
        """Command the posture the map gives for ``name``: first frame written now, or refused (counted) while
        the hand does not answer."""
        target = self.map.resolve(name)  # every name the actuator can send was checked at start
        with self.lock:
            now = time.monotonic()
            if self.ctrl.set_target(target, grasp, name, now):
                self._write_locked(self.ctrl.next_frames(now))
            else:
                LOG.warning(f"{NAME}: posture {name!r} refused: the hand is not answering ({self.ctrl.link})")

    @property
    def connected(self) -> bool:
        return self.ctrl.link == "up"

    def health(self) -> tuple[str, str]:
        with self.lock:
            return self.ctrl.status(time.monotonic())

    def counters(self) -> dict[str, int]:
        with self.lock:
            return {**self.ctrl.counters, **{k: v for k, v in self.parser.counters.items() if k != "replies"},
                    "connected": int(self.ctrl.link == "up"), "faulted": int(self.ctrl.faulted),
                    "hot": int(bool(self.ctrl.hot_cold & 0x3F)), "limited": self.ctrl.limited}

    def _reached_safe(self) -> bool:
        m = self.ctrl.measured
        if not isinstance(self.safe_target, JointTarget) or m is None:
            return False
        return all(abs(a - b) <= EXIT_TOLERANCE_DEG for a, b in zip(m.position, self.safe_target.degrees, strict=True))

    def close(self) -> None:
        """Safe posture, held until reached (or ``exit_hold`` s), then the port is closed."""
        if self._stop.is_set():
            return
        self.set_posture(*self.safe)
        deadline = time.monotonic() + self.exit_hold
        while time.monotonic() < deadline and self.connected and not self._reached_safe():
            time.sleep(0.02)
        self._shutdown_threads()

    def _shutdown_threads(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        with self.lock:
            ser, self._serial = self._serial, None
        if ser is not None:
            try:
                ser.close()
            except Exception:
                pass


def create(grasp_map: GraspMap | None = None, safe_grasp: tuple[int, str] = (0, "rest"),
           **options) -> AbilityHandDriver:
    if grasp_map is not None and grasp_map.hand.name != NAME:
        raise UsageError(f"grasp map {grasp_map.source} is written for the {grasp_map.hand.name}, not the {NAME}")
    return AbilityHandDriver(grasp_map=grasp_map, safe_grasp=safe_grasp, **options)
