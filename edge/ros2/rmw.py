"""rmw_zenoh naming and metadata: topic key expressions, liveliness tokens, the publication attachment.

Followed: rmw_zenoh's ``docs/design.md`` of the zenoh-cpp era (ROS 2 Jazzy 0.2.x / Kilted / Rolling, 2025), whose
examples the tests reproduce:

- topic key expression ``<domain_id>/<fully qualified name without its leading and trailing />/<DDS type
  name>/<RIHS01 type hash>``, e.g. ``0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...``;
- liveliness token of a node
  ``@ros2_lv/<domain_id>/<session id>/<node id>/<node id>/NN/<mangled enclave>/<mangled namespace>/<node name>``
  and of a publisher (``MP``) or subscription (``MS``) ``@ros2_lv/<domain_id>/<session id>/<node id>/<entity
  id>/<kind>/<mangled enclave>/<mangled namespace>/<node name>/<mangled topic>/<DDS type>/<type hash>/<qos>``,
  where mangling replaces every ``/`` by ``%`` (an empty namespace or enclave is ``%``) and the QoS string is
  ``qos_to_keyexpr``'s: ``reliability:durability:history,depth:deadline s,ns:lifespan s,ns:liveliness,lease s,ns``
  with a field left empty when it has rmw_zenoh's default (reliable, volatile, keep last, depth 42, infinite);
- attachment of every sample: int64 sequence number (little endian), int64 source timestamp (ns since the UNIX
  epoch, little endian), one byte 16, the 16-byte publisher gid: 33 bytes.

The session id is the Zenoh id as Zenoh prints it (lowercase hex). rmw_zenoh derives an entity's gid from an
XXH3-128 hash of its liveliness key; receivers only compare gids, so here it is the first 16 bytes of the key's
SHA-256 (:func:`entity_gid`): stable per entity, distinct between entities.
"""

from __future__ import annotations

import hashlib
import re
import struct
from dataclasses import dataclass

from edge.ros2.types import Ros2Error, dds_type_name, type_hash

__all__ = ["ADMIN_SPACE", "Attachment", "Entity", "MAX_DOMAIN", "Qos", "Ros2Error", "check_domain", "entity_gid",
           "fully_qualified", "liveliness_token", "mangle", "parse_liveliness_token", "topic_keyexpr"]

ADMIN_SPACE = "@ros2_lv"
MAX_DOMAIN = 232  # ROS 2 domain ids are 0..232 (the DDS port formula's limit, kept by every RMW)
ENTITY_KINDS = ("NN", "MP", "MS", "SS", "SC")
GID_SIZE = 16
_ATTACHMENT = struct.Struct("<qqB16s")
_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

# rmw QoS enum values (rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2


def check_domain(domain: int) -> int:
    """A ROS 2 domain id, 0..232 (Ros2Error otherwise)."""
    if type(domain) is not int or not 0 <= domain <= MAX_DOMAIN:
        raise Ros2Error(f"ROS 2 domain {domain!r} outside 0..{MAX_DOMAIN}")
    return domain


def check_node_name(name: str) -> str:
    """A ROS 2 node name: letters, digits and ``_``, not starting with a digit."""
    if not isinstance(name, str) or not _TOKEN.match(name):
        raise Ros2Error(f"ROS 2 node name {name!r} must be letters, digits and '_', not starting with a digit")
    return name


def check_namespace(namespace: str) -> str:
    """A ROS 2 namespace, normalised: ``""`` or ``"/"`` -> ``"/"``; else absolute ``/a/b`` of valid tokens."""
    if namespace in ("", "/"):
        return "/"
    if not isinstance(namespace, str) or not namespace.startswith("/") or namespace.endswith("/"):
        raise Ros2Error(f"ROS 2 namespace {namespace!r} must be absolute (/a/b), without a trailing '/'")
    for token in namespace[1:].split("/"):
        if not _TOKEN.match(token):
            raise Ros2Error(f"ROS 2 namespace {namespace!r}: {token!r} must be letters, digits and '_', "
                            "not starting with a digit")
    return namespace


def fully_qualified(namespace: str, topic: str) -> str:
    """The fully qualified name of ``topic`` in ``namespace``: an absolute topic stays, a relative one is put in
    the namespace (``/gazegrasp`` + ``grasp`` -> ``/gazegrasp/grasp``)."""
    ns = check_namespace(namespace)
    name = topic if topic.startswith("/") else (ns.rstrip("/") + "/" + topic)
    if name == "/" or name.endswith("/"):
        raise Ros2Error(f"ROS 2 topic {topic!r} is empty or ends with '/'")
    for token in name[1:].split("/"):
        if not _TOKEN.match(token):
            raise Ros2Error(f"ROS 2 topic {topic!r}: {token!r} must be letters, digits and '_', "
                            "not starting with a digit")
    return name


def topic_keyexpr(domain: int, topic: str, type_name: str) -> str:
    """The Zenoh key expression rmw_zenoh uses for a topic (``topic`` fully qualified, ``type_name`` e.g.
    ``std_msgs/msg/String``)."""
    return f"{check_domain(domain)}/{topic.strip('/')}/{dds_type_name(type_name)}/{type_hash(type_name)}"


def mangle(name: str) -> str:
    """``/`` -> ``%`` (an empty name becomes ``%``, as rmw_zenoh's empty namespace and enclave)."""
    return name.replace("/", "%") if name else "%"


def demangle(name: str) -> str:
    return name.replace("%", "/")


@dataclass(frozen=True)
class Qos:
    """The QoS of an endpoint (rmw enum values); the defaults are the profile rclcpp uses with depth 10."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 10

    def keyexpr(self) -> str:
        """rmw_zenoh's ``qos_to_keyexpr``: a field is empty when it equals rmw_zenoh's default (reliable, volatile,
        keep last, depth 42; deadline, lifespan and lease infinite, liveliness automatic: always empty here)."""
        rel = "" if self.reliability == RELIABLE else str(self.reliability)
        dur = "" if self.durability == VOLATILE else str(self.durability)
        hist = "" if self.history == KEEP_LAST else str(self.history)
        depth = "" if self.depth == 42 else str(self.depth)
        return f"{rel}:{dur}:{hist},{depth}:,:,:,,"


@dataclass(frozen=True)
class Entity:
    """One ROS 2 entity of a node: the node itself (``kind`` NN, no topic) or a publisher / subscription."""

    domain: int
    session_id: str  # the Zenoh id, lowercase hex
    node_id: int
    entity_id: int
    kind: str
    namespace: str
    node_name: str
    topic: str | None = None  # fully qualified
    type_name: str | None = None  # e.g. sensor_msgs/msg/JointState
    qos: Qos = Qos()
    enclave: str = ""

    def __post_init__(self) -> None:
        check_domain(self.domain)
        check_node_name(self.node_name)
        check_namespace(self.namespace)
        if self.kind not in ENTITY_KINDS:
            raise Ros2Error(f"entity kind {self.kind!r} is not one of {ENTITY_KINDS}")
        if (self.kind == "NN") != (self.topic is None):
            raise Ros2Error("a node has no topic; every other entity has one")
        if not re.fullmatch(r"[0-9a-f]+", self.session_id or ""):
            raise Ros2Error(f"session id {self.session_id!r} must be the Zenoh id in lowercase hex")

    @property
    def token(self) -> str:
        return liveliness_token(self)

    @property
    def keyexpr(self) -> str:
        if self.topic is None or self.type_name is None:
            raise Ros2Error("a node has no topic key expression")
        return topic_keyexpr(self.domain, self.topic, self.type_name)

    @property
    def gid(self) -> bytes:
        return entity_gid(self.token)


def liveliness_token(entity: Entity) -> str:
    """The liveliness key expression rmw_zenoh declares for ``entity`` (see the module docstring)."""
    ns = "%" if entity.namespace == "/" else mangle(entity.namespace)
    eid = entity.node_id if entity.kind == "NN" else entity.entity_id
    parts = [ADMIN_SPACE, str(entity.domain), entity.session_id, str(entity.node_id), str(eid), entity.kind,
             mangle(entity.enclave), ns, entity.node_name]
    if entity.kind != "NN":
        assert entity.topic is not None and entity.type_name is not None
        parts += [mangle(entity.topic), dds_type_name(entity.type_name), type_hash(entity.type_name),
                  entity.qos.keyexpr()]
    return "/".join(parts)


@dataclass(frozen=True)
class TokenInfo:
    """What a liveliness token says (names demangled; ``topic``/``dds_type``/``type_hash``/``qos`` None for NN)."""

    domain: int
    session_id: str
    node_id: str
    entity_id: str
    kind: str
    enclave: str
    namespace: str
    node_name: str
    topic: str | None = None
    dds_type: str | None = None
    type_hash: str | None = None
    qos: str | None = None


def parse_liveliness_token(key: str) -> TokenInfo:
    """Read an rmw_zenoh liveliness token (Ros2Error when it is not one)."""
    parts = str(key).split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or not all(parts):
        raise Ros2Error(f"{key!r} is not an rmw_zenoh liveliness token")
    kind = parts[5]
    if kind not in ENTITY_KINDS or not parts[1].isdigit():
        raise Ros2Error(f"{key!r}: entity kind {kind!r} / domain {parts[1]!r} not understood")
    if (kind == "NN") != (len(parts) == 9) or (kind != "NN" and len(parts) != 13):
        raise Ros2Error(f"{key!r}: {len(parts)} chunks do not fit entity kind {kind}")
    info = TokenInfo(int(parts[1]), parts[2], parts[3], parts[4], kind, demangle(parts[6]), demangle(parts[7]),
                     parts[8])
    if kind == "NN":
        return info
    return TokenInfo(*[getattr(info, f) for f in ("domain", "session_id", "node_id", "entity_id", "kind", "enclave",
                                                  "namespace", "node_name")],
                     demangle(parts[9]), parts[10], parts[11], parts[12])


def entity_gid(token: str) -> bytes:
    """A stable 16-byte gid of an entity (the first 16 bytes of the SHA-256 of its liveliness token)."""
    return hashlib.sha256(token.encode()).digest()[:GID_SIZE]


@dataclass(frozen=True)
class Attachment:
    """The metadata rmw_zenoh attaches to every sample (33 bytes on the wire)."""

    sequence_number: int
    source_timestamp: int  # ns since the UNIX epoch
    source_gid: bytes  # 16 bytes

    def encode(self) -> bytes:
        if len(self.source_gid) != GID_SIZE:
            raise Ros2Error(f"attachment gid has {len(self.source_gid)} bytes, not {GID_SIZE}")
        try:
            return _ATTACHMENT.pack(self.sequence_number, self.source_timestamp, GID_SIZE, bytes(self.source_gid))
        except struct.error as exc:
            raise Ros2Error(f"attachment: {exc}") from None

    @classmethod
    def decode(cls, data: bytes | None) -> Attachment:
        if data is None:
            raise Ros2Error("sample without an rmw_zenoh attachment")
        data = bytes(data)
        if len(data) != _ATTACHMENT.size:
            raise Ros2Error(f"attachment of {len(data)} bytes, rmw_zenoh's has {_ATTACHMENT.size}")
        seq, ts, n, gid = _ATTACHMENT.unpack(data)
        if n != GID_SIZE:
            raise Ros2Error(f"attachment gid length byte is {n}, not {GID_SIZE}")
        return cls(seq, ts, gid)
