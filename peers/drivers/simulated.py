"""The default hand: :class:`peers.actuator.SimulatedHand` logs each posture change (no hardware, no map)."""

from __future__ import annotations

from typing import Any

from peers.drivers import Option

KIND = "hand"
NAME = "simulated"
SUMMARY = "logs posture changes as JSON lines on stderr (the default when --driver is not given)"
EXTRA = None
OPTIONS = {"log_path": Option(None, "also append the JSON lines to this file")}


def create(log_path: str | None = None, grasp_map: Any = None, safe_grasp: Any = None):
    # imported here, not at the top: keeps start-up fast
    from peers.actuator import SimulatedHand

    return SimulatedHand(log_path)
