"""Grasps, objects and the acquisition protocol of the paper (Gigli et al. 2018, Table I; MeganePro MDS1).

Grasp ids follow MeganePro: 0 rest, 1 medium wrap ... 10 prismatic four fingers. Object id 0 means
"no object" (rest); the others are the objects of the paper's table, in order of first appearance.
"""

from __future__ import annotations

from dataclasses import dataclass

GRASPS: tuple[str, ...] = (
    "rest",
    "medium_wrap",
    "lateral",
    "parallel_extension",
    "tripod",
    "power_sphere",
    "precision_disk",
    "prismatic_pinch",
    "index_finger_extension",
    "adducted_thumb",
    "prismatic_four_fingers",
)

OBJECTS: tuple[str, ...] = (
    "none",
    "bottle",
    "can",
    "door_handle",
    "cup",
    "key",
    "pencil_case",
    "jacket",
    "plate",
    "book",
    "drawer",
    "ball",
    "light_bulb",
    "jam_jar",
    "clothespin",
    "remote_control",
    "knife",
    "fork",
    "screwdriver",
    "wrench",
)

SEATED, STANDING = 0, 1
STATIC, FUNCTIONAL = 0, 1
POSITIONS: tuple[str, ...] = ("seated", "standing")
DYNAMICS: tuple[str, ...] = ("static", "functional")


def grasp_id(name: str) -> int:
    return GRASPS.index(name)


def object_id(name: str) -> int:
    return OBJECTS.index(name)


@dataclass(frozen=True)
class Task:
    """One movement of the protocol, performed for 4 repetitions."""

    grasp: int
    object: int
    dynamic: int  # STATIC or FUNCTIONAL
    position: int  # SEATED or STANDING
    description: str


# (grasp, static objects, [(functional object, task description)], position of the functional tasks)
_TABLE: tuple[tuple[str, tuple[str, ...], tuple[tuple[str, str], ...], int], ...] = (
    ("medium_wrap", ("bottle", "can", "door_handle"),
     (("can", "Drink from the Can"), ("door_handle", "Open and close the Door Handle")), STANDING),
    ("lateral", ("cup", "key", "pencil_case"),
     (("key", "Turn the Key in the lock"), ("jacket", "Open and close the Jacket")), STANDING),
    ("parallel_extension", ("plate", "book", "drawer"), (("plate", "Lift the Plate"),), STANDING),
    ("tripod", ("bottle", "cup", "drawer"),
     (("bottle", "Open and close the cap of the Bottle"), ("drawer", "Open and close the Drawer")), STANDING),
    ("power_sphere", ("ball", "light_bulb", "key"), (("ball", "Move the Ball to the right and back"),), STANDING),
    ("precision_disk", ("jam_jar", "light_bulb", "ball"),
     (("jam_jar", "Open and close the lid of Jam Jar"), ("light_bulb", "Screw and unscrew the Light Bulb")),
     SEATED),
    ("prismatic_pinch", ("clothespin", "key", "can"), (("clothespin", "Squeeze the Clothespin"),), SEATED),
    ("index_finger_extension", ("remote_control", "knife", "fork"),
     (("remote_control", "Press a button on the Remote Control"), ("knife", "Cut bread with the Knife")), SEATED),
    ("adducted_thumb", ("screwdriver", "remote_control", "wrench"), (("screwdriver", "Turn the Screwdriver"),), SEATED),
    ("prismatic_four_fingers", ("knife", "fork", "wrench"),
     (("fork", "Move the Fork to the right and back"),), SEATED),
)


def protocol_tasks() -> tuple[Task, ...]:
    """All tasks of the protocol: every static grasp-object pair seated and standing, then the functional tasks.

    10 grasps x 3 objects x 2 positions = 60 static tasks, plus 15 functional tasks; with 4 repetitions
    each that is 300 movements (about 40 minutes at 8 s per repetition).
    """
    tasks: list[Task] = []
    for position in (SEATED, STANDING):
        for grasp, objects, _, _ in _TABLE:
            for obj in objects:
                tasks.append(Task(grasp_id(grasp), object_id(obj), STATIC, position,
                                  f"Take the {obj.replace('_', ' ')} while {POSITIONS[position]}"))
    for grasp, _, functional, position in _TABLE:
        for obj, description in functional:
            tasks.append(Task(grasp_id(grasp), object_id(obj), FUNCTIONAL, position,
                              f"{description} while {POSITIONS[position]}"))
    return tuple(tasks)
