"""Synthetic first-person scene: a table with the paper's objects, rendered on demand, with exact object masks.

Geometry. Everything is placed in *reference pixels* of the neutral camera view, ``REF_SIZE`` = 1920 x 1080
(the Tobii Pro Glasses 2 scene camera: Full HD, 90 deg diagonal field of view, 25 Hz). A frame is rendered at
any (width, height) by scaling the reference. Normalized image coordinates (gaze) are reference pixels divided
by ``REF_SIZE``: [0, 1]^2, origin top-left, x right, y down.

Rendering. Per table layout (one per task block: the target object plus at least four others) a static
*canvas* is drawn once per output size and cached: table with wood grain and clutter (paper sheets, stains,
a laptop showing the cue), wall, and the object sprites with soft shadows, plus a label map (uint8 object id
per pixel, 0 = no object). A canvas covers the neutral view plus ``MARGIN`` reference pixels on each side.
Per frame, head motion is one ``cv2.warpAffine`` of the canvas (rotation, scale, translation), then a
per-channel lighting gain (one ``cv2.LUT``) and pre-computed sensor noise. Masks are the label map through
the same warp (nearest neighbour), so they are exact for every frame. Gaze generation maps world points with
the same transform (:meth:`SceneDescription.world_to_norm`), so a gaze sample on an object lands on it.

Object appearance (shape, colour, texture) depends only on the object id: the same physical objects for every
subject and repetition. Table clutter, layouts, head motion and lighting depend on the scene seed.

Head motion (physiological choice: small, slow head movements of a seated/standing person looking at a
table): per axis a sum of 4 sinusoids at 0.05-0.6 Hz, x 13 reference px RMS (0.7 deg), y 10 px RMS, roll
0.3 deg RMS, scale 0.5 % RMS; standing blocks see the table from farther (scale 0.9, shifted 40 px down).
Lighting: slow gain (up to +-8 %, 0.01-0.08 Hz) and colour temperature (+-3 % per channel); sensor noise
sigma ~2 grey levels.
"""

from __future__ import annotations

import functools
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from edge.recording import RecordingError
from edge.taxonomy import OBJECTS

REF_SIZE = (1920, 1080)
MARGIN = 300  # reference px drawn around the neutral view (head motion never shows the canvas border)
TABLE_TOP_Y = 330.0  # reference y of the table's far edge in the neutral view
CUE_REGION = (1430.0, 360.0, 1840.0, 610.0)  # laptop area (x0, y0, x1, y1): no objects are placed there
_CANVAS_CACHE_SIZE = 4

# --------------------------------------------------------------------------------------------------------------
# Object appearance: primitives in local reference px (object centre at 0, 0), drawn after rotation.
# ("poly", points, rgb) | ("ellipse", (cx, cy), (ax, ay), angle_deg, rgb) | ("ring", (cx, cy), (ax, ay), thick, rgb)
# Texture: (kind, strength) applied inside the object's mask.  Anchors: local points whose disk of radius
# ``anchor_r`` lies inside the object (gaze fixation targets).


def _rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def _rrect(x0: float, y0: float, x1: float, y1: float, r: float) -> np.ndarray:
    pts = []
    for cx, cy, a0 in ((x1 - r, y0 + r, -90), (x1 - r, y1 - r, 0), (x0 + r, y1 - r, 90), (x0 + r, y0 + r, 180)):
        for a in np.linspace(a0, a0 + 90, 6):
            pts.append((cx + r * math.cos(math.radians(a)), cy + r * math.sin(math.radians(a))))
    return np.array(pts, float)


@dataclass(frozen=True)
class ObjectStyle:
    name: str
    parts: tuple[tuple[Any, ...], ...]
    texture: tuple[str, float]
    anchors: tuple[tuple[float, float], ...]
    anchor_r: float
    radius: float  # bounding radius, reference px (placement)


def _styles() -> dict[int, ObjectStyle]:
    s: dict[str, ObjectStyle] = {}
    s["bottle"] = ObjectStyle("bottle", (
        ("poly", _rrect(-42, -60, 42, 140, 18), (40, 140, 80)),
        ("poly", _rect(-17, -120, 17, -55), (50, 160, 95)),
        ("poly", _rect(-21, -142, 21, -118), (230, 230, 235)),
        ("poly", _rect(-42, 10, 42, 70), (245, 245, 240)),
    ), ("vstripes", 0.18), ((0, -10), (0, 100)), 22, 150)
    s["can"] = ObjectStyle("can", (
        ("poly", _rect(-36, -62, 36, 62), (200, 30, 35)),
        ("ellipse", (0, -62), (36, 12), 0, (190, 190, 195)),
        ("poly", _rect(-36, -10, 36, 12), (240, 240, 240)),
    ), ("vgrad", 0.25), ((0, -35), (0, 40)), 18, 75)
    s["door_handle"] = ObjectStyle("door_handle", (
        ("poly", _rrect(-22, -85, 22, 85, 8), (120, 120, 128)),
        ("poly", _rrect(-15, -20, 175, 14, 12), (185, 185, 195)),
    ), ("hgrad", 0.3), ((0, -50), (0, 50), (90, -3)), 12, 180)
    s["cup"] = ObjectStyle("cup", (
        ("poly", np.array([[-58, -55], [58, -55], [46, 60], [-46, 60]], float), (230, 200, 40)),
        ("ring", (70, 0), (28, 34), 12, (215, 185, 35)),
        ("ellipse", (0, -55), (58, 14), 0, (120, 85, 40)),
    ), ("dots", 0.35), ((0, 0), (0, 30)), 25, 100)
    s["key"] = ObjectStyle("key", (
        ("ellipse", (-50, 0), (30, 30), 0, (190, 160, 60)),
        ("poly", _rect(-25, -8, 70, 8), (190, 160, 60)),
        ("poly", _rect(45, 8, 53, 22), (190, 160, 60)),
        ("poly", _rect(60, 8, 68, 18), (190, 160, 60)),
    ), ("noise", 0.3), ((-50, 0),), 14, 85)
    s["pencil_case"] = ObjectStyle("pencil_case", (
        ("poly", _rrect(-135, -48, 135, 48, 30), (40, 70, 175)),
        ("poly", _rect(-120, -6, 120, 4), (20, 30, 60)),
    ), ("checker", 0.22), ((-70, 25), (70, 25), (0, -25)), 16, 145)
    s["jacket"] = ObjectStyle("jacket", (
        ("poly", np.array([[-120, -150], [-40, -165], [40, -165], [120, -150], [200, -60], [150, -20],
                           [120, -60], [120, 150], [-120, 150], [-120, -60], [-150, -20], [-200, -60]], float),
         (95, 115, 60)),
        ("poly", _rect(-5, -160, 5, 150), (180, 180, 170)),
    ), ("diag", 0.3), ((-60, 40), (60, 40), (-60, -80), (60, -80)), 35, 230)
    s["plate"] = ObjectStyle("plate", (
        ("ellipse", (0, 0), (135, 95), 0, (40, 80, 170)),
        ("ellipse", (0, 0), (110, 76), 0, (240, 240, 235)),
    ), ("noise", 0.08), ((0, 0), (-50, 0), (50, 0)), 35, 140)
    s["book"] = ObjectStyle("book", (
        ("poly", _rect(-110, -145, 110, 145), (225, 120, 40)),
        ("poly", _rect(-110, -145, -88, 145), (120, 50, 20)),
        ("poly", _rect(-60, -100, 80, -55), (250, 245, 230)),
    ), ("hstripes", 0.12), ((10, 20), (10, 90)), 40, 190)
    s["drawer"] = ObjectStyle("drawer", (
        ("poly", _rect(-155, -90, 155, 90), (110, 70, 45)),
        ("poly", _rect(-140, -20, 140, 80), (140, 95, 60)),
        ("poly", _rrect(-40, 20, 40, 38, 8), (215, 215, 220)),
    ), ("grain", 0.35), ((-80, 50), (80, 50), (0, -55)), 25, 180)
    s["ball"] = ObjectStyle("ball", (
        ("ellipse", (0, 0), (72, 72), 0, (235, 90, 170)),
    ), ("rings", 0.4), ((0, 0), (-25, 15), (25, -15)), 22, 75)
    s["light_bulb"] = ObjectStyle("light_bulb", (
        ("ellipse", (0, -20), (48, 52), 0, (250, 245, 200)),
        ("poly", _rect(-20, 20, 20, 75), (150, 150, 150)),
        ("poly", _rect(-12, 75, 12, 88), (60, 60, 60)),
    ), ("radial", 0.25), ((0, -25),), 20, 95)
    s["jam_jar"] = ObjectStyle("jam_jar", (
        ("poly", _rrect(-58, -50, 58, 70, 14), (150, 25, 60)),
        ("poly", _rect(-62, -72, 62, -45), (215, 175, 50)),
        ("poly", _rect(-45, -5, 45, 35), (245, 235, 200)),
    ), ("noise", 0.25), ((0, 50), (0, -58)), 12, 95)
    s["clothespin"] = ObjectStyle("clothespin", (
        ("poly", _rrect(-78, -14, 78, 14, 6), (210, 175, 115)),
        ("poly", _rect(-5, -16, 15, 16), (90, 90, 95)),
    ), ("grain", 0.3), ((-45, 0), (45, 0)), 8, 80)
    s["remote_control"] = ObjectStyle("remote_control", (
        ("poly", _rrect(-38, -115, 38, 115, 16), (35, 35, 42)),
        ("ellipse", (0, -80), (13, 13), 0, (220, 40, 40)),
        ("ellipse", (-15, -35), (8, 8), 0, (60, 170, 220)),
        ("ellipse", (15, -35), (8, 8), 0, (60, 170, 220)),
        ("poly", _rect(-20, 10, 20, 80), (80, 80, 90)),
    ), ("noise", 0.15), ((0, 0), (0, 90), (0, -60)), 14, 120)
    s["knife"] = ObjectStyle("knife", (
        ("poly", np.array([[-30, -12], [150, -14], [175, -2], [150, 12], [-30, 12]], float), (205, 205, 212)),
        ("poly", _rrect(-140, -16, -28, 16, 8), (25, 25, 25)),
    ), ("hgrad", 0.3), ((-85, 0), (60, 0)), 9, 180)
    s["fork"] = ObjectStyle("fork", (
        ("poly", _rrect(-140, -11, 40, 11, 6), (195, 195, 205)),
        ("poly", _rrect(30, -26, 70, 26, 8), (195, 195, 205)),
        *(("poly", _rect(68, y - 4, 125, y + 4), (195, 195, 205)) for y in (-20, -7, 7, 20)),
    ), ("hgrad", 0.25), ((-80, 0), (48, 0)), 8, 150)
    s["screwdriver"] = ObjectStyle("screwdriver", (
        ("poly", _rrect(-130, -22, -10, 22, 14), (230, 185, 25)),
        ("poly", _rect(-130, -6, -10, 6), (200, 40, 30)),
        ("poly", _rect(-10, -6, 115, 6), (160, 160, 168)),
    ), ("vstripes", 0.15), ((-70, 12), (-45, -12)), 8, 140)
    s["wrench"] = ObjectStyle("wrench", (
        ("poly", _rrect(-105, -13, 105, 13, 6), (150, 155, 165)),
        ("ring", (-120, 0), (26, 26), 16, (150, 155, 165)),
        ("ring", (120, 0), (24, 24), 14, (150, 155, 165)),
    ), ("hgrad", 0.35), ((-50, 0), (50, 0)), 9, 160)
    return {OBJECTS.index(name): style for name, style in s.items()}


STYLES: dict[int, ObjectStyle] = _styles()


# --------------------------------------------------------------------------------------------------------------
# Scene description (what scene.json stores) and geometry


@dataclass(frozen=True)
class Placement:
    """An object on the table: centre (reference px), rotation (deg), scale (1 = nominal size)."""

    object: int
    x: float
    y: float
    angle: float
    scale: float

    def matrix(self) -> np.ndarray:
        """2x3 local->reference affine."""
        a = math.radians(self.angle)
        c, s = math.cos(a) * self.scale, math.sin(a) * self.scale
        return np.array([[c, -s, self.x], [s, c, self.y]])

    def anchors(self) -> np.ndarray:
        """(K, 2) fixation anchor points in reference px."""
        st = STYLES[self.object]
        pts = np.array(st.anchors, float)
        return pts @ self.matrix()[:, :2].T + self.matrix()[:, 2]

    def anchor_radius(self) -> float:
        return STYLES[self.object].anchor_r * self.scale


@dataclass(frozen=True)
class Layout:
    placements: tuple[Placement, ...]
    view_scale: float = 1.0  # block-level camera view: standing sees the table smaller and higher
    view_dy: float = 0.0  # reference px

    def objects(self) -> tuple[int, ...]:
        return tuple(p.object for p in self.placements)

    def placement(self, object_id: int) -> Placement:
        for p in self.placements:
            if p.object == object_id:
                return p
        raise KeyError(object_id)


def place_objects(rng: np.random.Generator, object_ids: list[int], view_scale: float = 1.0,
                  view_dy: float = 0.0) -> Layout:
    """Non-overlapping placement of ``object_ids`` on the table (rejection sampling, deterministic by rng).

    Large objects are placed first; if a layout cannot be completed it is restarted (objects a bit smaller).
    """
    order = sorted(object_ids, key=lambda o: -STYLES[o].radius)
    for restart in range(60):
        shrink = 1.0 - 0.01 * restart
        placed: list[Placement] = []
        for oid in order:
            st = STYLES[oid]
            for _ in range(200):
                scale = float(rng.uniform(0.9, 1.1)) * shrink
                r = st.radius * scale
                x = float(rng.uniform(100 + r * 0.6, REF_SIZE[0] - 100 - r * 0.6))
                y = float(rng.uniform(TABLE_TOP_Y + 50 + r * 0.6, REF_SIZE[1] - 50 - r * 0.8))
                x0, y0, x1, y1 = CUE_REGION
                if x0 - r < x < x1 + r and y0 - r < y < y1 + r:
                    continue
                if all(math.hypot(x - p.x, y - p.y) > 0.85 * (r + STYLES[p.object].radius * p.scale) + 10
                       for p in placed):
                    placed.append(Placement(oid, x, y, float(rng.uniform(-35, 35)), scale))
                    break
            else:
                break
        if len(placed) == len(order):
            by_id = {p.object: p for p in placed}
            return Layout(tuple(by_id[o] for o in object_ids), view_scale, view_dy)
    raise RuntimeError(f"could not place objects {[OBJECTS[o] for o in object_ids]} on the table")


@dataclass
class SceneDescription:
    """Everything the renderer needs, JSON-serializable (``scene.json``); deterministic by ``seed``."""

    seed: int
    fps: float
    n_frames: int
    t0: float
    layouts: list[Layout]
    layout_starts: np.ndarray  # (L,) time from which layouts[i] is on the table, seconds, increasing
    head: dict[str, list[float]]  # sinusoid params: ax, fx, px, ay, fy, py, ar, fr, pr, as_, fs_, ps_
    light: dict[str, list[float]]  # gain and colour sinusoids
    size: tuple[int, int] = REF_SIZE
    version: int = 1
    extra: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def random_motion(rng: np.random.Generator) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
        head: dict[str, list[float]] = {}
        for key, amp in (("x", 14.0), ("y", 10.0), ("r", 0.006), ("s", 0.005)):
            head["a" + key] = list(rng.uniform(0.3, 1.0, 4) * amp)
            head["f" + key] = list(rng.uniform(0.05, 0.6, 4))
            head["p" + key] = list(rng.uniform(0, 2 * np.pi, 4))
        light = {"ag": list(rng.uniform(0.02, 0.04, 2)), "fg": list(rng.uniform(0.01, 0.08, 2)),
                 "pg": list(rng.uniform(0, 2 * np.pi, 2)), "ac": list(rng.uniform(0.01, 0.03, 3)),
                 "fc": list(rng.uniform(0.005, 0.03, 3)), "pc": list(rng.uniform(0, 2 * np.pi, 3))}
        return head, light

    # --- time -> pose ---------------------------------------------------------------------------------------
    def layout_index(self, t: np.ndarray | float) -> np.ndarray:
        return np.clip(np.searchsorted(self.layout_starts, t, side="right") - 1, 0, len(self.layouts) - 1)

    def _sines(self, key: str, t: np.ndarray) -> np.ndarray:
        h = self.head
        a, f, p = (np.asarray(h[k + key], float) for k in ("a", "f", "p"))
        return np.sin(2 * np.pi * f * t[..., None] + p) @ a

    def pose(self, t: np.ndarray | float) -> np.ndarray:
        """(N, 2, 3) affine world(reference px)->frame(reference px) at times ``t`` (seconds)."""
        t = np.atleast_1d(np.asarray(t, float))
        li = self.layout_index(t)
        vs = np.array([lay.view_scale for lay in self.layouts])[li]
        vdy = np.array([lay.view_dy for lay in self.layouts])[li]
        rot = self._sines("r", t)
        sc = vs * (1.0 + self._sines("s", t))
        tx, ty = self._sines("x", t), self._sines("y", t) + vdy
        c, s = np.cos(rot) * sc, np.sin(rot) * sc
        cx, cy = REF_SIZE[0] / 2, REF_SIZE[1] / 2
        m = np.empty((len(t), 2, 3))
        m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] = c, -s, s, c
        m[:, 0, 2] = cx + tx - (c * cx - s * cy)
        m[:, 1, 2] = cy + ty - (s * cx + c * cy)
        return m

    def world_to_norm(self, t: np.ndarray, world: np.ndarray) -> np.ndarray:
        """Map world points (N, 2) reference px, seen at times ``t`` (N,), to normalized image coords (N, 2)."""
        m = self.pose(t)
        out = np.einsum("nij,nj->ni", m[:, :, :2], world) + m[:, :, 2]
        return out / np.array(REF_SIZE, float)

    def gain(self, t: float) -> np.ndarray:
        """(3,) per-channel lighting gain at time t."""
        lg = self.light
        g = 1.0 + float(np.sin(2 * np.pi * np.asarray(lg["fg"]) * t + np.asarray(lg["pg"])) @ np.asarray(lg["ag"]))
        col = 1.0 + np.asarray(lg["ac"]) * np.sin(2 * np.pi * np.asarray(lg["fc"]) * t + np.asarray(lg["pc"]))
        return g * col

    # --- serialization ----------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "version": self.version, "seed": self.seed, "fps": self.fps, "n_frames": self.n_frames, "t0": self.t0,
            "size": list(self.size),
            "layouts": [{"view_scale": lay.view_scale, "view_dy": lay.view_dy,
                         "objects": [[p.object, p.x, p.y, p.angle, p.scale] for p in lay.placements]}
                        for lay in self.layouts],
            "layout_starts": [float(v) for v in self.layout_starts],
            "head": self.head, "light": self.light, "extra": self.extra,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "scene.json") -> SceneDescription:
        try:
            if int(d["version"]) != 1:
                raise RecordingError(f"{source}: unsupported scene version {d['version']!r}")
            layouts = [Layout(tuple(Placement(int(o), float(x), float(y), float(a), float(s))
                                    for o, x, y, a, s in lay["objects"]),
                              float(lay["view_scale"]), float(lay["view_dy"])) for lay in d["layouts"]]
            desc = cls(int(d["seed"]), float(d["fps"]), int(d["n_frames"]), float(d["t0"]), layouts,
                       np.asarray(d["layout_starts"], float), {k: list(map(float, v)) for k, v in d["head"].items()},
                       {k: list(map(float, v)) for k, v in d["light"].items()}, tuple(d.get("size", REF_SIZE)),
                       extra=dict(d.get("extra", {})))
        except RecordingError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordingError(f"{source}: malformed scene description ({type(exc).__name__}: {exc})") from exc
        if not layouts or len(desc.layout_starts) != len(layouts):
            raise RecordingError(f"{source}: field 'layout_starts' must have one entry per layout")
        for lay in layouts:
            for p in lay.placements:
                if p.object not in STYLES:
                    raise RecordingError(f"{source}: field 'layouts' has unknown object id {p.object}")
        return desc


# --------------------------------------------------------------------------------------------------------------
# Canvas drawing


def _texture(kind: str, h: int, w: int, k: float, rng: np.random.Generator) -> np.ndarray:
    """(h, w) float32 multiplicative texture around 0 (scaled later by strength)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32) / max(k, 1e-6)
    if kind == "vstripes":
        return np.sin(xx / 9.0).astype(np.float32)
    if kind == "hstripes":
        return np.sin(yy / 7.0).astype(np.float32)
    if kind == "diag":
        return np.sign(np.sin((xx + yy) / 6.0)).astype(np.float32) * 0.7
    if kind == "checker":
        return (((xx // 14) + (yy // 14)) % 2 * 2 - 1).astype(np.float32) * 0.6
    if kind == "dots":
        return np.where((np.sin(xx / 7.0) * np.sin(yy / 7.0)) > 0.6, -1.5, 0.2).astype(np.float32)
    if kind == "rings":
        r = np.hypot(xx - xx.mean(), yy - yy.mean())
        return np.sign(np.sin(r / 11.0)).astype(np.float32) * 0.6
    if kind == "radial":
        r = np.hypot(xx - xx.mean() * 0.8, yy - yy.mean() * 0.7)
        return (0.5 - r / max(r.max(), 1.0)).astype(np.float32) * 1.5
    if kind in ("vgrad", "hgrad"):
        u = xx / max(xx.max(), 1.0) if kind == "vgrad" else yy / max(yy.max(), 1.0)
        return (np.cos(u * np.pi * 2) * 0.8).astype(np.float32)
    if kind == "grain":
        n = rng.standard_normal((max(h // 8, 2), max(w // 64, 2))).astype(np.float32)
        return cv2.resize(n, (w, h), interpolation=cv2.INTER_CUBIC) * 0.6
    n = rng.standard_normal((max(h // 3, 2), max(w // 3, 2))).astype(np.float32)
    return cv2.resize(n, (w, h), interpolation=cv2.INTER_LINEAR) * 0.7


class _Drawer:
    """Draws an object's primitives through a local->canvas affine with sub-pixel precision."""

    SHIFT = 8

    def __init__(self, p: Placement, to_canvas: np.ndarray) -> None:
        self.m = to_canvas @ np.vstack([p.matrix(), [0, 0, 1]])  # local -> canvas px
        self.angle = math.degrees(math.atan2(self.m[1, 0], self.m[0, 0]))
        self.scale = math.hypot(self.m[0, 0], self.m[1, 0])

    def _fx(self, pts: np.ndarray) -> np.ndarray:
        return np.round((pts @ self.m[:, :2].T + self.m[:, 2]) * (1 << self.SHIFT)).astype(np.int32)

    def draw(self, target: np.ndarray, part: tuple[Any, ...], colour: Any, aa: bool,
             offset: tuple[float, float] = (0.0, 0.0)) -> None:
        kind, sh = part[0], self.SHIFT
        line = cv2.LINE_AA if aa else cv2.LINE_8
        if kind == "poly":
            cv2.fillPoly(target, [self._fx(part[1] + np.asarray(offset))], colour, line, sh)
            return
        (cx, cy), (ax, ay) = part[1], part[2]
        ctr = self._fx(np.array([[cx + offset[0], cy + offset[1]]], float))[0]
        centre = (int(ctr[0]), int(ctr[1]))
        axes = (int(round(ax * self.scale * (1 << sh))), int(round(ay * self.scale * (1 << sh))))
        if kind == "ellipse":
            cv2.ellipse(target, centre, axes, self.angle + part[3], 0, 360, colour, -1, line, sh)
        else:  # ring
            thick = max(int(round(part[3] * self.scale)), 1)
            cv2.ellipse(target, centre, axes, self.angle, 0, 360, colour, thick, line, sh)


def _draw_shadow(shadow: np.ndarray, p: Placement, to_canvas: np.ndarray) -> None:
    d = _Drawer(p, to_canvas)
    for part in STYLES[p.object].parts:
        d.draw(shadow, part, 255, False, (10.0, 14.0))


def _draw_object(img: np.ndarray, lab: np.ndarray, p: Placement, to_canvas: np.ndarray, k: float) -> None:
    """Object into ``img`` (textured, outlined) and its id into the label map ``lab``."""
    st = STYLES[p.object]
    d = _Drawer(p, to_canvas)
    mask = np.zeros(lab.shape, np.uint8)
    for part in st.parts:
        d.draw(mask, part, 255, False)
        d.draw(img, part, tuple(int(c) for c in part[-1]), True)
    x0, y0, bw, bh = cv2.boundingRect(mask)  # the drawn pixels' box (what np.nonzero's extremes give)
    if bw == 0 or bh == 0:
        return
    y1, x1 = y0 + bh, x0 + bw
    # texture depends only on the object id: the same object looks the same in every scene
    tex = _texture(st.texture[0], y1 - y0, x1 - x0, k, np.random.default_rng([p.object, 3])) * st.texture[1]
    roi = img[y0:y1, x0:x1]
    inside = mask[y0:y1, x0:x1] > 0
    shaded = np.clip(roi.astype(np.float32) * (1.0 + tex[..., None]), 0, 255).astype(np.uint8)
    roi[inside] = shaded[inside]
    # dark outline: objects have clear boundaries against the table
    edge = cv2.morphologyEx(mask[y0:y1, x0:x1], cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    roi[edge & inside] = (roi[edge & inside] * 0.6).astype(np.uint8)
    lab[y0:y1, x0:x1][inside] = p.object


def render_canvas(desc: SceneDescription, layout_index: int, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Static RGB canvas and uint8 label map of one layout at output ``size`` = (width, height)."""
    w, h = size
    kx, ky = w / REF_SIZE[0], h / REF_SIZE[1]
    to_canvas = np.array([[kx, 0, MARGIN * kx], [0, ky, MARGIN * ky]])
    k = math.sqrt(kx * ky)
    img = _background(int(desc.seed), (int(w), int(h))).copy()
    ch, cw = img.shape[:2]
    lab = np.zeros((ch, cw), np.uint8)
    shadow = np.zeros((ch, cw), np.uint8)
    layout = desc.layouts[layout_index]
    for p in layout.placements:
        _draw_shadow(shadow, p, to_canvas)
    _apply_shadow(img, shadow, max(6.0 * k, 0.8))
    for p in layout.placements:
        _draw_object(img, lab, p, to_canvas, k)
    return img, lab


def _apply_shadow(img: np.ndarray, shadow: np.ndarray, sigma: float) -> None:
    """Darken ``img`` in place by up to 35 % under the blurred ``shadow`` mask (uint8 0/255).

    Only the shadows' bounding box grown by twice the blur radius is blurred and multiplied: outside it the
    blurred mask is exactly 0 and the multiplication by 1.0 leaves the pixels as they are, so the result is the
    one of blurring the whole canvas (8-bit Gaussian blur is fixed-point, the same at every position).
    """
    x, y, bw, bh = cv2.boundingRect(shadow)
    if bw == 0 or bh == 0:
        return
    ksize = int(round(sigma * 3 * 2 + 1)) | 1  # OpenCV's kernel size for 8-bit images and ksize (0, 0)
    pad = ksize + 2
    ch, cw = shadow.shape
    y0, y1, x0, x1 = max(y - pad, 0), min(y + bh + pad, ch), max(x - pad, 0), min(x + bw + pad, cw)
    shadow_f = cv2.GaussianBlur(shadow[y0:y1, x0:x1], (0, 0), sigma).astype(np.float32) * (0.35 / 255.0)
    roi = img[y0:y1, x0:x1]
    roi[:] = (roi * (1.0 - shadow_f[..., None])).astype(np.uint8)


@functools.lru_cache(maxsize=2)
def _background(seed: int, size: tuple[int, int]) -> np.ndarray:
    """The canvas without objects and shadows at output ``size``: wall, table, clutter and laptop depend only on
    the scene seed, so they are drawn once per (seed, size) and copied for every layout (read-only)."""
    w, h = size
    kx, ky = w / REF_SIZE[0], h / REF_SIZE[1]
    cw, ch = int(round((REF_SIZE[0] + 2 * MARGIN) * kx)), int(round((REF_SIZE[1] + 2 * MARGIN) * ky))
    rng = np.random.default_rng([seed, 7])  # table and clutter: same for every layout of the scene
    k = math.sqrt(kx * ky)
    img = np.empty((ch, cw, 3), np.uint8)
    top = int(round((TABLE_TOP_Y + MARGIN) * ky))
    # wall with low-frequency blotches, a door frame and a poster
    wall = rng.standard_normal((8, 12)).astype(np.float32)
    wall = cv2.resize(wall, (cw, top), interpolation=cv2.INTER_CUBIC) if top > 0 else wall[:0]
    img[:top] = np.clip(np.array([150, 160, 176], np.float32) * (1 + 0.05 * wall[..., None]), 0, 255).astype(
        np.uint8)
    # table: wood grain (stretched noise) around a warm grey-beige
    grain = rng.standard_normal((64, 10)).astype(np.float32)
    grain = cv2.resize(grain, (cw, ch - top), interpolation=cv2.INTER_CUBIC)
    fine = cv2.resize(rng.standard_normal((max((ch - top) // 4, 2), max(cw // 40, 2))).astype(np.float32),
                      (cw, ch - top), interpolation=cv2.INTER_LINEAR)
    img[top:] = np.clip(np.array([178, 160, 138], np.float32) * (1 + 0.06 * grain[..., None] + 0.03 * fine[..., None]),
                        0, 255).astype(np.uint8)

    def cpt(x: float, y: float) -> tuple[int, int]:
        return int(round((x + MARGIN) * kx)), int(round((y + MARGIN) * ky))

    cv2.rectangle(img, cpt(-250, -300), cpt(-120, TABLE_TOP_Y), (200, 195, 185), -1)
    cv2.rectangle(img, cpt(250, 40), cpt(560, 260), (70, 110, 150), -1)
    cv2.rectangle(img, cpt(290, 80), cpt(520, 150), (230, 210, 120), -1)
    cv2.line(img, cpt(-MARGIN, TABLE_TOP_Y), cpt(REF_SIZE[0] + MARGIN, TABLE_TOP_Y), (95, 80, 65),
             max(int(6 * k), 1), cv2.LINE_AA)
    # clutter on the table: paper sheets, stains, tape, scribbles (low contrast, not objects)
    for _ in range(7):
        x, y = rng.uniform(-200, REF_SIZE[0] + 200), rng.uniform(TABLE_TOP_Y + 20, REF_SIZE[1] + 250)
        pw, ph, a = rng.uniform(120, 260), rng.uniform(150, 300), rng.uniform(-40, 40)
        box = cv2.boxPoints(((float((x + MARGIN) * kx), float((y + MARGIN) * ky)),
                             (float(pw * kx), float(ph * ky)), float(a)))
        shade = int(rng.uniform(215, 240))
        cv2.fillPoly(img, [np.round(box).astype(np.int32)], (shade, shade, shade - 8), cv2.LINE_AA)
        for j in range(4):  # printed lines on the sheet
            t = (j + 1) / 5
            p0, p1 = box[1] + (box[2] - box[1]) * t, box[0] + (box[3] - box[0]) * t
            p0, p1 = p0 + (p1 - p0) * 0.15, p1 - (p1 - p0) * 0.15
            cv2.line(img, tuple(np.round(p0).astype(int)), tuple(np.round(p1).astype(int)), (150, 150, 160),
                     max(int(2 * k), 1), cv2.LINE_AA)
    for _ in range(6):
        x, y = rng.uniform(0, REF_SIZE[0]), rng.uniform(TABLE_TOP_Y + 20, REF_SIZE[1] + 200)
        r = rng.uniform(20, 45)
        cv2.ellipse(img, cpt(x, y), (int(r * kx), int(r * 0.8 * ky)), 0, 0, 360, (150, 130, 110),
                    max(int(3 * k), 1), cv2.LINE_AA)
    for _ in range(12):
        pts = np.cumsum(rng.normal(0, 25, (6, 2)), axis=0) + [rng.uniform(0, REF_SIZE[0]),
                                                              rng.uniform(TABLE_TOP_Y + 40, REF_SIZE[1])]
        cv2.polylines(img, [np.round((pts + MARGIN) * [kx, ky]).astype(np.int32)], False, (110, 100, 120),
                      max(int(2 * k), 1), cv2.LINE_AA)
    # the laptop showing the cue (clutter, not a protocol object)
    x0, y0, x1, y1 = CUE_REGION
    cv2.fillPoly(img, [np.array([cpt(x0 - 10, y1 - 60), cpt(x1 + 10, y1 - 60), cpt(x1 + 40, y1 + 20),
                                 cpt(x0 - 40, y1 + 20)], np.int32)], (60, 62, 68), cv2.LINE_AA)
    cv2.rectangle(img, cpt(x0, y0), cpt(x1, y1 - 60), (30, 30, 34), -1)
    cv2.rectangle(img, cpt(x0 + 15, y0 + 15), cpt(x1 - 15, y1 - 75), (215, 225, 235), -1)
    cv2.circle(img, cpt((x0 + x1) / 2, (y0 + y1) / 2 - 35), int(40 * k), (90, 90, 100), max(int(4 * k), 1),
               cv2.LINE_AA)

    img.setflags(write=False)
    return img


# --------------------------------------------------------------------------------------------------------------
# The video source


class SyntheticScene:
    """A :class:`edge.recording.VideoSource` rendering frames on demand from a :class:`SceneDescription`.

    ``frame(i, size)`` -> RGB uint8 (H, W, 3); ``label_map(i, size)`` -> uint8 (H, W) object ids (0 = none);
    ``object_mask(i, object_id, size)`` -> bool (H, W). Canvases are cached per (layout, size), a few at a time.
    """

    def __init__(self, desc: SceneDescription) -> None:
        self.desc = desc
        self.fps = float(desc.fps)
        self.size = (int(desc.size[0]), int(desc.size[1]))
        self.frame_times = desc.t0 + np.arange(desc.n_frames) / desc.fps
        self._canvas: OrderedDict[tuple[int, int, int], tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._noise: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._lut_x = np.arange(256, dtype=np.float32)
        self._lock = threading.Lock()  # the caches may be shared by a vision worker thread
        self._building: dict[tuple[int, int, int], threading.Event] = {}  # canvases being built, by key

    def __len__(self) -> int:
        return self.desc.n_frames

    def _check(self, index: int, size: tuple[int, int] | None) -> tuple[int, int]:
        if not 0 <= index < self.desc.n_frames:
            raise IndexError(f"frame index {index} out of range [0, {self.desc.n_frames})")
        w, h = self.size if size is None else (int(size[0]), int(size[1]))
        if w < 8 or h < 8:
            raise ValueError(f"frame size must be at least 8x8, got {(w, h)}")
        return w, h

    def canvas(self, layout_index: int, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """The (image, label) canvas of a layout at ``size``, built once and cached. The
        build runs outside the cache lock, so threads rendering frames of other layouts never wait for it;
        threads wanting the same canvas wait for the one building it."""
        key = (int(layout_index), int(size[0]), int(size[1]))
        while True:
            with self._lock:
                hit = self._canvas.get(key)
                if hit is not None:
                    self._canvas.move_to_end(key)
                    return hit
                building = self._building.get(key)
                if building is None:
                    building = self._building[key] = threading.Event()
                    mine = True
                else:
                    mine = False
            if mine:
                return self._build(key, building)
            building.wait()  # then take it from the cache (or build it again if it was evicted meanwhile)

    def _build(self, key: tuple[int, int, int], building: threading.Event) -> tuple[np.ndarray, np.ndarray]:
        try:
            hit = render_canvas(self.desc, key[0], key[1:])
            self._sensor_noise(key[1:], 0)  # the size's noise pattern too: the first frame pays for neither
            with self._lock:
                self._canvas[key] = hit
                while len(self._canvas) > _CANVAS_CACHE_SIZE:
                    self._canvas.popitem(last=False)
            return hit
        finally:
            with self._lock:
                self._building.pop(key, None)
            building.set()

    def prefetch(self, t: float, size: tuple[int, int] | None = None) -> bool:
        """Build the canvas of the layout on the table at time ``t`` (s) on a background thread if it is neither
        cached nor being built. A real-time replay calls it a few seconds ahead of its frames so that a layout
        change never stalls the frame stream. Returns True if a build was started."""
        w, h = self._check(0, size)
        key = (int(self.desc.layout_index(float(t))), w, h)
        with self._lock:
            if key in self._canvas or key in self._building:
                return False
            building = self._building[key] = threading.Event()
        threading.Thread(target=self._build, args=(key, building), name="canvas-prefetch", daemon=True).start()
        return True

    def _warp(self, index: int, size: tuple[int, int]) -> tuple[int, np.ndarray]:
        t = float(self.frame_times[index])
        li = int(self.desc.layout_index(t))
        w, h = size
        kx, ky = w / REF_SIZE[0], h / REF_SIZE[1]
        a = self.desc.pose(t)[0]  # world ref px -> frame ref px
        s = np.diag([kx, ky])
        # canvas px q -> world ref px: q / k - MARGIN; then pose; then * k
        lin = s @ a[:, :2] @ np.diag([1 / kx, 1 / ky])
        off = s @ (a[:, 2] - a[:, :2] @ np.array([MARGIN, MARGIN], float))
        return li, np.hstack([lin, off[:, None]])

    def frame(self, index: int, size: tuple[int, int] | None = None) -> np.ndarray:
        w, h = self._check(index, size)
        li, m = self._warp(index, (w, h))
        img, _ = self.canvas(li, (w, h))
        out = cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        gain = self.desc.gain(float(self.frame_times[index]))
        lut = np.clip(self._lut_x[:, None] * gain[None, :], 0, 255).astype(np.uint8).reshape(256, 1, 3)
        out = cv2.LUT(out, lut)
        pos, neg = self._sensor_noise((w, h), index)
        cv2.add(out, pos, dst=out)
        cv2.subtract(out, neg, dst=out)
        return out

    def label_map(self, index: int, size: tuple[int, int] | None = None) -> np.ndarray:
        w, h = self._check(index, size)
        li, m = self._warp(index, (w, h))
        _, lab = self.canvas(li, (w, h))
        return cv2.warpAffine(lab, m, (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def object_mask(self, index: int, object_id: int, size: tuple[int, int] | None = None) -> np.ndarray:
        return self.label_map(index, size) == object_id

    def objects_at(self, t: float) -> tuple[int, ...]:
        """Ids of the objects on the table at time ``t``."""
        return self.desc.layouts[int(self.desc.layout_index(t))].objects()

    def _sensor_noise(self, size: tuple[int, int], index: int) -> tuple[np.ndarray, np.ndarray]:
        """Sensor noise (sigma ~2 grey levels) for frame ``index``: a shifted window of one pattern per size."""
        with self._lock:
            hit = self._noise.get(size)
            if hit is None:
                rng = np.random.default_rng([self.desc.seed, 13, size[0], size[1]])
                n = rng.normal(0.0, 2.0, (size[1] + 8, size[0] + 8, 1)).repeat(3, axis=2)
                hit = (np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8))
                self._noise[size] = hit
                while len(self._noise) > 3:
                    self._noise.pop(next(iter(self._noise)))
        dy, dx = (index * 3) % 8, (index * 5) % 8
        w, h = size
        return hit[0][dy:dy + h, dx:dx + w], hit[1][dy:dy + h, dx:dx + w]
