"""``gazegrasp actuator``: the prosthesis actuator peer — follows grasp commands, fails safe.

Subscribes to ``P/U/fusion/grasp`` (:class:`edge.wire.GraspCommand`), runs the safety state machine
:class:`edge.actuator_logic.ActuatorLogic` (dead man -> rest/open, stale and out-of-order commands ignored,
minimum dwell, malformed commands rejected and counted), drives a hand through a
``HandDriver`` and publishes every posture change as :class:`edge.wire.PostureEvent` on
``P/U/actuator/posture``. The logic's clock rules (dead man, end of a dwell) are served by a loop that sleeps
until the logic's next due time (:meth:`edge.actuator_logic.ActuatorLogic.next_due`, woken early when a command
brings it forward, never sleeping more than :data:`MAX_SLEEP_S`) rather than polling: a command stream costs
no wake-ups of its own. Health (with all the logic's counters) at 1 Hz, presence token, clean shutdown
(the hand is put in the safe posture before exit).

Hand driver interface (for serial/CAN hands; load with ``--driver MODULE:FACTORY``, called as
``FACTORY(**options)`` with the repeatable ``--driver-opt KEY=VALUE`` strings, as the device drivers are):
``set_posture(grasp: int, name: str) -> None`` (command the hand; must return quickly: queue the motion,
do not wait for it to finish) and ``close() -> None``. The default ``SimulatedHand`` logs each change
(one JSON line per change on stderr, and appended to ``--log FILE`` if given). Built-in drivers by name
(``--driver list``): ``simulated`` and ``ability-hand`` (PSYONIC Ability Hand, :mod:`peers.drivers.ability_hand`,
docs/hands.md). A driver may also have ``health() -> (status, message)`` and ``counters()`` (merged into the
actuator's health as ``hand.*``) and an ``on_feedback_payload`` attribute (set to a callable taking the encoded
``hand_feedback`` message, published on ``P/U/actuator/hand``: the cheap path, see
:class:`edge.wire.HandFeedbackEncoder`) or an ``on_feedback`` one (set to a callable taking a
:class:`edge.wire.HandFeedback`, encoded here and published there).

Grasp map (``--grasp-map FILE``, default the package's map for the driver's hand; :mod:`edge.grasp_map`): for
a driver that uses one, every grasp of the taxonomy and of ``--model FILE``'s classes must have an entry, or the
peer refuses to start (exit 2, naming the grasps).

Command age: with ``--fusion-clock`` (default on) the peer probes the fusion peer's clock queryable
(``P/U/fusion/clock``, if the fusion peer serves one) and, once synchronized, rejects commands older than
``--max-age`` on arrival; otherwise ordering by command time is the protection against old commands.
Origin: ``--verify-cert FUSION_CERT --ca CA_PEM`` accepts only commands signed by the fusion device
(:class:`peers.runtime.security.CommandVerifier`; optional ``--expected-model``).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
import time

from edge import wire
from edge.actuator_logic import ActuatorLogic, ActuatorParams, Change
from edge.taxonomy import GRASPS
from peers.runtime.clock import ClockClient
from peers.runtime.health import HealthReporter, declare_presence
from peers.runtime.receiving import Received, subscribe_decoded
from peers.runtime.session import ZenohOptions, add_key_arguments, add_zenoh_arguments, keys_from_args, open_session
from peers.runtime.signals import Shutdown
from peers.runtime.stats import StreamStats

LOG = logging.getLogger(__name__)
MAX_SLEEP_S = 0.1  # backstop: the loop re-checks the logic at least this often, whatever next_due says
TICK_SLACK_S = 0.001  # past the due time: the dead-man rule is strict (a tick exactly on time finds nothing)


class SimulatedHand:
    """Default hand: logs posture changes (JSON lines) to stderr and optionally a file."""

    def __init__(self, log_path: str | None = None) -> None:
        self.history: list[tuple[float, int, str]] = []
        self._log = open(log_path, "a") if log_path else None

    def set_posture(self, grasp: int, name: str) -> None:
        t = time.monotonic()
        self.history.append((t, grasp, name))
        line = json.dumps({"t": t, "grasp": grasp, "name": name})
        LOG.info(f"hand: {line}")
        if self._log:
            self._log.write(line + "\n")
            self._log.flush()

    def close(self) -> None:
        if self._log:
            self._log.close()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    add_key_arguments(parser)
    d = ActuatorParams()
    parser.add_argument("--deadman", type=float, default=d.deadman_s, help=f"dead-man timeout, s ({d.deadman_s})")
    parser.add_argument("--dwell", type=float, default=d.min_dwell_s, help=f"minimum dwell, s ({d.min_dwell_s})")
    parser.add_argument("--max-age", type=float, default=d.max_age_s, help=f"max command age, s ({d.max_age_s})")
    parser.add_argument("--max-future", type=float, default=d.max_future_s,
                        help=f"max command time ahead of the clock map / command flow, s ({d.max_future_s})")
    parser.add_argument("--safe-grasp", type=int, default=d.safe_grasp, help="safe posture grasp id (0 rest)")
    parser.add_argument("--driver", metavar="NAME|MODULE:FACTORY",
                        help="hand driver: a built-in name ('--driver list' shows them and their options) or a "
                             "factory (default: simulated hand)")
    parser.add_argument("--grasp-map", metavar="FILE", help="grasp map TOML (default: the one shipped for the hand)")
    parser.add_argument("--model", metavar="FILE", help="check the grasp map against this model's class names")
    parser.add_argument("--driver-opt", action="append", default=[], metavar="KEY=VALUE",
                        help="hand driver option, passed to FACTORY as a keyword (repeatable)")
    parser.add_argument("--log", metavar="FILE", help="simulated hand: append posture changes as JSON lines")
    parser.add_argument("--no-fusion-clock", dest="fusion_clock", action="store_false",
                        help="do not probe the fusion clock (no command age check)")
    parser.add_argument("--verify-cert", metavar="PEM", help="accept only commands signed by this fusion cert")
    parser.add_argument("--ca", metavar="PEM", help="the user's CA (with --verify-cert)")
    parser.add_argument("--expected-model", default=None, help="with --verify-cert: accept only this model id")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on exit")


def load_checked_map(driver: str | None, map_path: str | None, model_path: str | None, safe_grasp: int):
    """The grasp map a built-in driver of ``driver``'s name uses (None if it uses none and no file is given),
    checked to cover the taxonomy and the model's class names (UsageError naming the missing ones)."""
    # imported here, not at the top: keeps start-up fast
    from edge.grasp_map import HANDS, GraspMapError, default_grasp_map, load_grasp_map
    from peers.runtime.errors import UsageError

    hand = driver if driver in HANDS else None
    if map_path is None and hand is None:
        return None
    try:
        gmap = load_grasp_map(map_path, hand) if map_path else default_grasp_map(hand)
        gmap.require(GRASPS, "the grasp taxonomy")
        if model_path:
            # imported here, not at the top: keeps start-up fast
            from peers.runtime.model_files import load_model

            model = load_model(model_path)
            gmap.require(model.class_names, f"the model {model_path}")
    except GraspMapError as exc:
        raise UsageError(str(exc)) from None
    return gmap


def make_driver(spec: str | None, options: dict[str, str], log_path: str | None = None, grasp_map=None,
                safe_grasp: int = 0):
    """The hand: a built-in driver NAME, ``MODULE:FACTORY`` called as ``FACTORY(**options)``, or the simulated
    hand (None)."""
    if spec:
        # imported here, not at the top: keeps start-up fast
        from peers import drivers

        context = None if ":" in spec else {"grasp_map": grasp_map, "safe_grasp": (safe_grasp, GRASPS[safe_grasp])}
        return drivers.create_driver("hand", spec, options, context=context)
    return SimulatedHand(log_path)


class Actuator:
    """The shell: decode -> logic (under a lock) -> driver + posture event."""

    def __init__(self, session, keys, logic: ActuatorLogic, driver, stats: StreamStats, verifier=None,
                 clock: ClockClient | None = None) -> None:
        self.session, self.keys, self.logic, self.driver, self.stats = session, keys, logic, driver, stats
        self.verifier, self.clock = verifier, clock
        self.lock = threading.Lock()
        self.posture_pub = session.declare_publisher(keys.posture)
        self.sub = None
        self.wake = threading.Event()  # set when a command brings the logic's next due time forward
        self._sleep_until = math.inf  # what wait_due sleeps until (under the lock)

    def start(self) -> Actuator:
        with self.lock:
            self._apply(self.logic.start(time.monotonic()))
        self.sub = subscribe_decoded(self.session, self.keys.grasp, self.stats, self._on_command, stream="grasp",
                                     decoder=wire.decode_grasp, verify=self._verify if self.verifier else None,
                                     on_reject=self._on_reject)
        return self

    def _apply(self, change: Change | None) -> None:
        if change is None:
            return
        try:
            self.driver.set_posture(change.grasp, change.name)
        except Exception as exc:  # a driver fault must not kill the peer; it is reported in health
            self.stats.count("driver_errors")
            LOG.error(f"hand driver error: {exc!r}")
        self.stats.count(f"posture.{change.reason}")
        try:
            self.posture_pub.put(wire.encode_posture(wire.PostureEvent(change.t, change.grasp, change.name,
                                                                       change.reason, change.command_seq)))
        except Exception as exc:
            LOG.warning(f"posture publish failed: {exc!r}")

    def _verify(self, rx: Received) -> str | None:
        """The command's origin (signature of the fusion device, model id): a reason to refuse it, or None."""
        return self.verifier.check(rx.payload, rx.attachment, rx.msg.model_id)

    def _on_reject(self, _stream: str, _reason: str) -> None:
        with self.lock:  # malformed or of unknown origin: the logic counts it (and never acts on it)
            self.logic.reject_malformed()

    def _on_command(self, rx: Received) -> None:
        cmd = rx.msg
        t_local = None
        if self.clock is not None and self.clock.sync.ready:
            t_local = self.clock.to_local(cmd.t)
        with self.lock:
            self._apply(self.logic.on_command(rx.t, cmd.t, cmd.grasp, cmd.name, cmd.seq, t_local))
            if self.logic.next_due() < self._sleep_until:  # e.g. a change held by the dwell: wake the loop
                self.wake.set()

    def tick(self) -> None:
        with self.lock:
            self._apply(self.logic.tick(time.monotonic()))

    def wait_due(self, limit: float) -> None:
        """Sleep until the logic's next due time or ``limit`` (monotonic s), whichever comes first; woken early
        by a command that brings the due time forward, or by ``wake.set()`` (shutdown)."""
        with self.lock:
            self._sleep_until = min(self.logic.next_due(), limit)
            self.wake.clear()  # (under the lock: a command's set() after this is not lost)
        self.wake.wait(max(0.0, self._sleep_until - time.monotonic()) + TICK_SLACK_S)

    def stop(self) -> None:
        if self.sub is not None:
            self.sub.undeclare()
        with self.lock:
            self._apply(self.logic.shutdown(time.monotonic()))
        self.posture_pub.undeclare()

    def counters(self) -> dict[str, int]:
        with self.lock:
            return dict(self.logic.counters)


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.devices import print_driver_list_if_asked

    if print_driver_list_if_asked("hand", args):
        return 0
    keys = keys_from_args(args)
    logic = ActuatorLogic(ActuatorParams(args.deadman, args.dwell, args.max_age, args.max_future, args.safe_grasp))
    verifier = None
    if args.verify_cert:
        # imported here, not at the top: keeps start-up fast
        from edge.access_control import common_name
        from peers.runtime.security import CommandVerifier

        if not args.ca:
            raise SystemExit("--verify-cert needs --ca")
        verifier = CommandVerifier(args.verify_cert, args.ca, common_name(keys.user, "fusion"), args.expected_model)
    # imported here, not at the top: keeps start-up fast
    from peers.drivers import parse_driver_opts

    options = parse_driver_opts(args.driver_opt)
    grasp_map = load_checked_map(args.driver, args.grasp_map, args.model, args.safe_grasp)
    driver = make_driver(args.driver, options, args.log, grasp_map, args.safe_grasp)
    stats = StreamStats()
    with Shutdown() as shutdown, open_session(ZenohOptions.from_args(args)) as session:
        feedback_pub = None
        if hasattr(driver, "on_feedback_payload"):  # a real hand's joints and touch, >= 50 Hz, encoded by it
            feedback_pub = session.declare_publisher(keys.hand)
            driver.on_feedback_payload = feedback_pub.put
        elif hasattr(driver, "on_feedback"):
            feedback_pub = session.declare_publisher(keys.hand)
            driver.on_feedback = lambda msg: feedback_pub.put(wire.encode_hand_feedback(msg))
        clock = ClockClient(session, keys.clock("fusion"), stats=stats, stream="clock.fusion").start() \
            if args.fusion_clock else None
        actuator = Actuator(session, keys, logic, driver, stats, verifier, clock).start()
        token = declare_presence(session, keys, "actuator")  # present = subscribed to commands

        def status():
            posture = f"posture {logic.grasps[logic.grasp]}"
            if not hasattr(driver, "health"):
                return ("ok", posture)
            hand_status, hand_message = driver.health()
            return (hand_status, f"{posture}; hand {hand_message}")

        def counters():
            out = {f"actuator.{k}": v for k, v in actuator.counters().items()}
            if hasattr(driver, "counters"):
                out.update({f"hand.{k}": v for k, v in driver.counters().items()})
            return out

        health = HealthReporter(session, keys, "actuator", stats, status=status, extra_counters=counters)
        health.start()
        deadline = None if args.duration is None else time.monotonic() + args.duration
        shutdown.also_set(actuator.wake)  # a signal ends the wait at once
        try:
            while not shutdown.requested:
                actuator.tick()
                t = time.monotonic()
                if deadline is not None and t >= deadline:
                    break
                actuator.wait_due(min(t + MAX_SLEEP_S, math.inf if deadline is None else deadline))
        finally:
            actuator.stop()
            health.publish()
            health.stop()
            if clock is not None:
                clock.stop()
            token.undeclare()
            driver.close()
            if feedback_pub is not None:
                feedback_pub.undeclare()
    summary = {"device": "actuator", **actuator.counters(), "final_grasp": logic.grasp,
               "handler_errors": stats.totals()["handler_errors"]}
    print(json.dumps(summary) if args.json else f"actuator: {json.dumps(summary)}",
          file=sys.stdout if args.json else sys.stderr, flush=True)
    return 0
