"""Writes tests/data/ability_hand_vectors.json: reference bytes and parses from the vendor's Python wrapper.

Not a test and not a dependency: run it once, in a separate virtual environment with the vendor's package
(``pip install ability-hand==0.2.2``) and from a scratch directory (the wrapper writes ``config.py`` into the
working directory when imported)::

    cd "$(mktemp -d)" && /path/to/venv/bin/python /path/to/gazegrasp/tests/ability_hand_vectors.py OUT.json

The vectors: command frames from ``ah_wrapper.ah_api`` (position, velocity, current, grip, misc; several reply
variants and addresses), ``ppp_stuff`` of payloads full of flag and escape bytes, and a byte stream of stuffed
replies (all three variants, random contents) with what the wrapper's ``PPPUnstuff`` + ``parse_packet`` made of
it. tests/test_ability_hand.py checks edge.ability_hand against them.
"""

import json
import random
import sys

from ah_wrapper import ah_api, ah_parser
from ah_wrapper.functions import compute_chksum
from ah_wrapper.ppp_stuffing import PPPUnstuff, ppp_stuff

rng = random.Random(26)
out = {"package": "ability-hand 0.2.2", "commands": [], "stuffing": [], "replies": {}}

for _ in range(12):
    variant, addr = rng.randint(0, 2), rng.choice([0x50, 0x7E, 0x7D, 0x01, 0xFF])
    pos = [round(rng.uniform(-160, 160), 3) for _ in range(6)]
    vel = [round(rng.uniform(-2900, 2900), 3) for _ in range(6)]
    cur = [round(rng.uniform(-50, 50), 4) for _ in range(6)]
    out["commands"].append({"kind": "position", "variant": variant, "address": addr, "values": pos,
                            "bytes": bytes(ah_api.create_pos_msg(variant, pos, addr)).hex()})
    out["commands"].append({"kind": "velocity", "variant": variant, "address": addr, "values": vel,
                            "bytes": bytes(ah_api.create_vel_msg(variant, vel, addr)).hex()})
    out["commands"].append({"kind": "current", "variant": variant, "address": addr, "values": cur,
                            "bytes": bytes(ah_api.create_torque_msg(variant, cur, addr)).hex()})
for grip, speed in [(0, 255), (1, 200), (0x1D, 0x7E), (0x7D, 1), (0x20, 0)]:
    out["commands"].append({"kind": "grip", "grip": grip, "speed": speed, "address": 0x50,
                            "bytes": bytes(ah_api.create_grip_msg(grip, speed, 0x50)).hex()})
for header in (0xA0, 0xA1, 0xA2, 0x7C):
    out["commands"].append({"kind": "misc", "header": header, "address": 0x50,
                            "bytes": bytes(ah_api.create_misc_msg(header, 0x50)).hex()})

for _ in range(20):
    payload = bytearray(rng.choice([0x7E, 0x7D, 0x5E, 0x5D, 0x20, rng.randint(0, 255)])
                        for _ in range(rng.randint(1, 40)))
    out["stuffing"].append({"payload": bytes(payload).hex(), "stuffed": bytes(ppp_stuff(bytearray(payload))).hex()})

stream = bytearray()
frames = []
for i in range(30):
    variant = i % 3
    body = bytearray([0x10 + variant])
    body += bytes(rng.randint(0, 255) for _ in range(24 if variant < 2 else 36))
    if variant < 2:
        body += bytes(rng.randint(0, 255) for _ in range(45))
    body.append(rng.choice([0, 0, 1, 0x21, 0x3F]))
    body.append(compute_chksum(body))
    frames.append(bytes(body).hex())
    stream += ppp_stuff(bytearray(body))
unstuffer, parsed = PPPUnstuff(), []
for b in stream:
    frame = unstuffer.unstuff_byte(b)
    if frame:
        p = ah_parser.parse_packet(byte_array=frame)
        parsed.append(None if p is None or not p.valid else
                      {"type": type(p).__name__, "pos": p.pos, "cur": p.cur, "vel": p.vel, "fsr": p.fsr,
                       "hot_cold": p.hot_cold})
out["replies"] = {"stream": bytes(stream).hex(), "frames": frames, "parsed": parsed}
with open(sys.argv[1], "w") as f:
    json.dump(out, f, indent=0)
print(f"{len(out['commands'])} commands, {len(out['stuffing'])} stuffings, {len(parsed)} replies -> {sys.argv[1]}")
