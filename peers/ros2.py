"""``gazegrasp ros2 --domain 0 --namespace /gazegrasp``: the user's grasp commands and hand as ROS 2 topics, natively
over Zenoh (what ``rmw_zenoh`` puts on the wire), no bridge process and no ROS installation.

One Zenoh session, one ROS 2 node (``--node``, default ``gazegrasp``) with these topics (relative to
``--namespace``):

=========================  ============================  ==================================================
topic                      type                          from
=========================  ============================  ==================================================
``grasp``                  ``std_msgs/msg/String``       every grasp command (``P/U/fusion/grasp``): its name
``posture``                ``std_msgs/msg/String``       every posture change of the actuator (``P/U/actuator/posture``)
``hand/joint_targets``     ``sensor_msgs/msg/JointState``  the posture's joint targets (rad) when the hand map
                                                         (``--grasp-map``, default: the Ability Hand's) gives
                                                         joint targets for it (a built-in grip has none)
``hand/feedback``          ``sensor_msgs/msg/JointState``  our hand's feedback (``P/U/actuator/hand``): positions
                                                         rad, velocity as reported, effort = motor current A
``--feedback-topic``       ``sensor_msgs/msg/JointState``  subscribed: a robot hand's joint states (default
(``hand/joint_states``)                                  ``hand/joint_states``)
=========================  ============================  ==================================================

Each sample goes to the rmw_zenoh key expression of its topic with the rmw_zenoh attachment (sequence number,
source timestamp, gid); the node, each publisher and the subscription declare rmw_zenoh liveliness tokens, so
``ros2 topic list`` / ``ros2 topic echo`` on a machine running rmw_zenoh (connected to the same Zenoh router) see
them. Feedback received from ROS is checked (:func:`edge.ros2.node.joint_feedback`), republished on our key
space as :class:`edge.wire.HandFeedback` on ``P/U/ros2/hand`` (positions in degrees; recorded by ``gazegrasp
record``) and reported in this peer's health (``P/U/ros2/health``: counter ``received.ros2.feedback``, rejections,
the last joint angles in the status text); malformed CDR or a JointState whose lengths disagree is a counted
rejection, never a crash. It never reaches a hand driver: the actuator stays the only thing that commands a hand.

Bad input: ``--domain`` outside 0..232, a namespace, node or topic name ROS refuses, a grasp map that cannot be
used: one line, exit 2, before any session is opened.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from edge import wire
from edge.ros2 import cdr, node, rmw
from edge.ros2.types import Ros2Error
from peers.runtime.errors import UsageError
from peers.runtime.health import HealthReporter, declare_presence
from peers.runtime.receiving import Received, subscribe_decoded
from peers.runtime.session import ZenohOptions, add_key_arguments, add_zenoh_arguments, keys_from_args, open_session
from peers.runtime.signals import Shutdown
from peers.runtime.stats import StreamStats

LOG = logging.getLogger(__name__)

STRING, JOINT_STATE = "std_msgs/msg/String", "sensor_msgs/msg/JointState"
TOPIC_GRASP, TOPIC_POSTURE, TOPIC_TARGETS, TOPIC_HAND = "grasp", "posture", "hand/joint_targets", "hand/feedback"
DEFAULT_FEEDBACK_TOPIC = "hand/joint_states"

#: a hand map: grasp name -> (joint names, targets in degrees), or None (a built-in grip or no entry: no joints)
TargetsFor = Callable[[str], "tuple[Sequence[str], Sequence[float]] | None"]


def map_targets(grasp_map) -> TargetsFor:
    """The joint targets of an :class:`edge.grasp_map.GraspMap` (None for a grip or a grasp it does not name)."""
    # imported here, not at the top: keeps start-up fast
    from edge.grasp_map import JointTarget

    def targets_for(name: str):
        target = grasp_map.entries.get(name)
        return (grasp_map.hand.joints, target.degrees) if isinstance(target, JointTarget) else None
    return targets_for


@dataclass(frozen=True)
class Ros2Options:
    domain: int
    namespace: str
    node_name: str
    feedback_topic: str | None
    depth: int
    grasp_map: str | None = None  # a TOML file; None: the default map of the Ability Hand

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Ros2Options:
        """Checked at the command boundary: a domain, namespace, node or topic ROS refuses is a UsageError."""
        try:
            rmw.check_domain(args.domain)
            ns = rmw.check_namespace(args.namespace)
            rmw.check_node_name(args.node)
            feedback = None if args.feedback_topic == "" else rmw.fully_qualified(ns, args.feedback_topic)
        except Ros2Error as exc:
            raise UsageError(str(exc)) from None
        ours = [rmw.fully_qualified(ns, t) for t in (TOPIC_GRASP, TOPIC_POSTURE, TOPIC_TARGETS, TOPIC_HAND)]
        if feedback in ours:
            raise UsageError(f"--feedback-topic {feedback} is a topic this node publishes; name the robot hand's")
        if not 1 <= args.depth <= 10_000:
            raise UsageError(f"--depth {args.depth} outside 1..10000")
        options = cls(args.domain, ns, args.node, feedback, args.depth, args.grasp_map)
        options.load_grasp_map()  # a map that cannot be used fails here, before any session
        return options

    def load_grasp_map(self):
        # imported here, not at the top: keeps start-up fast
        from edge.grasp_map import GraspMapError, default_grasp_map, load_grasp_map

        try:
            return load_grasp_map(self.grasp_map) if self.grasp_map else default_grasp_map()
        except GraspMapError as exc:
            raise UsageError(str(exc)) from None

    def layout(self, session_id: str) -> node.NodeLayout:
        subs = [(self.feedback_topic, JOINT_STATE)] if self.feedback_topic else []
        return node.NodeLayout.build(self.domain, self.namespace, self.node_name, session_id,
                                     [(TOPIC_GRASP, STRING), (TOPIC_POSTURE, STRING), (TOPIC_TARGETS, JOINT_STATE),
                                      (TOPIC_HAND, JOINT_STATE)],
                                     subs, rmw.Qos(depth=self.depth))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    add_key_arguments(parser)
    g = parser.add_argument_group("ROS 2")
    g.add_argument("--domain", type=int, default=0, help="ROS_DOMAIN_ID, 0..232 (default 0)")
    g.add_argument("--namespace", default="/gazegrasp", help="ROS namespace of the node and its topics "
                                                             "(default /gazegrasp)")
    g.add_argument("--node", default="gazegrasp", help="ROS node name (default gazegrasp)")
    g.add_argument("--feedback-topic", default=DEFAULT_FEEDBACK_TOPIC,
                   help="JointState topic of a robot hand to subscribe to, relative to the namespace or absolute "
                        f"(default {DEFAULT_FEEDBACK_TOPIC}; '' for none)")
    g.add_argument("--depth", type=int, default=10, help="QoS history depth announced (default 10)")
    g.add_argument("--grasp-map", metavar="FILE", default=None,
                   help="hand map (TOML) giving each posture's joint targets (default: the Ability Hand's)")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on exit")


def wall_ns() -> int:
    return time.time_ns()


class Ros2Bridge:
    """The shell: our bus -> CDR samples on rmw_zenoh keys; ROS feedback -> checked, counted, kept."""

    def __init__(self, session, keys, layout: node.NodeLayout, stats: StreamStats,
                 targets_for: TargetsFor | None = None, clock: Callable[[], int] = wall_ns) -> None:
        self.session, self.keys, self.layout, self.stats = session, keys, layout, stats
        self.targets_for, self.clock = targets_for, clock
        self.lock = threading.Lock()
        self.publications = {ent.topic: node.Publication(ent) for ent in layout.publisher_entities}
        self.publishers: dict[str, object] = {}
        self.tokens: list = []
        self.subs: list = []
        self.feedback: node.JointFeedback | None = None
        self.feedback_seq = 0
        self.posture: tuple[int, str] = (0, "rest")  # the last posture of the actuator (tags republished feedback)
        self.feedback_key = keys.key("ros2", "hand")
        self.feedback_pub = None

    def topic(self, relative: str) -> str:
        return rmw.fully_qualified(self.layout.namespace, relative)

    def start(self) -> Ros2Bridge:
        for topic, pub in self.publications.items():
            self.publishers[topic] = self.session.declare_publisher(pub.keyexpr)
        self.feedback_pub = self.session.declare_publisher(self.feedback_key)
        for ent in self.layout.subscription_entities:
            self.subs.append(self.session.declare_subscriber(ent.keyexpr, self._on_feedback))
        self.subs.append(subscribe_decoded(self.session, self.keys.grasp, self.stats, self._on_grasp, stream="grasp",
                                           decoder=wire.decode_grasp))
        self.subs.append(subscribe_decoded(self.session, self.keys.posture, self.stats, self._on_posture,
                                           stream="posture", decoder=wire.decode_posture))
        self.subs.append(subscribe_decoded(self.session, self.keys.hand, self.stats, self._on_hand, stream="hand",
                                           decoder=wire.decode_hand_feedback))
        # tokens last: a ROS graph that sees this node finds its endpoints already declared
        self.tokens = [self.session.liveliness().declare_token(ent.token) for ent in self.layout.entities()]
        return self

    def publish(self, relative_topic: str, value: dict) -> None:
        topic = self.topic(relative_topic)
        with self.lock:  # one sequence per publisher, in the order the samples leave
            payload, attachment = self.publications[topic].sample(value, self.clock())
            self.publishers[topic].put(payload, attachment=attachment)
        self.stats.sent(f"ros2.{relative_topic}", len(payload))

    def _on_grasp(self, rx: Received) -> None:
        self.publish(TOPIC_GRASP, node.string_message(rx.msg.name))

    def _on_posture(self, rx: Received) -> None:
        ev: wire.PostureEvent = rx.msg
        with self.lock:
            self.posture = (ev.grasp, ev.name)
        self.publish(TOPIC_POSTURE, node.string_message(ev.name))
        targets = self.targets_for(ev.name) if self.targets_for is not None else None
        if targets is None:
            self.stats.count("ros2.posture_without_joint_targets")  # a built-in grip, or a name the map lacks
            return
        names, degrees = targets
        self.publish(TOPIC_TARGETS, node.targets_joint_state(self.clock(), degrees, names))

    def _on_hand(self, rx: Received) -> None:
        self.publish(TOPIC_HAND, node.hand_joint_state(rx.msg, self.clock()))

    def _on_feedback(self, sample) -> None:
        stream = "ros2.feedback"
        try:
            payload = sample.payload.to_bytes()
            fb = node.joint_feedback(cdr.decode(JOINT_STATE, payload))
            if sample.attachment is None:
                self.stats.count("ros2.feedback_without_attachment")  # rmw_zenoh always attaches one
            else:
                rmw.Attachment.decode(sample.attachment.to_bytes())
        except Ros2Error as exc:
            self.stats.rejected(stream, str(exc), "malformed")
            return
        except Exception as exc:  # bytes Zenoh could not hand over: still bad input, never raised into Zenoh
            self.stats.rejected(stream, f"{type(exc).__name__}: {exc}", "undecodable")
            return
        with self.lock:
            self.feedback = fb
            self.feedback_seq += 1
            source = f"ros2:{self.layout.subscriptions[0].topic}"
            msg = node.feedback_wire(fb, self.feedback_seq, time.monotonic(), source, *self.posture)
        self.stats.received(stream, len(payload))
        try:
            self.feedback_pub.put(wire.encode_hand_feedback(msg))
        except wire.WireError as exc:  # e.g. a joint name longer than our messages allow: counted, not sent
            self.stats.rejected("ros2.feedback_republish", str(exc), "invalid")
            return
        self.stats.sent("ros2.feedback_republish")

    def status(self) -> tuple[str, str]:
        with self.lock:
            fb = self.feedback
        if fb is None:
            return "ok", f"ROS 2 domain {self.layout.domain} node {self.layout.namespace}/{self.layout.node_name}"
        angles = ", ".join(f"{n} {a:.1f}" for n, a in fb.degrees().items())
        return "ok", f"hand feedback (deg): {angles}"[:1024]

    def counters(self) -> dict[str, int]:
        with self.lock:
            return {f"ros2.seq.{t.strip('/').replace('/', '.')}": p.sequence_number
                    for t, p in self.publications.items()}

    def stop(self) -> None:
        for token in self.tokens:
            token.undeclare()
        for sub in self.subs:
            sub.undeclare()
        for pub in self.publishers.values():
            pub.undeclare()
        if self.feedback_pub is not None:
            self.feedback_pub.undeclare()


def main(args: argparse.Namespace) -> int:
    options = Ros2Options.from_args(args)
    keys = keys_from_args(args)
    stats = StreamStats()
    with Shutdown() as shutdown, open_session(ZenohOptions.from_args(args)) as session:
        layout = options.layout(str(session.zid()))
        bridge = Ros2Bridge(session, keys, layout, stats, map_targets(options.load_grasp_map())).start()
        health = HealthReporter(session, keys, "ros2", stats, status=bridge.status,
                                extra_counters=bridge.counters).start()
        token = declare_presence(session, keys, "ros2")
        LOG.info(f"ROS 2 node {layout.node.token}")
        try:
            shutdown.wait(args.duration)
        finally:
            bridge.stop()
            health.publish()
            health.stop()
            token.undeclare()
    counters, _ = stats.health_fields()
    summary = {"device": "ros2", "domain": options.domain, "node": f"{options.namespace}/{options.node_name}",
               **bridge.counters(), **counters}
    print(json.dumps(summary) if args.json else f"ros2: {json.dumps(summary)}",
          file=sys.stdout if args.json else sys.stderr, flush=True)
    return 0
