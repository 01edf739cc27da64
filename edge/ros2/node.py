"""The gazegrasp ROS 2 node as rmw_zenoh would declare it, and the messages it sends: pure, no Zenoh.

:class:`NodeLayout` lists the node's publishers and subscriptions and gives every liveliness token and key
expression (node id 0, entity ids 1, 2, ... in declaration order, as rmw_zenoh numbers a context's entities).
:class:`Publication` numbers one publisher's samples (sequence numbers from 1) and builds the CDR payload and the
attachment of each. The converters build message dicts from the project's events:

- grasp command / posture -> ``std_msgs/msg/String`` (the grasp name);
- six joint targets in degrees (a hand map) -> ``sensor_msgs/msg/JointState`` positions in radians (ROS units,
  REP 103), joint names of :data:`HAND_JOINTS`;
- a ``sensor_msgs/msg/JointState`` received from a robot hand -> :class:`JointFeedback` (checked: one position per
  name, finite values, at most :data:`MAX_JOINTS` joints) -> :class:`edge.wire.HandFeedback` (our key space);
- our hand's :class:`edge.wire.HandFeedback` (the actuator's driver) -> ``sensor_msgs/msg/JointState``: positions
  rad, velocities as the hand reports them, effort = motor current in A (the hand reports no torque); a quantity the
  reply did not carry (NaN) is left out (an empty array, as JointState allows).

Header stamps are wall-clock time (ns since the UNIX epoch, what ROS tools expect), taken by the caller.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from edge import wire
from edge.ros2 import cdr
from edge.ros2.rmw import Attachment, Entity, Qos, check_domain, check_namespace, check_node_name, fully_qualified
from edge.ros2.types import Ros2Error, definition

#: joint order of the six-joint hands (Ability Hand order: index, middle, ring, pinky, thumb flexor, thumb rotator)
HAND_JOINTS = ("index", "middle", "ring", "pinky", "thumb_flexor", "thumb_rotator")
MAX_JOINTS = wire.MAX_HAND_JOINTS
DEFAULT_QOS = Qos()


@dataclass(frozen=True)
class Endpoint:
    topic: str  # fully qualified
    type_name: str
    qos: Qos = DEFAULT_QOS


@dataclass(frozen=True)
class NodeLayout:
    """One ROS 2 node: its domain, namespace, name, the Zenoh session id, its publishers and subscriptions."""

    domain: int
    namespace: str
    node_name: str
    session_id: str
    publishers: tuple[Endpoint, ...] = ()
    subscriptions: tuple[Endpoint, ...] = ()

    def __post_init__(self) -> None:
        check_domain(self.domain)
        check_namespace(self.namespace)
        check_node_name(self.node_name)
        for ep in self.publishers + self.subscriptions:
            definition(ep.type_name)
            fully_qualified(self.namespace, ep.topic)

    @classmethod
    def build(cls, domain: int, namespace: str, node_name: str, session_id: str,
              publishers: Sequence[tuple[str, str]] = (), subscriptions: Sequence[tuple[str, str]] = (),
              qos: Qos = DEFAULT_QOS) -> NodeLayout:
        """Topics may be relative (put in ``namespace``) or absolute; all endpoints share ``qos``."""
        ns = check_namespace(namespace)
        return cls(domain, ns, node_name, session_id,
                   tuple(Endpoint(fully_qualified(ns, t), ty, qos) for t, ty in publishers),
                   tuple(Endpoint(fully_qualified(ns, t), ty, qos) for t, ty in subscriptions))

    @property
    def node(self) -> Entity:
        return Entity(self.domain, self.session_id, 0, 0, "NN", self.namespace, self.node_name)

    def _entity(self, i: int, kind: str, ep: Endpoint) -> Entity:
        return Entity(self.domain, self.session_id, 0, i, kind, self.namespace, self.node_name, ep.topic,
                      ep.type_name, ep.qos)

    @property
    def publisher_entities(self) -> list[Entity]:
        return [self._entity(1 + i, "MP", ep) for i, ep in enumerate(self.publishers)]

    @property
    def subscription_entities(self) -> list[Entity]:
        first = 1 + len(self.publishers)
        return [self._entity(first + i, "MS", ep) for i, ep in enumerate(self.subscriptions)]

    def entities(self) -> list[Entity]:
        """The node, then its publishers, then its subscriptions (each declares one liveliness token)."""
        return [self.node, *self.publisher_entities, *self.subscription_entities]


class Publication:
    """One publisher's sample numbering: ``sample(value, now_ns)`` -> (CDR payload, attachment bytes)."""

    def __init__(self, entity: Entity) -> None:
        if entity.kind != "MP" or entity.type_name is None:
            raise Ros2Error("a publication needs a publisher entity")
        self.entity, self.type_name, self.keyexpr, self.gid = entity, entity.type_name, entity.keyexpr, entity.gid
        self.sequence_number = 0

    def sample(self, value: dict, now_ns: int) -> tuple[bytes, bytes]:
        payload = cdr.encode(self.type_name, value)  # first: a value that cannot be encoded uses no number
        self.sequence_number += 1
        return payload, Attachment(self.sequence_number, int(now_ns), self.gid).encode()


# ------------------------------------------------------------------------------------------------ messages
def stamp(t_ns: int) -> dict:
    """``builtin_interfaces/msg/Time`` of ``t_ns`` ns since the UNIX epoch."""
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def header(t_ns: int, frame_id: str = "") -> dict:
    return {"stamp": stamp(t_ns), "frame_id": frame_id}


def string_message(text: str) -> dict:
    return {"data": str(text)}


def joint_state(t_ns: int, names: Sequence[str], position_rad: Sequence[float], frame_id: str = "",
                velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> dict:
    """``sensor_msgs/msg/JointState`` (positions rad, velocities rad/s, efforts as the hand reports them)."""
    if len(names) != len(position_rad):
        raise Ros2Error(f"joint state: {len(names)} names for {len(position_rad)} positions")
    return {"header": header(t_ns, frame_id), "name": list(names), "position": np.asarray(position_rad, "<f8"),
            "velocity": np.asarray(velocity, "<f8"), "effort": np.asarray(effort, "<f8")}


def targets_joint_state(t_ns: int, targets_deg: Sequence[float], names: Sequence[str] = HAND_JOINTS,
                        frame_id: str = "") -> dict:
    """Joint targets in degrees (a grasp map's six targets) as a JointState in radians."""
    deg = np.asarray(targets_deg, np.float64)
    if deg.shape != (len(names),) or not np.isfinite(deg).all():
        raise Ros2Error(f"joint targets must be {len(names)} finite angles in degrees, got {targets_deg!r}")
    return joint_state(t_ns, names, np.radians(deg), frame_id)


@dataclass(frozen=True)
class JointFeedback:
    """A robot hand's joint state: names, positions (rad), velocities and efforts (empty when not sent), its stamp
    (ns since the UNIX epoch, the sender's clock)."""

    stamp_ns: int
    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(0))
    effort: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def degrees(self) -> dict[str, float]:
        return {n: math.degrees(float(p)) for n, p in zip(self.names, self.position, strict=True)}


def joint_feedback(msg: dict) -> JointFeedback:
    """Check a decoded JointState as feedback (Ros2Error naming what is wrong)."""
    names, position = tuple(msg["name"]), np.asarray(msg["position"], np.float64)
    velocity, effort = np.asarray(msg["velocity"], np.float64), np.asarray(msg["effort"], np.float64)
    if not 1 <= len(names) <= MAX_JOINTS:
        raise Ros2Error(f"joint feedback: {len(names)} joints (expected 1..{MAX_JOINTS})")
    if len(position) != len(names):
        raise Ros2Error(f"joint feedback: {len(position)} positions for {len(names)} joints")
    for what, values in (("velocity", velocity), ("effort", effort)):
        if len(values) not in (0, len(names)):
            raise Ros2Error(f"joint feedback: {len(values)} {what} values for {len(names)} joints")
    if not (np.isfinite(position).all() and np.isfinite(velocity).all() and np.isfinite(effort).all()):
        raise Ros2Error("joint feedback: NaN or infinite values")
    st = msg["header"]["stamp"]
    return JointFeedback(int(st["sec"]) * 1_000_000_000 + int(st["nanosec"]), names, position, velocity, effort)


def feedback_wire(fb: JointFeedback, seq: int, t: float, source: str, grasp: int = 0,
                  grasp_name: str = "rest") -> wire.HandFeedback:
    """A robot hand's ROS joint state as our hand feedback message (positions in degrees; velocity kept in the
    sender's rad/s; no current, touch or target: NaN / empty). ``t``: this machine's monotonic receive time, s."""
    n = len(fb.names)
    nan = np.full(n, np.nan, np.float32)
    velocity = fb.velocity.astype(np.float32) if len(fb.velocity) else nan
    return wire.HandFeedback(seq, t, source, fb.names, np.degrees(fb.position).astype(np.float32), nan, velocity,
                             np.zeros(0, np.float32), nan, 0, 0, grasp, grasp_name)


def hand_joint_state(fb: wire.HandFeedback, t_ns: int, frame_id: str = "") -> dict:
    """Our hand's feedback as a JointState (see the module docstring for units)."""

    def known(a: np.ndarray) -> np.ndarray:
        return np.zeros(0) if np.isnan(a).any() else np.asarray(a, np.float64)

    return joint_state(t_ns, fb.joints, np.radians(np.asarray(fb.position, np.float64)), frame_id,
                       velocity=known(fb.velocity), effort=known(fb.current))
