"""ROS 2 without ROS: the pieces of ``rmw_zenoh`` and ROS 2 serialization the project needs, pure and deterministic.

- :mod:`edge.ros2.types`: the ROS 2 message definitions we use (``.msg`` text, parsed), their DDS type names,
  RIHS01 type hashes computed from the type description (REP 2011), and ``ros2msg`` schema text (MCAP).
- :mod:`edge.ros2.cdr`: CDR serialization (XCDR1 little-endian, 4-byte encapsulation header ``00 01 00 00``) of
  any message of :mod:`edge.ros2.types`, as dicts of fields; decoding checks every length against the payload.
- :mod:`edge.ros2.rmw`: ``rmw_zenoh`` naming: topic key expressions, liveliness tokens (mangled names, QoS
  string), the publication attachment (sequence number, source timestamp, source gid), ROS name and domain checks.

No Zenoh and no I/O here: ``peers.ros2`` is the shell that opens a session and uses these.
"""

from __future__ import annotations

from edge.ros2.cdr import decode, encode
from edge.ros2.rmw import Ros2Error
from edge.ros2.types import MESSAGE_TYPES, dds_type_name, msg_schema, type_hash

__all__ = ["MESSAGE_TYPES", "Ros2Error", "dds_type_name", "decode", "encode", "msg_schema", "type_hash"]
