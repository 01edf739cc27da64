"""Grasp map: which motion of a real hand each grasp name of the model stands for (a TOML file; pure).

A map names, for every grasp the classifier can emit (the MeganePro taxonomy of :mod:`edge.taxonomy` and any
class names a trained model carries), either a **built-in grip** of the hand (the hand's own motion sequence,
started by one command) or **joint targets** (one angle per joint) with a speed. The file::

    version = 1                  # format of this file
    hand = "ability-hand"        # the hand the map is written for (its grips and joint ranges)

    [grasps.lateral]
    grip = "key"                 # a built-in grip by name (or by its id, an integer)
    speed = 200                  # grip speed byte 1..255 (the hand's scale: 1 = 2 s finger period, 254 = 0.29 s,
                                 # 255 = 0.2 s; 0, "stop", is refused)

    [grasps.power_sphere]
    joints = [55, 55, 55, 55, 45, -60]  # degrees: index, middle, ring, pinky, thumb flexor, thumb rotator
    speed = 150                  # joint speed, degrees per second (how fast the targets are approached)

Every entry is checked against the hand's description (:data:`HANDS`): an unknown grip name or id, a joint
list of the wrong length, an angle outside its joint's range, a speed outside its range, an unknown key in an
entry or at the top level: each is a :class:`GraspMapError` naming the file, the grasp and the field.
:meth:`GraspMap.require` refuses a set of grasp names with no entry (the actuator calls it at start for the
taxonomy and the model's class names).

The PSYONIC Ability Hand (:data:`ABILITY_HAND`): grips of the interface control document (ICD v1.8, section
2.2 "Grip Control Mode", ids 0x00..0x20; "user" grips do nothing until set up in the vendor's app), joints
index, middle, ring, pinky, thumb flexor in 0..100 degrees and thumb rotator in -100..0 degrees (the vendor's
URDF limits, +-1.74 rad; the rotator moves to negative angles), joint speed 1..3000 deg/s (the velocity
scaling's full range).

``parse_grasp_map(text, source) -> GraspMap`` (pure), ``load_grasp_map(path)``, ``default_grasp_map(hand)``
(the map shipped as package data in ``edge/grasp_maps/``). ``GraspMap.resolve(name) -> GripTarget |
JointTarget``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from importlib import resources
from typing import Any

MAP_VERSION = 1


class GraspMapError(ValueError):
    """A grasp map is unreadable or invalid, or lacks a grasp (the message names the file, grasp and field)."""


@dataclass(frozen=True)
class HandSpec:
    """What a map is checked against: the hand's joints (names, ranges in degrees), grips and speed ranges."""

    name: str
    joints: tuple[str, ...]
    joint_ranges: tuple[tuple[float, float], ...]  # (low, high) degrees per joint
    grips: Mapping[str, int]  # grip name -> grip id
    grip_speed: tuple[int, int] = (1, 255)
    joint_speed: tuple[float, float] = (1.0, 3000.0)  # deg/s

    def grip_name(self, grip: int) -> str:
        return next((n for n, g in self.grips.items() if g == grip), f"grip {grip}")


_ABILITY_GRIPS = {
    "open": 0x00, "power": 0x01, "key": 0x02, "pinch": 0x03, "tripod_open": 0x04, "sign_of_the_horns": 0x05,
    "cylinder": 0x06, "mouse": 0x07, "power_key_switch": 0x08, "point": 0x09, "rude_point": 0x0A, "hook": 0x0B,
    "relax": 0x0C, "sleeve": 0x0D, "peace": 0x0E, "tripod_closed": 0x0F, "hangloose": 0x10, "handshake": 0x11,
    "fixed_pinch": 0x12, "user_7": 0x13, "user_8": 0x14, "user_9": 0x15, "user_10": 0x16, "user_11": 0x17,
    "trigger": 0x18, "user_12": 0x19, "user_13": 0x1A, "user_14": 0x1B, "user_15": 0x1C, "user_16": 0x1D,
    "user_17": 0x1E, "user_18": 0x1F, "finger_wave": 0x20,
}

ABILITY_HAND = HandSpec(
    name="ability-hand",
    joints=("index", "middle", "ring", "pinky", "thumb_flexor", "thumb_rotator"),
    joint_ranges=((0.0, 100.0),) * 5 + ((-100.0, 0.0),),
    grips=_ABILITY_GRIPS,
)

HANDS: dict[str, HandSpec] = {ABILITY_HAND.name: ABILITY_HAND}


@dataclass(frozen=True)
class GripTarget:
    """A built-in grip of the hand: its id and the grip speed byte (1..255)."""

    grip: int
    speed: int
    grip_name: str = ""


@dataclass(frozen=True)
class JointTarget:
    """Joint targets in degrees (one per joint, the hand's joint order) approached at ``speed`` deg/s."""

    degrees: tuple[float, ...]
    speed: float


Target = GripTarget | JointTarget


@dataclass(frozen=True)
class GraspMap:
    hand: HandSpec
    entries: Mapping[str, Target]
    source: str = "<map>"

    def resolve(self, name: str) -> Target:
        """The motion for grasp ``name`` (GraspMapError if the map has no entry for it)."""
        try:
            return self.entries[name]
        except KeyError:
            raise GraspMapError(f"grasp map {self.source}: no entry for grasp {name!r}") from None

    def missing(self, names: Iterable[str]) -> list[str]:
        """The names among ``names`` that the map has no entry for (in the order given, once each)."""
        out: list[str] = []
        for n in names:
            if n not in self.entries and n not in out:
                out.append(n)
        return out

    def require(self, names: Iterable[str], what: str = "the model") -> None:
        """Refuse (GraspMapError naming them) any of ``names`` the map has no entry for."""
        missing = self.missing(names)
        if missing:
            raise GraspMapError(f"grasp map {self.source} has no entry for grasp{'s' if len(missing) > 1 else ''} "
                                f"{', '.join(repr(m) for m in missing)} of {what}")


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise GraspMapError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _entry(hand: HandSpec, name: str, raw: Any, where: str) -> Target:
    if not isinstance(raw, dict):
        raise GraspMapError(f"{where}: expected a table (grip = ... or joints = [...], speed = ...)")
    unknown = sorted(set(raw) - {"grip", "joints", "speed"})
    if unknown:
        raise GraspMapError(f"{where}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} "
                            "(an entry has grip or joints, and speed)")
    if ("grip" in raw) == ("joints" in raw):
        raise GraspMapError(f"{where}: give exactly one of grip (a built-in grip) or joints (joint targets)")
    if "speed" not in raw:
        raise GraspMapError(f"{where}: speed is missing")
    if "grip" in raw:
        grip = raw["grip"]
        if isinstance(grip, str):
            if grip not in hand.grips:
                raise GraspMapError(f"{where}: unknown grip {grip!r} of the {hand.name} "
                                    f"(one of: {', '.join(hand.grips)})")
            grip_id = hand.grips[grip]
        elif isinstance(grip, int) and not isinstance(grip, bool):
            if grip not in hand.grips.values():
                ids = sorted(hand.grips.values())
                raise GraspMapError(f"{where}: unknown grip id {grip} of the {hand.name} (ids {ids[0]}..{ids[-1]})")
            grip_id = grip
        else:
            raise GraspMapError(f"{where}: grip must be a grip name or id, got {grip!r}")
        speed = raw["speed"]
        lo, hi = hand.grip_speed
        if isinstance(speed, bool) or not isinstance(speed, int) or not lo <= speed <= hi:
            raise GraspMapError(f"{where}: grip speed must be an integer {lo}..{hi}, got {speed!r}")
        return GripTarget(grip_id, speed, hand.grip_name(grip_id))
    joints = raw["joints"]
    if not isinstance(joints, list) or len(joints) != len(hand.joints):
        raise GraspMapError(f"{where}: joints must be a list of {len(hand.joints)} angles in degrees "
                            f"({', '.join(hand.joints)})")
    degrees = []
    for joint, (lo, hi), value in zip(hand.joints, hand.joint_ranges, joints, strict=True):
        deg = _number(value, f"{where}: joint {joint}")
        if not lo <= deg <= hi:
            raise GraspMapError(f"{where}: joint {joint} target {deg:g} deg out of range [{lo:g}, {hi:g}]")
        degrees.append(deg)
    speed = _number(raw["speed"], f"{where}: speed")
    lo, hi = hand.joint_speed
    if not lo <= speed <= hi:
        raise GraspMapError(f"{where}: joint speed {speed:g} deg/s out of range [{lo:g}, {hi:g}]")
    return JointTarget(tuple(degrees), speed)


def _toml():
    try:
        # imported here, not at the top: tomllib is Python >= 3.11, tomli the optional extra for 3.10
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: the backport, same API (the `hand` extra brings it)
        try:
            # imported here, not at the top: tomllib is Python >= 3.11, tomli the optional extra for 3.10
            import tomli as tomllib  # type: ignore[no-redef]
        except ModuleNotFoundError:
            raise GraspMapError("reading a grasp map on Python 3.10 needs tomli: pip install 'gazegrasp[hand]'") \
                from None
    return tomllib


def parse_grasp_map(text: str, source: str = "<map>", hand: str | None = None) -> GraspMap:
    """Parse and validate a map's TOML text (``hand``: the hand it must be written for, if given)."""
    tomllib = _toml()
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise GraspMapError(f"grasp map {source}: not valid TOML ({exc})") from None
    unknown = sorted(set(doc) - {"version", "hand", "grasps"})
    if unknown:
        raise GraspMapError(f"grasp map {source}: unknown top-level key{'s' if len(unknown) > 1 else ''} "
                            f"{', '.join(unknown)} (expected version, hand, [grasps.NAME] tables)")
    if doc.get("version") != MAP_VERSION:
        raise GraspMapError(f"grasp map {source}: version must be {MAP_VERSION}, got {doc.get('version')!r}")
    hand_name = doc.get("hand")
    if hand_name not in HANDS:
        raise GraspMapError(f"grasp map {source}: hand must be one of {', '.join(HANDS)}, got {hand_name!r}")
    if hand is not None and hand_name != hand:
        raise GraspMapError(f"grasp map {source} is written for the {hand_name}, not the {hand}")
    spec = HANDS[hand_name]
    grasps = doc.get("grasps")
    if not isinstance(grasps, dict) or not grasps:
        raise GraspMapError(f"grasp map {source}: no [grasps.NAME] entries")
    entries = {name: _entry(spec, name, raw, f"grasp map {source}: grasp {name!r}") for name, raw in grasps.items()}
    return GraspMap(spec, entries, source)


def load_grasp_map(path: str | os.PathLike, hand: str | None = None) -> GraspMap:
    """Read and validate a map file (GraspMapError naming the file if it is missing or unreadable)."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        raise GraspMapError(f"grasp map {path}: no such file") from None
    except OSError as exc:
        raise GraspMapError(f"grasp map {path}: cannot read ({exc.strerror})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise GraspMapError(f"grasp map {path}: not UTF-8 text") from None
    return parse_grasp_map(text, str(path), hand)


def default_map_text(hand: str = ABILITY_HAND.name) -> str:
    """The TOML text of the map shipped with the package for ``hand``."""
    name = hand.replace("-", "_") + ".toml"
    return resources.files("edge").joinpath("grasp_maps", name).read_text(encoding="utf-8")


def default_grasp_map(hand: str = ABILITY_HAND.name) -> GraspMap:
    """The map shipped with the package for ``hand`` (covers every grasp of :mod:`edge.taxonomy`)."""
    return parse_grasp_map(default_map_text(hand), f"(default map for the {hand})", hand)
