"""Zenoh key layout: ``<prefix>/<user>/<device>/<stream>``.

The prefix (default ``gazegrasp``) and the user (default ``default``) are configurable, so several users
(several rigs) share one Zenoh network without seeing each other's commands; access control can then be
written per user (``gazegrasp/alice/**``).

Key table (``P`` = prefix, ``U`` = user; message kinds from :mod:`edge.wire`):

==============================  ============  ==============  ==========================================
key                             kind          who             how
==============================  ============  ==============  ==========================================
``P/U/armband/emg``             emg           armband         put, ~10 ms chunks, BLOCK, real-time prio
``P/U/armband/clock``           clock_probe   armband         queryable: probe -> clock_reply
``P/U/glasses/gaze``            gaze          glasses         put, 100 Hz (chunks of samples)
``P/U/glasses/frame``           frame         glasses         put, 25 Hz JPEG (``--frames stream``), BLOCK
``P/U/glasses/frame_query``     frame_query   glasses         queryable: query -> frame (ring buffer)
``P/U/glasses/clock``           clock_probe   glasses         queryable: probe -> clock_reply
``P/U/fusion/fixation``         fixation      fusion          put, one per detected fixation
``P/U/fusion/grasp``            grasp         fusion          put, every 10 ms, real-time prio
``P/U/actuator/posture``        posture       actuator        put, on every posture change
``P/U/actuator/hand``           hand_feedback actuator        put, >= 50 Hz, a real hand's feedback
``P/U/protocol/cue``            cue           protocol        put, one per phase change / keyboard event
``P/U/fusion/model``            (model file)  fusion          queryable: push a model file -> answer
``P/U/fusion/segment``          segment       fusion          put, best effort, one per described fixation
``P/U/<device>/health``         health        every peer      put, 1 Hz (counters incl. rejections)
``P/U/<device>/alive``          —             every peer      liveliness token (presence)
==============================  ============  ==============  ==========================================

Wildcards for observers: ``Keys.all`` (``P/U/**``), ``Keys.alive_all`` (``P/U/*/alive``),
``Keys.health_all`` (``P/U/*/health``). Devices: ``armband``, ``glasses``, ``fusion``, ``actuator``,
``recorder``, ``monitor`` (any other chunk-safe name is allowed, e.g. a second recorder ``recorder2``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

DEVICES = ("armband", "glasses", "fusion", "actuator", "recorder", "monitor", "protocol")
STREAMS = {  # stream name -> (device that owns it, wire kind); "alive" and "health" exist for every device
    "emg": ("armband", "emg"),
    "gaze": ("glasses", "gaze"),
    "frame": ("glasses", "frame"),
    "frame_query": ("glasses", "frame_query"),
    "fixation": ("fusion", "fixation"),
    "grasp": ("fusion", "grasp"),
    "posture": ("actuator", "posture"),
    "hand": ("actuator", "hand_feedback"),
    "cue": ("protocol", "cue"),
    "segment": ("fusion", "segment"),
}

_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")


def check_chunk(value: str, what: str) -> str:
    """A key chunk must be non-empty and free of ``/ * $ ? #`` (Zenoh wildcards and separators)."""
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise ValueError(f"{what} {value!r} must be a non-empty key chunk of letters, digits, '_', '.', '-'")
    return value


@dataclass(frozen=True)
class Keys:
    """All keys of one user. ``Keys(prefix="gazegrasp", user="default")``; prefix may hold several chunks."""

    prefix: str = "gazegrasp"
    user: str = "default"

    def __post_init__(self) -> None:
        for chunk in self.prefix.split("/"):
            check_chunk(chunk, "prefix chunk")
        check_chunk(self.user, "user")

    @property
    def base(self) -> str:
        return f"{self.prefix}/{self.user}"

    def key(self, device: str, stream: str) -> str:
        return f"{self.base}/{check_chunk(device, 'device')}/{check_chunk(stream, 'stream')}"

    # device streams
    @property
    def emg(self) -> str:
        return self.key("armband", "emg")

    @property
    def gaze(self) -> str:
        return self.key("glasses", "gaze")

    @property
    def frame(self) -> str:
        return self.key("glasses", "frame")

    @property
    def frame_query(self) -> str:
        return self.key("glasses", "frame_query")

    @property
    def fixation(self) -> str:
        return self.key("fusion", "fixation")

    @property
    def grasp(self) -> str:
        return self.key("fusion", "grasp")

    @property
    def posture(self) -> str:
        return self.key("actuator", "posture")

    @property
    def hand(self) -> str:
        """A real hand's feedback (joint positions, currents, touch) as the actuator reads it."""
        return self.key("actuator", "hand")

    @property
    def cue(self) -> str:
        return self.key("protocol", "cue")

    @property
    def model(self) -> str:
        """The fusion peer's model queryable (push a model file, get accepted/refused)."""
        return self.key("fusion", "model")

    @property
    def segment(self) -> str:
        """The fusion peer's segmentation results (contour and patch box per described fixation)."""
        return self.key("fusion", "segment")

    def clock(self, device: str) -> str:
        """Clock-probe queryable of a device (``armband`` or ``glasses``)."""
        return self.key(device, "clock")

    def health(self, device: str) -> str:
        return self.key(device, "health")

    def alive(self, device: str) -> str:
        """Liveliness token key of a device."""
        return self.key(device, "alive")

    # wildcards
    @property
    def all(self) -> str:
        return f"{self.base}/**"

    @property
    def alive_all(self) -> str:
        return f"{self.base}/*/alive"

    @property
    def health_all(self) -> str:
        return f"{self.base}/*/health"

    def parse(self, key: str) -> tuple[str, str]:
        """``(device, stream)`` of a concrete key of this user; ValueError if it is not one."""
        head = self.base + "/"
        rest = str(key)[len(head):] if str(key).startswith(head) else None
        parts = rest.split("/") if rest else []
        if len(parts) != 2 or not all(_CHUNK.match(p) for p in parts):
            raise ValueError(f"{key!r} is not a <prefix>/<user>/<device>/<stream> key of {self.base!r}")
        return parts[0], parts[1]

    def table(self) -> list[tuple[str, str, str]]:
        """(key, wire kind, owning device) for every data stream, plus health/alive patterns."""
        rows = [(self.key(dev, s), kind, dev) for s, (dev, kind) in STREAMS.items()]
        rows += [(self.clock(d), "clock_probe", d) for d in ("armband", "glasses")]
        rows += [(f"{self.base}/<device>/health", "health", "every peer"),
                 (f"{self.base}/<device>/alive", "liveliness", "every peer")]
        return rows
