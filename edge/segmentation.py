"""Fixation-guided active segmentation (paper III-B, after Mishra, Aloimonos & Fah, TPAMI 2012).

Given a scene frame and the fixation point, find the closed contour around the fixation that best follows
the boundary edges, and return the enclosed region:

1. **Working resolution.** The frame is area-downscaled to ``work_width`` pixels wide (1920 -> 480: the
   method is about object-scale boundaries and this keeps a 1080p frame well under 50 ms).
2. **Cues.** CIE Lab (brightness L, colour a/b) smoothed by a Gaussian of ``smooth_sigma``, plus a texture
   channel: the local standard deviation of L over a ``texture_window`` box (texture energy).
3. **Polar transform** (``cv2.warpPolar``) of the cue channels centred on the fixation: ``n_angles`` rows
   (Mishra: 360 one-degree rows; 180 here by default), one-pixel radial steps up to ``max_radius``
   (a fraction of the working image diagonal; Mishra used the farthest corner).
4. **Boundary map.** Mishra uses the Berkeley probabilistic boundary (pb: half-disc differences of
   brightness, colour and texture, at the edge orientation) and keeps, in polar space, only the edge
   component that is tangential to circles around the fixation. Here this is computed directly in polar
   space: at each (angle, r) the difference between the mean cue values in the ``half_window`` pixels
   just outside and just inside along the ray — a half-window contrast oriented exactly tangentially — as
   a colour distance ``d = sqrt(dL^2 + da^2 + db^2) + texture_weight * |dT|`` (Lab units), squashed to a
   probability ``pb = d^2 / (d^2 + edge_scale^2)`` and thinned by non-maximum suppression along the ray
   (non-maxima are scaled by ``nms_floor``, not zeroed, so weak gaps stay passable).
5. **Optimal closed contour.** Mishra's code solves a binary graph cut in polar space (r = 0 inside, the
   outer column outside, theta wrapping) with pairwise cost ``exp(-eta * pb)``. We use the equivalent
   dynamic programme for a star-shaped region (each ray cut once): the path r(theta) over angle rows
   minimizing ``sum exp(-eta * pb(theta, r(theta)))`` plus the *radial cut* between adjacent rows — a change
   of radius from r' to r between rows a - 1 and a cuts the polar grid along the radial pixels in between,
   each costing ``jump_cost * exp(-radial_eta * pb_radial)`` — with wrap-around closure. It starts at the
   angle with the clearest edge, considers the ``n_starts`` best radii there (from an open pass), and keeps
   the cheapest closed path. Every contour has exactly ``n_angles`` nodes, so (as in Mishra's polar
   formulation) short contours get no advantage over long ones.
   **Radial edges (our addition to the first version; ``radial_eta = 0`` gives a uniform per-pixel jump
   cost).** pb above only sees edges *across* the ray. The sides of a thin elongated object through or
   near the fixation (fork, knife, door handle, key shaft) run *along* the rays, so the contour has to jump
   tens of pixels between two 2-degree rows exactly there. The first version limited jumps to
   ``max_jump = 4`` px per row at a uniform 0.03 per pixel, so it could never follow such an object (fork
   IoU ~0.3) while larger limits only added spikes into the table (``max_jump = 16``: mean IoU -0.03). The
   radial cut now costs what a graph cut on the polar grid would: little along a radial boundary
   (``pb_radial``: the same half-window colour/texture contrast, taken across the ray — the x/y
   half-window differences of the cues (:func:`cue_gradients`) warped to polar and steered to the
   tangential direction) and ``jump_cost`` (= the cost of one edgeless row) per pixel elsewhere. With cut
   costs like these no hard limit is needed: ``max_jump = 0`` (unlimited) is solved exactly in O(R) per row
   by two running minima (a 1-D distance transform, :func:`_path_min`), which is faster than the bounded
   relaxation.
   **Region term (our addition, ``region_weight = 0`` turns it off):** a pure boundary contour stops at the
   strongest *part* boundary (a bottle's label, a can's band). Each row's cost therefore also gets a
   colour-region term: ``region_inside`` per background pixel inside the contour, minus ``region_reward``
   per foreground pixel inside (only foreground reached along the ray without crossing ``reward_gap``
   background pixels), plus one per foreground pixel in the ``region_ring`` just outside (all x
   ``region_weight / region_ring``), computed along each ray by cumulative sums. *Background* is a
   frame-level model (colours frequent in the frame — table, wall, paper; :func:`background_probability`).
   *Foreground* (reward and ring), with ``region_model = "fixation"``, is the **fixated colour**
   (:func:`fixation_foreground`: colours of a ``fix_disc`` disc around the fixation that are rare in the
   frame; a Lab-histogram likelihood ratio), or ``frame_reward`` x the frame model's foreground, whichever
   is larger. Why: with the frame model alone ("frame", the first version) grey metal objects (fork, door
   handle, wrench, knife blade: their colours are frequent in the frame because of paper and wall) were
   never rewarded, while every other rare-coloured object nearby was — and once radial jumps are cheap the
   contour runs along an edge into a neighbouring laptop or jar. Measured on the tuning subject (200
   fixations, ``gazegrasp vision-eval``): first version 0.68; radial cut costs with the frame model 0.69;
   plus the fixation colour model 0.74; plus ``frame_reward`` 0.3 and ``region_weight`` 0.35 0.765.
6. **Back to Cartesian.** The contour polygon is scaled to frame pixels and filled: the mask at frame
   resolution.

Units: ``gaze_xy`` normalized [0, 1]^2 (origin top-left); contour and bbox in frame pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class SegmentationParams:
    work_width: int = 480  # working width in pixels (frames narrower than this are used as they are)
    n_angles: int = 180  # polar rows (angle samples over 2 pi)
    max_radius: float = 0.4  # maximum contour radius, fraction of the working image diagonal
    min_radius: float = 3.0  # minimum contour radius, working pixels (the fixation is inside)
    smooth_sigma: float = 1.0  # Gaussian pre-smoothing of the Lab channels, working pixels
    texture_window: int = 7  # box size of the local-std texture channel, working pixels
    texture_weight: float = 1.0  # weight of the texture contrast in the colour distance
    half_window: int = 3  # radial half-window of the contrast, working pixels
    edge_scale: float = 8.0  # Lab distance at which pb = 0.5
    nms_floor: float = 0.3  # pb multiplier for non-maxima along the ray
    eta: float = 5.0  # Mishra's pairwise cost exp(-eta * pb)
    max_jump: int = 0  # max radial change between adjacent angle rows, working pixels (0 = unlimited)
    jump_cost: float = 1.0  # cost per pixel of radial change between adjacent rows where no radial edge is
    radial_eta: float = 5.0  # radial cut cost jump_cost * exp(-radial_eta * radial pb) (0 = uniform jump_cost)
    n_starts: int = 4  # candidate start radii for the closed-contour search
    region_weight: float = 0.35  # weight of the region term (0 = boundary only, as Mishra)
    region_inside: float = 0.15  # relative weight of background pixels inside the contour
    region_reward: float = 0.5  # relative reward per foreground pixel inside the contour
    reward_gap: int = 20  # stop the reward past a background run this long along the ray (0 = never), px
    region_ring: int = 8  # width of the ring just outside the contour checked for foreground, working pixels
    region_model: str = "fixation"  # foreground for reward and ring: "fixation" colour model | "frame" (rare colours)
    fix_disc: int = 4  # radius of the disc around the fixation that defines the fixated colours, working px
    fix_tau: float = 5.0  # fixated-colour likelihood ratio at which the fixation foreground is 0.5
    frame_reward: float = 0.3  # "fixation" model: also this fraction of the frame-rare foreground counts
    bg_bins: int = 12  # Lab histogram bins per channel of the background colour model
    bg_frequency: float = 0.01  # a colour bin holding this fraction of the frame is fully "background"

    def __post_init__(self) -> None:
        if self.work_width < 32 or self.n_angles < 16 or not 0 < self.max_radius <= 1.5:
            raise ValueError(f"bad segmentation params: {self}")
        if self.max_jump < 0 or self.half_window < 1 or self.n_starts < 1 or self.eta <= 0 or self.edge_scale <= 0:
            raise ValueError(f"bad segmentation params: {self}")
        if self.region_model not in ("fixation", "frame") or self.jump_cost < 0 or self.radial_eta < 0 \
                or self.fix_disc < 1 or self.fix_tau <= 0 or not 0 <= self.frame_reward <= 1:
            raise ValueError(f"bad segmentation params: {self}")


@dataclass(frozen=True)
class Segmentation:
    """The segmented region: ``mask`` (H, W) bool at frame resolution; ``contour`` (n_angles, 2) float32
    frame-pixel (x, y) polygon; ``bbox`` (x0, y0, x1, y1) ints, end-exclusive; ``center`` the fixation in
    frame pixels; ``cost`` the mean per-row contour cost (boundary + region terms; lower = better)."""

    mask: np.ndarray
    contour: np.ndarray
    bbox: tuple[int, int, int, int]
    center: tuple[float, float]
    cost: float

    @property
    def area(self) -> int:
        return int(self.mask.sum())


def _check_inputs(frame_rgb: np.ndarray, gaze_xy: np.ndarray) -> None:
    if not isinstance(frame_rgb, np.ndarray) or frame_rgb.dtype != np.uint8 or frame_rgb.ndim != 3 \
            or frame_rgb.shape[2] != 3 or frame_rgb.shape[0] < 8 or frame_rgb.shape[1] < 8:
        raise ValueError(f"frame must be RGB uint8 (H, W, 3) with H, W >= 8, got "
                         f"{getattr(frame_rgb, 'shape', None)} {getattr(frame_rgb, 'dtype', None)}")
    if gaze_xy.shape != (2,) or not np.all(np.isfinite(gaze_xy)):
        raise ValueError(f"gaze_xy must be 2 finite normalized coordinates, got {gaze_xy!r}")
    if np.any(gaze_xy < 0.0) or np.any(gaze_xy > 1.0):
        raise ValueError(f"gaze_xy {gaze_xy.tolist()} is outside the frame [0, 1]^2")


def cue_channels(work_rgb: np.ndarray, params: SegmentationParams) -> np.ndarray:
    """(h, w, 5) float32: smoothed L, a, b (CIE Lab units), texture (local std of L), and a zero channel
    that :func:`segment` fills with :func:`background_probability`."""
    lab = cv2.cvtColor(work_rgb.astype(np.float32) * (1.0 / 255.0), cv2.COLOR_RGB2Lab)
    if params.smooth_sigma > 0:
        lab = cv2.GaussianBlur(lab, (0, 0), params.smooth_sigma)
    L = lab[..., 0]
    k = (params.texture_window, params.texture_window)
    mean = cv2.blur(L, k)
    var = np.maximum(cv2.blur(L * L, k) - mean * mean, 0.0)
    out = np.empty(lab.shape[:2] + (5,), np.float32)  # 5th channel: room for the background probability
    out[..., :3] = lab
    out[..., 3] = np.sqrt(var)
    out[..., 4] = 0.0
    return out


def _lab_bins(cues: np.ndarray, params: SegmentationParams) -> np.ndarray:
    """(h, w) int32 flat index of each pixel's coarse Lab histogram bin (``bg_bins`` per channel)."""
    lab = cues[..., :3]
    lo = np.array([0.0, -100.0, -100.0], np.float32)
    span = np.array([100.0, 200.0, 200.0], np.float32)
    q = np.clip(((lab - lo) / span * params.bg_bins).astype(np.int32), 0, params.bg_bins - 1)
    return (q[..., 0] * params.bg_bins + q[..., 1]) * params.bg_bins + q[..., 2]


def _spread_histogram(values: np.ndarray, params: SegmentationParams) -> np.ndarray:
    """Normalized (sums to 1) Lab histogram of flat bin indices, each bin's mass spread to its neighbours
    (colours straddling a bin edge are not "rare")."""
    hist = np.bincount(values.ravel(), minlength=params.bg_bins ** 3).astype(np.float32)
    hist = hist.reshape((params.bg_bins,) * 3)
    for axis in range(3):
        hist = hist + 0.5 * (np.roll(hist, 1, axis) + np.roll(hist, -1, axis))
    return hist.ravel() / (2.0 ** 3 * max(values.size, 1))


def background_probability(cues: np.ndarray, params: SegmentationParams) -> np.ndarray:
    """(h, w) float32 in [0, 1]: how typical each pixel's Lab colour is of the frame (support surface, wall).

    A coarse Lab histogram of the whole working frame; a pixel whose bin holds at least ``bg_frequency`` of
    the pixels counts as background (1), rarer colours (the objects) scale down linearly.
    """
    flat = _lab_bins(cues, params)
    freq = _spread_histogram(flat[::2, ::2], params)
    return np.minimum(freq[flat] / params.bg_frequency, 1.0).astype(np.float32)


def fixation_foreground(cues: np.ndarray, center: tuple[float, float], params: SegmentationParams) -> np.ndarray:
    """(h, w) float32 in [0, 1]: how much each pixel's colour is *the fixated colour*: the likelihood ratio
    ``L`` of its Lab bin between a disc of ``fix_disc`` pixels around the fixation and the whole frame,
    as ``L / (L + fix_tau)``. Colours of the disc that are rare in the frame (the fixated object) score
    high; frame-typical colours caught by the disc (the fixation is on an edge) and colours absent from the
    disc (other objects) score low."""
    flat = _lab_bins(cues, params)
    h, w = flat.shape
    x, y, k = int(round(center[0])), int(round(center[1])), max(int(params.fix_disc), 1)
    y0, y1, x0, x1 = max(y - k, 0), min(y + k + 1, h), max(x - k, 0), min(x + k + 1, w)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    disc = flat[y0:y1, x0:x1][(yy - y) ** 2 + (xx - x) ** 2 <= k * k]
    f_disc = _spread_histogram(disc, params)
    f_frame = _spread_histogram(flat[::2, ::2], params)
    ratio = f_disc / np.maximum(f_frame, 1e-6)
    return (ratio / (ratio + params.fix_tau))[flat].astype(np.float32)


def polar_region_cost(bg_polar: np.ndarray, r_min: int, params: SegmentationParams,
                      fg_polar: np.ndarray | None = None) -> np.ndarray:
    """(n_angles, R): per-row region cost of a contour at r from the polar background probability: background
    pixels inside [r_min, r) (x region_inside), minus foreground pixels inside (x region_reward), plus
    foreground pixels in the ring [r, r + region_ring); all x region_weight / region_ring. Foreground is
    ``1 - bg_polar`` unless ``fg_polar`` (the fixation colour model, same shape) is given."""
    n, R = bg_polar.shape
    csum = np.concatenate([np.zeros((n, 1), np.float32), np.cumsum(bg_polar, axis=1)], axis=1)
    idx = np.arange(R)
    inside_bg = csum[:, idx] - csum[:, min(r_min, R)][:, None]
    hi = np.minimum(idx + params.region_ring, R)
    ring_fg = (hi - idx)[None, :] - (csum[:, hi] - csum[:, idx])
    fg = 1.0 - bg_polar if fg_polar is None else fg_polar
    if fg_polar is not None:
        ring_fg = np.concatenate([np.zeros((n, 1), np.float32), np.cumsum(fg_polar, axis=1)], axis=1)
        ring_fg = ring_fg[:, hi] - ring_fg[:, idx]
    if params.reward_gap > 0:
        # reward only foreground reached without crossing a background run of reward_gap pixels along the
        # ray: another object across the table is not part of the fixated one
        is_bg = bg_polar > 0.5
        last_fg = np.maximum.accumulate(np.where(is_bg, -1, idx[None, :]), axis=1)
        run = idx[None, :] - last_fg
        run[:, :r_min] = 0
        fg = np.where(np.maximum.accumulate(run, axis=1) >= params.reward_gap, 0.0, fg)
    fsum = np.concatenate([np.zeros((n, 1), np.float32), np.cumsum(fg, axis=1, dtype=np.float32)], axis=1)
    inside_fg = fsum[:, idx] - fsum[:, min(r_min, R)][:, None]
    return params.region_weight * (params.region_inside * np.maximum(inside_bg, 0.0)
                                   - params.region_reward * np.maximum(inside_fg, 0.0) + ring_fg) / params.region_ring


def to_polar(image: np.ndarray, center: tuple[float, float], radius: int, n_angles: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """Linear polar warp: (n_angles, radius[, C]) float32 rows = angles (2 pi / n_angles steps), columns = one
    pixel radial steps; plus the (n_angles, radius) bool map of samples that fall inside the image."""
    polar = cv2.warpPolar(image, (radius, n_angles), center, float(radius),
                          cv2.WARP_POLAR_LINEAR + cv2.INTER_LINEAR + cv2.WARP_FILL_OUTLIERS)
    h, w = image.shape[:2]
    rr = np.arange(radius, dtype=np.float32)
    theta = np.arange(n_angles, dtype=np.float32) * (2 * np.pi / n_angles)
    xs = center[0] + np.cos(theta)[:, None] * rr[None, :]
    ys = center[1] + np.sin(theta)[:, None] * rr[None, :]
    inside = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
    return polar, inside


def polar_boundary(polar: np.ndarray, inside: np.ndarray, params: SegmentationParams) -> np.ndarray:
    """(n_angles, R) pb in [0, 1] from the polar cue channels (n_angles, R, 4): tangential boundary
    probability around the fixation."""
    n_angles, radius = inside.shape
    # Past the image border the ray repeats its last valid value, so the border itself is not a boundary.
    last = np.maximum(inside.sum(axis=1) - 1, 0)  # rays are convex: inside is a prefix
    fill = polar[np.arange(n_angles), last]  # (n_angles, 4)
    polar = np.where(inside[..., None], polar, fill[:, None, :])

    # outer-minus-inner half-window means along the ray: mean of [r, r + s) minus mean of [r - s, r)
    s = params.half_window
    kernel = np.concatenate([np.full(s, -1.0 / s), np.full(s, 1.0 / s)]).astype(np.float32)[None, :]
    diff = cv2.filter2D(np.ascontiguousarray(polar, dtype=np.float32), -1, kernel, anchor=(s, 0),
                        borderType=cv2.BORDER_REPLICATE)
    d = np.sqrt(np.sum(diff[..., :3] ** 2, axis=2)) + params.texture_weight * np.abs(diff[..., 3])
    d[:, :s] = 0.0  # the half-windows need s pixels of ray on both sides
    pb = d * d / (d * d + params.edge_scale ** 2)
    # Non-maximum suppression along the ray (pb is a thin boundary map in Mishra's method).
    left = np.concatenate([pb[:, :1], pb[:, :-1]], axis=1)
    right = np.concatenate([pb[:, 1:], pb[:, -1:]], axis=1)
    peak = (pb >= left) & (pb >= right)
    return np.where(peak, pb, pb * params.nms_floor).astype(np.float32)


def cue_gradients(cues: np.ndarray, params: SegmentationParams) -> np.ndarray:
    """(h, w, 8) float32 half-window contrast of the cues L, a, b, texture along x (channels 0-3) and y
    (4-7): the difference between the mean cue values of the two ``half_window`` halves of a (2s+1)-square
    (the Cartesian counterpart of :func:`polar_boundary`'s along-ray contrast)."""
    s = params.half_window
    kx = np.zeros((2 * s + 1, 2 * s), np.float32)
    kx[:, :s] = -1.0 / (s * (2 * s + 1))
    kx[:, s:] = 1.0 / (s * (2 * s + 1))
    src = np.ascontiguousarray(cues[..., :4])
    out = np.empty(cues.shape[:2] + (8,), np.float32)
    out[..., :4] = cv2.filter2D(src, -1, kx, anchor=(s, s), borderType=cv2.BORDER_REPLICATE)
    out[..., 4:] = cv2.filter2D(src, -1, np.ascontiguousarray(kx.T), anchor=(s, s),
                                borderType=cv2.BORDER_REPLICATE)
    return out


def polar_radial_boundary(grad_polar: np.ndarray, inside: np.ndarray, params: SegmentationParams) -> np.ndarray:
    """(n_angles, R) probability of a *radial* boundary — an edge along the ray, such as the side of a thin
    object pointing away from the fixation — from the polar cue gradients (n_angles, R, 8) of
    :func:`cue_gradients`: the contrast across the ray (direction theta + pi/2), as a colour distance
    squashed like :func:`polar_boundary`'s pb. Zero outside the image."""
    n = grad_polar.shape[0]
    theta = np.arange(n, dtype=np.float32) * np.float32(2 * np.pi / n)
    sn, cs = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    g = grad_polar[..., 4:] * cs - grad_polar[..., :4] * sn  # (n, R, 4) across-ray contrast per cue
    d = np.sqrt(g[..., 0] ** 2 + g[..., 1] ** 2 + g[..., 2] ** 2) + params.texture_weight * np.abs(g[..., 3])
    pb = d * d / (d * d + params.edge_scale ** 2)
    return np.where(inside, pb, 0.0).astype(np.float32)


def _path_min(prev: np.ndarray, cum: np.ndarray, max_jump: int) -> np.ndarray:
    """For every r (last axis): min over r' of prev[..., r'] + |cum[r] - cum[r']|, with |r - r'| <= max_jump
    (``max_jump = 0``: any r').

    ``cum`` (R,) is the cumulative radial step cost of one row transition (``cum[r] - cum[r']`` = cost of
    the radial cut between r' and r). Unbounded: two running minima (forward and backward), O(R) whatever
    the jump length; bounded: ``max_jump`` rounds of one-step relaxation.
    """
    if max_jump <= 0:
        fwd = cum + np.minimum.accumulate(prev - cum, axis=-1)
        bwd = np.minimum.accumulate((prev + cum)[..., ::-1], axis=-1)[..., ::-1] - cum
        return np.minimum(fwd, bwd)
    step = np.diff(cum).astype(prev.dtype)
    out = prev.copy()
    tmp = np.empty_like(out)
    for _ in range(max_jump):
        np.copyto(tmp, out)
        np.minimum(out[..., 1:], tmp[..., :-1] + step, out=out[..., 1:])
        np.minimum(out[..., :-1], tmp[..., 1:] + step, out=out[..., :-1])
    return out


def _best_predecessor(row: np.ndarray, r: int, max_jump: int, cum: np.ndarray) -> int:
    R = row.shape[-1]
    lo, hi = (max(r - max_jump, 0), min(r + max_jump + 1, R)) if max_jump > 0 else (0, R)
    cand = row[lo:hi] + np.abs(cum[lo:hi] - cum[r])
    return lo + int(np.argmin(cand))


def closed_contour(cost: np.ndarray, params: SegmentationParams, r_min: int | np.ndarray = 0,
                   step_cost: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Optimal closed path r(theta) through ``cost`` (n_angles, R); returns (radii (n_angles,), total cost).

    Row 0 follows row n_angles - 1 (wrap-around); r(theta) >= r_min (a scalar or one floor per row). A
    change of radius between rows a - 1 and a costs the sum of ``step_cost[a, r]`` over the radial pixels
    r it crosses (default: ``jump_cost`` each), limited to ``max_jump`` pixels (0 = unlimited).
    """
    n, R = cost.shape
    cost = cost.astype(np.float32)  # astype copies; float32 halves the DP memory traffic
    floor = np.broadcast_to(np.asarray(r_min), (n,))
    cost[np.arange(R)[None, :] < floor[:, None]] = np.inf
    if step_cost is None:
        step_cost = np.full((n, R), params.jump_cost, np.float32)
    # cum[a, r]: cumulative radial cut cost of the transition into row a (cum[a, 0] = 0)
    cum = np.zeros((n, R), np.float32)
    np.cumsum(step_cost[:, :R - 1], axis=1, dtype=np.float32, out=cum[:, 1:])
    start = int(np.argmin(cost.min(axis=1)))  # the angle with the clearest boundary
    order = np.roll(np.arange(n), -start)
    c = cost[order]
    cc = cum[order]  # cc[i]: transition into (reordered) row i; cc[0] closes the loop
    k = params.max_jump
    # Open pass ending at row 0 after a full turn (rows 1..n-1 then 0) ranks the start radii.
    acc = c[1].copy()
    for i in list(range(2, n)) + [0]:
        acc = _path_min(acc, cc[i], k) + c[i]
    finite = np.isfinite(acc)
    ranked = np.argsort(np.where(finite, acc, np.inf))
    sep = 2 * k if k > 0 else 8  # distinct start radii: at least 2 * max_jump (unlimited: 8 px) apart
    starts: list[int] = []
    for r in ranked:
        if not finite[r]:
            break
        if all(abs(int(r) - s) > sep for s in starts):
            starts.append(int(r))
        if len(starts) == params.n_starts:
            break
    if not starts:
        raise ValueError("no feasible contour: the polar map is too small for min_radius")
    m = len(starts)
    D = np.full((n, m, R), np.inf, np.float32)
    D[0, np.arange(m), starts] = c[0, starts]
    for i in range(1, n):
        D[i] = _path_min(D[i - 1], cc[i], k) + c[i]
    # Closure: the last row must come back to the start radius (within max_jump).
    total = np.full(m, np.inf)
    end = np.zeros(m, np.int64)
    for j, s in enumerate(starts):
        lo, hi = (max(s - k, 0), min(s + k + 1, R)) if k > 0 else (0, R)
        seg = D[n - 1, j, lo:hi] + np.abs(cc[0, lo:hi] - cc[0, s])
        end[j] = lo + int(np.argmin(seg))
        total[j] = float(seg.min())
    j = int(np.argmin(total))
    path = np.empty(n, np.int64)
    path[n - 1] = end[j]
    for i in range(n - 1, 0, -1):
        path[i - 1] = _best_predecessor(D[i - 1, j], int(path[i]), k, cc[i])
    radii = np.empty(n, np.int64)
    radii[order] = path
    return radii, float(total[j])


def segment(frame_rgb: np.ndarray, gaze_xy: np.ndarray | tuple[float, float],
            params: SegmentationParams | None = None) -> Segmentation:
    """Segment the object under the fixation ``gaze_xy`` (normalized) in ``frame_rgb`` (H, W, 3) uint8."""
    params = params or SegmentationParams()
    gaze = np.asarray(gaze_xy, dtype=np.float64).reshape(-1)
    _check_inputs(frame_rgb, gaze)
    H, W = frame_rgb.shape[:2]
    scale = min(1.0, params.work_width / W)
    if scale < 1.0:
        work = cv2.resize(frame_rgb, (max(int(round(W * scale)), 8), max(int(round(H * scale)), 8)),
                          interpolation=cv2.INTER_AREA)
    else:
        work = frame_rgb
    h, w = work.shape[:2]
    sx, sy = w / W, h / H
    cx, cy = gaze[0] * W * sx, gaze[1] * H * sy  # fixation at working resolution
    cx, cy = min(max(cx, 0.0), w - 1.0), min(max(cy, 0.0), h - 1.0)
    radius = max(int(params.max_radius * float(np.hypot(w, h))), params.half_window * 2 + 4)
    cues = cue_channels(work, params)
    fg_fix = None
    if params.region_weight > 0:  # background model in the 5th channel, warped with the cues
        cues[..., 4] = background_probability(cues, params)
        if params.region_model == "fixation":
            fix = fixation_foreground(cues, (cx, cy), params)
            if params.frame_reward > 0:
                fix = np.maximum(fix, params.frame_reward * (1.0 - cues[..., 4]))
            fg_fix, _ = to_polar(fix, (cx, cy), radius, params.n_angles)
    polar, inside = to_polar(cues, (cx, cy), radius, params.n_angles)
    pb = polar_boundary(polar[..., :4], inside, params)
    r_min = int(min(max(params.min_radius, params.half_window), radius - 2))
    cost = np.exp(-params.eta * pb)
    if params.region_weight > 0:
        bg = np.where(inside, polar[..., 4], 1.0)  # outside the frame counts as background
        cost = cost + polar_region_cost(bg, r_min, params, fg_fix)
    step = None
    if params.radial_eta > 0:
        gpolar = cv2.warpPolar(cue_gradients(cues, params), (radius, params.n_angles), (cx, cy), float(radius),
                               cv2.WARP_POLAR_LINEAR + cv2.INTER_LINEAR + cv2.WARP_FILL_OUTLIERS)
        pba = polar_radial_boundary(gpolar, inside, params)
        pba = 0.5 * (pba + np.roll(pba, 1, axis=0))  # between rows a - 1 and a
        step = params.jump_cost * np.exp(-params.radial_eta * pba)
    radii, total = closed_contour(cost, params, r_min=r_min, step_cost=step)

    theta = np.arange(params.n_angles) * (2 * np.pi / params.n_angles)
    xs = (cx + np.cos(theta) * radii) / sx
    ys = (cy + np.sin(theta) * radii) / sy
    contour = np.stack([np.clip(xs, 0, W - 1), np.clip(ys, 0, H - 1)], axis=1).astype(np.float32)
    mask8 = np.zeros((H, W), np.uint8)
    cv2.fillPoly(mask8, [np.round(contour).astype(np.int32).reshape(-1, 1, 2)], 1)
    mask = mask8.astype(bool)
    x0, y0 = np.floor(contour.min(axis=0)).astype(int)
    x1, y1 = np.ceil(contour.max(axis=0)).astype(int) + 1
    bbox = (int(max(x0, 0)), int(max(y0, 0)), int(min(x1, W)), int(min(y1, H)))
    return Segmentation(mask=mask, contour=contour, bbox=bbox, center=(cx / sx, cy / sy),
                        cost=total / params.n_angles)


def fixed_crop(frame_shape: tuple[int, ...], gaze_xy: np.ndarray | tuple[float, float],
               size_frac: float = 0.15) -> Segmentation:
    """Baseline: a square of side ``size_frac`` x frame width centred on the gaze, clipped to the frame."""
    H, W = frame_shape[:2]
    gaze = np.asarray(gaze_xy, dtype=np.float64).reshape(-1)
    cx, cy = gaze[0] * W, gaze[1] * H
    half = size_frac * W / 2
    x0, y0 = int(max(round(cx - half), 0)), int(max(round(cy - half), 0))
    x1, y1 = int(min(round(cx + half), W)), int(min(round(cy + half), H))
    mask = np.zeros((H, W), bool)
    mask[y0:y1, x0:x1] = True
    contour = np.array([[x0, y0], [x1 - 1, y0], [x1 - 1, y1 - 1], [x0, y1 - 1]], np.float32)
    return Segmentation(mask=mask, contour=contour, bbox=(x0, y0, x1, y1), center=(cx, cy), cost=float("nan"))


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks of the same shape (0 when both are empty)."""
    if a.shape != b.shape:
        raise ValueError(f"mask shapes differ: {a.shape} vs {b.shape}")
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0
