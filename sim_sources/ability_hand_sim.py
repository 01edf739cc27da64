"""A PSYONIC Ability Hand simulator on a pseudo-terminal: speaks the extended UART protocol of
:mod:`edge.ability_hand` (PPP-stuffed frames, checksums, address 0x50), no hardware needed.

``AbilityHandSim(link=PATH).start()`` opens a pty (``os.openpty``), puts its slave side in raw mode and
(optionally) points the symlink ``link`` at it, so a driver opens ``link`` like ``/dev/ttyUSB0``. A thread answers
every valid frame addressed to the hand, as the hand does in its standard response mode:

- position targets (0x10 + r) set the joints' targets; the joints move toward them at ``speed`` deg/s (finite
  speed, advanced on every frame by the time elapsed); a grip command (0x1D) sets the targets to the grip's
  posture (:data:`GRIP_POSTURES`, an approximation of the ICD's descriptions) at a speed from the speed byte
  (ICD 2.2: byte 1 = 2 s finger period .. 254 = 0.29 s, 255 = 0.2 s; over a 100 degree path), 0 stops;
  velocity (0x20 + r) and current (0x30 + r) targets are answered but do not move the joints; read only
  (0xA0 + r) and miscellaneous headers are answered with the last reply variant;
- an **object**: ``obstacle`` degrees per joint (None: free) where a closing joint stops; pushing further raises
  that joint's current (``stall_current`` A at ``obstacle + 10`` degrees of push) and the touch sensors of its
  finger (to ``stall_touch`` counts), so a driver's current limit and grip-force cap can be exercised. The
  squeeze stays when the push stops (the worm-geared fingers hold their force without current) until the
  finger is commanded open again;
- the reply carries positions, currents or rotor velocities, the 30 touch sensors and the hot/cold byte
  (``hot_cold``) in the variant the command asked for.

Faults, switchable while running (``sim.mode = ...``): ``"normal"``; ``"garbage"`` (random bytes, some of them
flags and escapes, between replies); ``"corrupt"`` (every other reply with a wrong checksum); ``"silent"`` (reads
and answers nothing). ``unplug()`` closes the pty (the driver's port fails as on a USB unplug) and ``replug()``
opens a new one behind the same symlink. ``received`` lists ``(t_first_byte, header, payload)`` of every valid
frame (``time.monotonic()``, the system-wide clock, so another process's times compare).

Also a command: ``python -m sim_sources.ability_hand_sim --link PATH [--mode garbage] [--obstacle 40]``; it prints
``{"port": PATH}`` when ready and, on SIGTERM/SIGINT, one JSON line of counters and frame arrival times.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import select
import signal
import sys
import threading
import time
import tty
from pathlib import Path

from edge import ability_hand as ah

GRIP_POSTURES: dict[int, tuple[float, ...]] = {  # grip id -> joint angles, degrees (the open configuration = 0)
    0x00: (5.0, 5.0, 5.0, 5.0, 5.0, -5.0),  # open
    0x01: (90.0, 90.0, 90.0, 90.0, 60.0, -80.0),  # power
    0x02: (90.0, 90.0, 90.0, 90.0, 50.0, -5.0),  # key
    0x03: (60.0, 5.0, 5.0, 5.0, 50.0, -60.0),  # pinch
    0x04: (55.0, 55.0, 5.0, 5.0, 50.0, -70.0),  # tripod (open)
    0x09: (5.0, 90.0, 90.0, 90.0, 60.0, -80.0),  # point
}
GRIP_PATH_DEG = 100.0


def grip_speed(speed_byte: int) -> float:
    """Degrees per second of a grip speed byte: 0 stops; 1..254 -> period 2 .. 0.29 s; 255 -> 0.2 s."""
    if speed_byte <= 0:
        return 0.0
    period = 0.2 if speed_byte >= 255 else 2.0 + (speed_byte - 1) * (0.29 - 2.0) / 253
    return GRIP_PATH_DEG / period


class AbilityHandSim:
    def __init__(self, link: str | os.PathLike | None = None, address: int = ah.DEFAULT_ADDRESS,
                 speed: float = 400.0, obstacle: tuple[float | None, ...] | None = None, stall_current: float = 3.0,
                 stall_touch: int = 4000, hot_cold: int = 0, mode: str = "normal", seed: int = 0) -> None:
        self.link = Path(link) if link else None
        self.address, self.default_speed = address, speed
        self.obstacle = obstacle or (None,) * ah.N_JOINTS
        self.stall_current, self.stall_touch, self.hot_cold = stall_current, stall_touch, hot_cold
        self.mode = mode
        self._rng = random.Random(seed)
        self.position = [0.0] * ah.N_JOINTS
        self.squeeze = [0.0] * ah.N_JOINTS  # degrees of push the finger holds against the object
        self.target = list(self.position)
        self.speed = speed
        self.variant = 0
        self.received: list[tuple[float, int, bytes]] = []
        self.counters = {"frames": 0, "replies": 0, "bad_frames": 0, "other_address": 0, "garbage_sent": 0}
        self._last_t = time.monotonic()
        self._master = -1
        self.port = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    # ------------------------------------------------------------------------------------------ pty
    def _open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline: bytes pass as they are
        self.port = os.ttyname(slave)
        self._slave = slave  # kept open so the pty survives while the driver reopens it
        self._master = master
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".new")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(self.port)
            os.replace(tmp, self.link)

    def start(self) -> AbilityHandSim:
        self._open()
        self._thread = threading.Thread(target=self._run, name="ability-hand-sim", daemon=True)
        self._thread.start()
        return self

    @property
    def path(self) -> str:
        """What a driver opens: the symlink if one was asked for, else the pty's slave device."""
        return str(self.link) if self.link is not None else self.port

    def unplug(self) -> None:
        """Close the pty: the driver's reads fail (EIO) as when a USB adapter is pulled."""
        with self._lock:
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
            self._master = -1
            if self.link is not None:
                self.link.unlink(missing_ok=True)

    def replug(self) -> None:
        with self._lock:
            self._open()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.unplug()

    # ------------------------------------------------------------------------------------------ loop
    def _run(self) -> None:
        pending = b""
        while not self._stop.is_set():
            fd = self._master
            if fd < 0:
                time.sleep(0.01)
                pending = b""
                continue
            try:
                ready, _, _ = select.select([fd], [], [], 0.05)
                if not ready:
                    continue
                t_rx = time.monotonic()
                data = os.read(fd, 4096)
            except OSError:  # unplugged under us
                time.sleep(0.01)
                continue
            if self.mode == "silent":
                continue
            pending += data
            *bodies, pending = pending.split(b"\x7e")
            for body in bodies:
                if body:
                    self._frame(body, t_rx, fd)

    def _frame(self, body: bytes, t_rx: float, fd: int) -> None:
        try:
            payload = ah.unstuff(body)
        except ah.ReplyError:
            self.counters["bad_frames"] += 1
            return
        if len(payload) < 3 or sum(payload) & 0xFF:
            self.counters["bad_frames"] += 1
            return
        if payload[0] != self.address:
            self.counters["other_address"] += 1
            return
        self.counters["frames"] += 1
        header = payload[1]
        self.received.append((t_rx, header, payload))
        self._advance(t_rx)
        kind, variant = header & 0xF0, header & 0x0F
        if header == ah.GRIP_HEADER and len(payload) == 5:
            grip, speed_byte = payload[2], payload[3]
            if speed_byte == 0:
                self.target = list(self.position)
            elif grip in GRIP_POSTURES:
                self.target, self.speed = list(GRIP_POSTURES[grip]), grip_speed(speed_byte)
        elif kind in (0x10, 0x20, 0x30, 0x40, 0xA0) and variant in ah.REPLY_LENGTHS:
            self.variant = variant
            if kind == 0x10 and len(payload) == 15:
                words = [int.from_bytes(payload[2 + 2 * i:4 + 2 * i], "little", signed=True) for i in range(6)]
                self.target, self.speed = [w / ah.DEG_SCALE for w in words], self.default_speed
        self._reply(fd)

    def _advance(self, now: float) -> None:
        dt = min(now - self._last_t, 0.2)
        self._last_t = now
        step = self.speed * dt
        for i in range(ah.N_JOINTS):
            p = self.position[i] + max(-step, min(step, self.target[i] - self.position[i]))
            ob = self.obstacle[i]
            if ob is not None:
                closing = -1.0 if i == 5 else 1.0
                if (p - ob) * closing > 0:
                    p = ob
            self.position[i] = p

    def _push(self, i: int) -> float:
        """How far (degrees) joint i is being pushed into its obstacle (0 when free)."""
        ob = self.obstacle[i]
        if ob is None:
            return 0.0
        closing = -1.0 if i == 5 else 1.0
        return max(0.0, (self.target[i] - ob) * closing) if abs(self.position[i] - ob) < 1e-6 else 0.0

    def _reply(self, fd: int) -> None:
        pushes = [self._push(i) for i in range(ah.N_JOINTS)]
        for i, p in enumerate(pushes):
            ob = self.obstacle[i]
            opening = ob is not None and (self.target[i] - ob) * (-1.0 if i == 5 else 1.0) < -0.5  # (int16 steps)
            self.squeeze[i] = 0.0 if opening else max(self.squeeze[i], p)
        current = [min(1.0, p / 10.0) * self.stall_current + 0.05 for p in pushes]
        velocity = [0.0] * ah.N_JOINTS
        touch = []
        for finger in range(5):
            level = int(min(1.0, self.squeeze[finger] / 10.0) * self.stall_touch)
            touch += [level if s < 3 else level // 2 for s in range(6)]
        payload = bytearray(ah.encode_reply(self.variant, self.position, current, velocity, touch, self.hot_cold))
        out = b""
        if self.mode == "corrupt" and self.counters["replies"] % 2:
            payload[-1] ^= 0x5A
        if self.mode == "garbage":
            junk = bytes(self._rng.choice([0x7E, 0x7D, 0x00, self._rng.randint(0, 255)])
                         for _ in range(self._rng.randint(1, 40)))
            self.counters["garbage_sent"] += len(junk)
            out += junk
        out += ah.stuff(bytes(payload))
        self.counters["replies"] += 1
        try:
            os.write(fd, out)
        except OSError:
            pass


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--link", required=True, help="symlink to create, pointing at the pty (the driver's port)")
    p.add_argument("--mode", default="normal", choices=("normal", "garbage", "corrupt", "silent"))
    p.add_argument("--speed", type=float, default=400.0, help="joint speed toward position targets, deg/s")
    p.add_argument("--obstacle", type=float, default=None, help="fingers meet an object at this angle, degrees")
    args = p.parse_args(argv)
    obstacle = (args.obstacle,) * 5 + (None,) if args.obstacle is not None else None
    sim = AbilityHandSim(args.link, speed=args.speed, obstacle=obstacle, mode=args.mode).start()
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    print(json.dumps({"port": sim.path}), flush=True)
    done.wait()
    sim.stop()
    print(json.dumps({**sim.counters, "arrivals": [(t, h) for t, h, _ in sim.received]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
