"""Zenoh access-control rules for one user's deployment (pure: dicts in, dicts out; no Zenoh import).

Every device authenticates with a certificate whose common name encodes user and device
(:func:`common_name`: ``gazegrasp:<user>:<device>``, ``:`` cannot occur in a key chunk so the name parses
back unambiguously). :func:`acl_config` turns a deployment (device name -> role) into the ``access_control``
section of a Zenoh 1.x config. The same section goes into the router's and every peer's config, so a rule
holds on every link whatever the topology (peers linked directly by gossip, or all through the router).

Model (checked by experiment on eclipse-zenoh 1.10.2 over loopback, see ``tests/test_access_control.py``):

- ``default_permission: deny``; only explicit ``allow`` rules, one set per device, matched by certificate
  common name. A connection whose name is in no subject can do nothing at all.
- A Zenoh node checks *ingress* messages against the subject of the sender and *egress* messages against
  the subject of the receiver. So a device gets: ``put``/``delete`` ingress on what it publishes,
  ``put``/``delete`` egress on what it may read, ``declare_subscriber`` ingress on what it may read,
  ``declare_queryable`` ingress, ``reply`` ingress and ``query`` egress on what it serves, ``query``
  ingress and ``reply`` egress on what it may query, and ``liveliness_token`` ingress on its own presence
  key. Being *told* about others' subscribers, queryables, tokens (egress declarations) is allowed on the
  user's whole key space, so publishers learn about every legitimate reader.
- Zenoh matches a rule only when the message's key expression is *included in* the rule's: a subscriber on
  a wildcard broader than its allowed keys is denied, silently (subscribe to exact keys, or to
  ``Keys.all`` as observers do).
- The router is trusted infrastructure (it enforces the rules on what it forwards): full rights in the
  user's key space.

Roles (:data:`ROLE_NAMES`) and what they may do, in terms of :class:`edge.keys.Keys`:

==========  ============================  =======================  =============================  ==========
role        publishes                     subscribes               serves (queryable)             queries
==========  ============================  =======================  =============================  ==========
armband     emg, own health               —                        own clock                      —
glasses     gaze, frame, own health       —                        frame_query, own clock         —
fusion      fixation, grasp, own health   emg, gaze, frame,        own clock, model               frame_query,
                                          health of all, posture                                  device clocks
actuator    posture, own health           grasp                    —                              fusion clock
recorder    own health                    everything of the user   —                              clocks
monitor     own health                    everything of the user   —                              clocks
protocol    cue, own health               —                        own clock                      —
admin       own health                    health of all            —                              fusion model
router      everything of the user        everything               everything                     everything
==========  ============================  =======================  =============================  ==========

Only the ``admin`` role may push a model to the fusion peer (``gazegrasp push-model``): the fusion peer's model
queryable answers nobody else (a denied push gets no answer). Keep the admin certificate on the machine that
trains models, not on the devices.

Publishing is tied to the *role's* key (``fusion/grasp``), not to the device's name, so a second recorder
``recorder2`` gets the recorder role but no right to publish as the fusion peer.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

from edge.keys import Keys, check_chunk

ROLE_NAMES = ("router", "armband", "glasses", "fusion", "actuator", "recorder", "monitor", "protocol", "admin")
CN_PREFIX = "gazegrasp"


def common_name(user: str, device: str, generation: int = 0) -> str:
    """Certificate common name of ``device`` of ``user``: ``gazegrasp:<user>:<device>``, and for a device
    re-issued after a revocation ``gazegrasp:<user>:<device>:g<generation>`` (the rules name only the
    current generation, so the lost certificate matches no subject)."""
    base = f"{CN_PREFIX}:{check_chunk(user, 'user')}:{check_chunk(device, 'device')}"
    return base if generation == 0 else f"{base}:g{int(generation)}"


def parse_common_name(cn: str) -> tuple[str, str]:
    """``(user, device)`` of a common name made by :func:`common_name` (any generation); ValueError otherwise."""
    parts = str(cn).split(":")
    if not (len(parts) == 3 or (len(parts) == 4 and re.fullmatch(r"g[1-9]\d*", parts[3]))) or parts[0] != CN_PREFIX:
        raise ValueError(f"{cn!r} is not a gazegrasp device name 'gazegrasp:<user>:<device>[:g<n>]'")
    return check_chunk(parts[1], "user"), check_chunk(parts[2], "device")


def name_generation(cn: str) -> int:
    """The generation of a common name made by :func:`common_name` (0 for a first issue)."""
    parse_common_name(cn)
    parts = str(cn).split(":")
    return int(parts[3][1:]) if len(parts) == 4 else 0


def same_device(cn: str, other: str) -> bool:
    """True if both common names name the same user's same device (whatever their generations)."""
    try:
        return parse_common_name(cn) == parse_common_name(other)
    except ValueError:
        return False


def role_of(device: str) -> str:
    """Default role of a device name: the name itself, or the name minus trailing digits (``recorder2``)."""
    base = re.sub(r"\d+$", "", device)
    for name in (device, base):
        if name in ROLE_NAMES:
            return name
    raise ValueError(f"device {device!r} has no default role; give one of {ROLE_NAMES} (e.g. 'name:monitor')")


@dataclass(frozen=True)
class Capabilities:
    """Key expressions one device may use, by verb (see the module table)."""

    publishes: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()
    queries: tuple[str, ...] = ()
    presence: tuple[str, ...] = ()


def capabilities(keys: Keys, device: str, role: str) -> Capabilities:
    """What ``device`` (acting as ``role``) may do in ``keys``' user space."""
    own = (keys.health(device),)
    alive = (keys.alive(device),)
    clocks = (keys.clock("armband"), keys.clock("glasses"), keys.clock("fusion"))
    if role == "armband":
        return Capabilities((keys.emg, *own), (), (keys.clock(device),), (), alive)
    if role == "glasses":
        return Capabilities((keys.gaze, keys.frame, *own), (), (keys.frame_query, keys.clock(device)), (), alive)
    if role == "fusion":
        reads = (keys.emg, keys.gaze, keys.frame, keys.health_all, keys.posture)
        return Capabilities((keys.fixation, keys.grasp, *own), reads, (keys.clock(device), keys.model),
                            (keys.frame_query, *clocks[:2]), alive)
    if role == "actuator":  # probes the fusion clock to reject old commands
        return Capabilities((keys.posture, *own), (keys.grasp,), (), (keys.clock("fusion"),), alive)
    if role == "protocol":
        return Capabilities((keys.cue, *own), (), (keys.clock(device),), (), alive)
    if role == "admin":
        return Capabilities(own, (keys.health_all,), (), (keys.model,), alive)
    if role in ("recorder", "monitor"):
        return Capabilities(own, (keys.all,), (), clocks, alive)
    if role == "router":
        return Capabilities((keys.all,), (keys.all,), (keys.all,), (keys.all,), (keys.all,))
    raise ValueError(f"unknown role {role!r}; expected one of {ROLE_NAMES}")


def _rules_for(device: str, caps: Capabilities, everything: str) -> list[dict]:
    """Allow rules of one device; ids are ``<device>/<what>``."""
    table = [
        ("publish", ["put", "delete"], "ingress", caps.publishes),
        ("read", ["put", "delete"], "egress", caps.subscribes),
        ("subscribe", ["declare_subscriber"], "ingress", caps.subscribes),
        ("serve", ["declare_queryable", "reply"], "ingress", caps.serves),
        ("be-queried", ["query"], "egress", caps.serves),
        ("query", ["query"], "ingress", caps.queries),
        ("get-replies", ["reply"], "egress", caps.queries),
        ("presence", ["liveliness_token"], "ingress", caps.presence),
        # Being told who subscribes/serves/is present, and watching presence: anywhere in the user space.
        ("learn", ["declare_subscriber", "declare_queryable", "liveliness_token"], "egress", (everything,)),
        ("watch", ["declare_liveliness_subscriber", "liveliness_query"], "ingress", (everything,)),
        ("watch-out", ["declare_liveliness_subscriber", "liveliness_query"], "egress", (everything,)),
    ]
    return [{"id": f"{device}/{what}", "permission": "allow", "flows": [flow], "messages": list(messages),
             "key_exprs": list(key_exprs)}
            for what, messages, flow, key_exprs in table if key_exprs]


def acl_config(keys: Keys, devices: Mapping[str, str], *, names: Mapping[str, str] | None = None,
               id_prefix: str = "") -> dict:
    """The ``access_control`` config section for ``devices`` (device name -> role) of ``keys.user``.

    Deny by default; each device's certificate common name (:func:`common_name`, or ``names[device]``: a
    router shared with other users carries its own user's name) is one subject with its own rules.
    ``id_prefix`` is prepended to every rule, subject and policy id (sections of several users merged into
    one router config, :func:`merge_acl`). Raises ValueError on an unknown role or an invalid device name.
    """
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []
    names = names or {}
    for device, role in devices.items():
        device_rules = _rules_for(f"{id_prefix}{device}", capabilities(keys, device, role), keys.all)
        rules += device_rules
        sid = f"{id_prefix}{device}"
        subjects.append({"id": sid, "cert_common_names": [names.get(device) or common_name(keys.user, device)]})
        policies.append({"id": sid, "rules": [r["id"] for r in device_rules], "subjects": [sid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def merge_acl(sections: list[dict]) -> dict:
    """One ``access_control`` section from several users' (ids made unique with ``acl_config(id_prefix=)``).

    Each user's rules only name that user's key space, so merging keeps users apart: a certificate name is
    allowed exactly what its own user's section allows it."""
    merged: dict = {"enabled": True, "default_permission": "deny", "rules": [], "subjects": [], "policies": []}
    for section in sections:
        for part in ("rules", "subjects", "policies"):
            merged[part] += section[part]
    for part in ("rules", "subjects", "policies"):
        ids = [x["id"] for x in merged[part]]
        if len(ids) != len(set(ids)):
            raise ValueError(f"merged access {part} have duplicate ids: give each user's section its own id_prefix")
    return merged


def parse_devices(specs: list[str] | tuple[str, ...]) -> dict[str, str]:
    """``["router", "armband", "rec2:recorder"]`` -> ``{device: role}`` (role defaults by :func:`role_of`)."""
    out: dict[str, str] = {}
    for spec in specs:
        name, _, role = spec.partition(":")
        check_chunk(name, "device")
        role = role or role_of(name)
        if role not in ROLE_NAMES:
            raise ValueError(f"device {name!r}: unknown role {role!r}; expected one of {ROLE_NAMES}")
        if name in out:
            raise ValueError(f"device {name!r} given twice")
        out[name] = role
    return out
