"""Gaze model of the synthetic subject: fixations, saccades, eye-leads-hand, tracker error, blinks.

The behavioural justification of every parameter is in :mod:`sim_sources.synthetic` (its docstring) and the
values in :class:`sim_sources.synthetic.Physiology`. World points are reference pixels of the scene
(:mod:`sim_sources.scene`); gaze samples are normalized image coordinates, NaN where invalid.
"""

from __future__ import annotations

import math

import numpy as np

from sim_sources.scene import CUE_REGION, REF_SIZE, STYLES, TABLE_TOP_Y, SceneDescription
from sim_sources.synthetic_plan import MovementPlan, Physiology

PX_PER_DEG = 0.5 * math.hypot(*REF_SIZE) / math.tan(math.radians(45.0)) * math.radians(1.0)  # ~19.2 px/deg

# ---------------------------------------------------------------------------------------------------------------
# Gaze


def _anchor_point(rng: np.random.Generator, desc: SceneDescription, layout_index: int, obj: int) -> np.ndarray:
    pl = desc.layouts[layout_index].placement(obj)
    anchors = pl.anchors()
    a = anchors[rng.integers(len(anchors))]
    r = pl.anchor_radius() * 0.6 * math.sqrt(rng.random())
    ang = rng.uniform(0, 2 * np.pi)
    return a + r * np.array([math.cos(ang), math.sin(ang)])


def _free_point(rng: np.random.Generator, desc: SceneDescription, layout_index: int, laptop: bool) -> np.ndarray:
    """A point on the bare table (or on the cue laptop) away from every object."""
    if laptop:
        x0, y0, x1, y1 = CUE_REGION
        return np.array([rng.uniform(x0 + 60, x1 - 60), rng.uniform(y0 + 40, y1 - 110)])
    lay = desc.layouts[layout_index]
    for _ in range(100):
        pt = np.array([rng.uniform(150, REF_SIZE[0] - 150), rng.uniform(TABLE_TOP_Y + 60, REF_SIZE[1] - 80)])
        if all(math.hypot(pt[0] - p.x, pt[1] - p.y) > STYLES[p.object].radius * p.scale + 40 for p in lay.placements):
            return pt
    return np.array([REF_SIZE[0] * 0.5, TABLE_TOP_Y + 40.0])


class _GazePlanner:
    """Builds the sequence of true fixations (start, end, world point, object); saccades fill the gaps."""

    def __init__(self, rng: np.random.Generator, desc: SceneDescription, phys: Physiology) -> None:
        self.rng, self.desc, self.phys = rng, desc, phys
        self.start: list[float] = []
        self.end: list[float] = []
        self.point: list[np.ndarray] = []
        self.obj: list[int] = []

    @staticmethod
    def saccade_s(a: np.ndarray, b: np.ndarray) -> float:
        return 0.021 + 0.0022 * float(np.hypot(*(b - a))) / PX_PER_DEG

    def _duration(self) -> float:
        return float(np.clip(self.rng.lognormal(math.log(self.phys.fixation_median_s), self.phys.fixation_sigma),
                             0.1, 1.5))

    def _wander_target(self, layout_index: int, target: int | None) -> tuple[np.ndarray, int]:
        u = self.rng.random()
        objs = list(self.desc.layouts[layout_index].objects())
        if u < 0.6:
            last = self.obj[-1] if self.obj else -1
            weights = np.array([(2.0 if o == target else 1.0) * (0.15 if o == last else 1.0) for o in objs])
            o = int(self.rng.choice(objs, p=weights / weights.sum()))
            return _anchor_point(self.rng, self.desc, layout_index, o), o
        return _free_point(self.rng, self.desc, layout_index, laptop=u > 0.85), 0

    def add(self, start: float, end: float, point: np.ndarray, obj: int) -> int:
        self.start.append(start)
        self.end.append(end)
        self.point.append(point)
        self.obj.append(obj)
        return len(self.start) - 1

    def wander_until(self, t_to: float, next_point: np.ndarray | None, layout_index: int, target: int | None) -> None:
        """Wander fixations from the end of the last fixation so that a saccade to ``next_point`` ends at t_to."""
        if not self.start:
            p, o = self._wander_target(layout_index, target)
            self.add(0.0, self._duration(), p, o)
        while True:
            prev_end, prev_p = self.end[-1], self.point[-1]
            p, o = self._wander_target(layout_index, target)
            s = prev_end + self.saccade_s(prev_p, p)
            e = s + self._duration()
            tail = self.saccade_s(p, next_point) if next_point is not None else 0.0
            if e + tail > t_to:
                if t_to - tail - s >= 0.1:
                    self.add(s, t_to - tail, p, o)
                else:  # no room for another fixation: stay on the current one
                    self.end[-1] = max(t_to - (self.saccade_s(prev_p, next_point) if next_point is not None else 0.0),
                                       self.start[-1] + 0.05)
                return
            self.add(s, e, p, o)


def synthesize_gaze(plans: list[MovementPlan], desc: SceneDescription, block_layout: np.ndarray, duration: float,
                    phys: Physiology, rng: np.random.Generator,
                    gaze_fs: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gaze samples (t (G,), xy (G, 2) float32 NaN where invalid, valid (G,)) and true fixations (K, 3).

    Also records each movement's target fixations in ``plan.fixations`` / ``fix_start`` / ``fix_end``.
    """
    planner = _GazePlanner(rng, desc, phys)
    block_ends = list(desc.layout_starts[1:]) + [duration]
    by_block: dict[int, list[MovementPlan]] = {}
    for p in plans:
        by_block.setdefault(p.block, []).append(p)
    for b in sorted(by_block):
        li = int(block_layout[b])
        for p in by_block[b]:
            obj = p.task.object
            fs = p.onset - p.lead
            pt = _anchor_point(rng, desc, li, obj)
            planner.wander_until(fs, pt, li, obj)
            e1 = p.onset + rng.uniform(0.4, 1.2)
            p.fixations.append(planner.add(fs, e1, pt, obj))
            last = pt
            if rng.random() < 0.6:
                pt2 = _anchor_point(rng, desc, li, obj)
                s2 = e1 + planner.saccade_s(pt, pt2)
                p.fixations.append(planner.add(s2, s2 + rng.uniform(0.3, 1.0), pt2, obj))
                last = pt2
            g0 = p.release - rng.uniform(0.2, 0.6)
            ptg = _anchor_point(rng, desc, li, obj)
            if g0 - planner.end[-1] > 0.25:
                planner.wander_until(g0, ptg, li, obj)
            else:
                g0 = planner.end[-1] + planner.saccade_s(last, ptg)
            p.fixations.append(planner.add(g0, max(p.offset + rng.uniform(0.1, 0.4), g0 + 0.15), ptg, obj))
        # wander to the end of the block, ending the last fixation at the layout switch
        planner.wander_until(block_ends[b], None, li, None)
    starts, ends = np.array(planner.start), np.array(planner.end)
    points, objs = np.array(planner.point), np.array(planner.obj)
    for p in plans:
        p.fix_start, p.fix_end = float(starts[p.fixations[0]]), float(ends[p.fixations[0]])

    n = int(duration * gaze_fs)
    t = rng.uniform(0.0, 1.0 / gaze_fs) + np.arange(n) / gaze_fs + rng.normal(0.0, 0.0003, n)
    t = np.maximum.accumulate(t)
    k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
    world = points[k].copy()
    in_sacc = (t >= ends[k]) & (k + 1 < len(starts))
    ks = k[in_sacc]
    u = np.clip((t[in_sacc] - ends[ks]) / np.maximum(starts[ks + 1] - ends[ks], 1e-6), 0.0, 1.0)
    prof = u ** 3 * (10 - 15 * u + 6 * u * u)
    world[in_sacc] = points[ks] + (points[ks + 1] - points[ks]) * prof[:, None]
    xy = desc.world_to_norm(t, world)
    # tracker error: accuracy offset + slow drift + precision noise, degrees -> normalized
    deg = np.array([PX_PER_DEG / REF_SIZE[0], PX_PER_DEG / REF_SIZE[1]])
    ang = rng.uniform(0, 2 * np.pi)
    bias = phys.accuracy_deg * np.array([math.cos(ang), math.sin(ang)])
    f_d, p_d = rng.uniform(1 / 600, 1 / 120, 2), rng.uniform(0, 2 * np.pi, 2)
    drift = phys.drift_deg * np.sin(2 * np.pi * f_d[None, :] * t[:, None] + p_d[None, :])
    noise = rng.normal(0.0, phys.precision_deg / math.sqrt(2.0), (n, 2))
    xy = xy + (bias[None, :] + drift + noise) * deg[None, :]
    valid = np.ones(n, bool)
    for rate, lo, hi in ((phys.blink_rate_hz, 0.1, 0.3), (phys.loss_rate_hz, 0.2, 1.0)):
        n_ev = rng.poisson(rate * duration)
        for s0, d in zip(rng.uniform(0, duration, n_ev), rng.uniform(lo, hi, n_ev), strict=True):
            valid[int(s0 * gaze_fs):int((s0 + d) * gaze_fs) + 1] = False
    valid &= rng.random(n) >= phys.invalid_fraction
    valid &= np.all((xy >= 0.0) & (xy <= 1.0), axis=1)
    xy = xy.astype(np.float32)
    xy[~valid] = np.nan
    fix = np.column_stack([starts, ends, objs.astype(float)])
    return t, xy, valid, fix
