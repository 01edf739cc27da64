import cv2
import numpy as np
import pytest

from edge.patches import PAD_RGB, PatchParams, object_patch
from edge.segmentation import (
    Segmentation,
    SegmentationParams,
    _path_min,
    closed_contour,
    cue_channels,
    fixation_foreground,
    fixed_crop,
    iou,
    segment,
)

# the first version's contour and region settings (bounded uniform jumps, frame-level colour model only)
FIRST_VERSION = SegmentationParams(max_jump=4, jump_cost=0.03, radial_eta=0.0, region_model="frame",
                                   region_weight=0.5, frame_reward=0.0)


def _textured_scene(seed: int = 0, W: int = 1920, H: int = 1080):
    """Wood-like textured table with a few flat-coloured objects; returns frame and object masks."""
    rng = np.random.default_rng(seed)
    grain = cv2.resize(rng.standard_normal((64, 12)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
    fine = cv2.GaussianBlur(rng.standard_normal((H, W)).astype(np.float32), (0, 0), 1.5)
    img = np.array([178, 160, 138], np.float32) * (1 + 0.06 * grain[..., None] + 0.05 * fine[..., None])
    masks = []
    for (cx, cy), (ax, ay), colour in (((500, 600), (150, 110), (200, 40, 40)), ((1300, 450), (90, 170), (40, 90, 200)),
                                       ((1000, 850), (200, 80), (60, 160, 70))):
        m = np.zeros((H, W), np.uint8)
        cv2.ellipse(m, (cx, cy), (ax, ay), 20, 0, 360, 1, -1)
        img[m > 0] = np.array(colour, np.float32) * (1 + 0.03 * fine[m > 0][:, None])
        masks.append(m > 0)
    return np.clip(img, 0, 255).astype(np.uint8), masks


def test_segments_flat_objects_on_texture():
    frame, masks = _textured_scene()
    H, W = frame.shape[:2]
    for m in masks:
        ys, xs = np.nonzero(m)
        seg = segment(frame, (xs.mean() / W + 0.004, ys.mean() / H - 0.006))
        assert seg.mask.shape == (H, W) and seg.mask.dtype == bool
        assert iou(seg.mask, m) > 0.85
        x0, y0, x1, y1 = seg.bbox
        assert x0 <= xs.min() + 10 and x1 >= xs.max() - 10 and y0 <= ys.min() + 10 and y1 >= ys.max() - 10


def test_boundary_only_mode_also_works():
    frame, masks = _textured_scene(1)
    ys, xs = np.nonzero(masks[0])
    seg = segment(frame, (xs.mean() / 1920, ys.mean() / 1080), SegmentationParams(region_weight=0.0))
    assert iou(seg.mask, masks[0]) > 0.8


def test_iou_on_generator_frames_beats_fixed_crop(small_recording):
    from peers.evaluation.vision import truth_fixations

    rec = small_recording
    tf = truth_fixations(rec)
    pick = np.linspace(0, len(tf["objects"]) - 1, 14).round().astype(int)
    ious, crops = [], []
    for i in pick:
        t, x, y = tf["points"][i]
        fi = int(np.searchsorted(rec.video.frame_times, t, side="right") - 1)
        frame = rec.video.frame(fi)
        truth = rec.truth.masks(fi, int(tf["objects"][i]), None)
        ious.append(iou(segment(frame, np.clip([x, y], 0, 1)).mask, truth))
        crops.append(iou(fixed_crop(frame.shape, np.clip([x, y], 0, 1)).mask, truth))
    # full-subject figure (gazegrasp vision-eval) is ~0.75-0.77 (this sample: 0.75); a 14-fixation sample
    # gets a safety margin
    assert np.mean(ious) > 0.65
    assert np.mean(ious) > np.mean(crops) + 0.3


def _thin_scene(seed: int, angle: float):
    """A grey fork-handle-like bar (260 x 22 px at 1080p, the colour of the generator's cutlery) on the wood
    table next to a white paper sheet; returns frame, bar mask and a fixation a third along the bar, 4 px
    off its axis (tracker error)."""
    frame, _ = _textured_scene(seed)
    img = frame.astype(np.float32)
    H, W = frame.shape[:2]
    paper = np.zeros((H, W), np.uint8)
    cv2.fillPoly(paper, [np.array([[200, 150], [700, 120], [740, 500], [230, 520]], np.int32)], 1)
    img[paper > 0] = (238, 236, 228)
    c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
    pts = np.array([[-150, -11], [110, -11], [110, 11], [-150, 11]], float) @ np.array([[c, s], [-s, c]]) + (900, 300)
    m = np.zeros((H, W), np.uint8)
    cv2.fillPoly(m, [np.round(pts).astype(np.int32)], 1)
    img[m > 0] = (195, 195, 205)
    p = pts[0] + (pts[1] - pts[0]) * 0.35 + (pts[3] - pts[0]) * 0.5 + np.array([0.0, 4.0])
    return np.clip(img, 0, 255).astype(np.uint8), m > 0, (p[0] / W, p[1] / H)


@pytest.mark.parametrize("seed,angle", [(0, 20.0), (1, -35.0), (2, 70.0), (3, 0.0)])
def test_thin_elongated_object_is_followed(seed, angle):
    frame, truth, gaze = _thin_scene(seed, angle)
    assert iou(segment(frame, gaze).mask, truth) > 0.75
    # the first version (max_jump 4 px per row, uniform jump cost, frame colour model) stopped near the
    # fixation (IoU 0.49-0.64 on these bars)
    assert iou(segment(frame, gaze, FIRST_VERSION).mask, truth) < 0.7


def test_path_min_matches_brute_force():
    rng = np.random.default_rng(1)
    R = 30
    prev = rng.uniform(0, 5, (2, R)).astype(np.float32)
    prev[0, 3:7] = np.inf
    step = rng.uniform(0.0, 1.0, R).astype(np.float32)
    cum = np.concatenate([[0.0], np.cumsum(step[:-1])]).astype(np.float32)
    for k in (0, 1, 3):
        got = _path_min(prev, cum, k)
        want = np.full_like(prev, np.inf)
        for r in range(R):
            for q in range(R):
                if k == 0 or abs(r - q) <= k:
                    want[:, r] = np.minimum(want[:, r], prev[:, q] + abs(cum[r] - cum[q]))
        np.testing.assert_allclose(got, want, rtol=1e-5)


def test_closed_contour_takes_cheap_radial_cuts_only():
    """A circle at r = 10 with a one-row-wide spike to r = 40 (a thin object's tip): the spike is taken when
    the radial cuts along its sides are cheap (radial edges), not when every radial pixel costs jump_cost."""
    n, R = 90, 60
    truth = np.full(n, 10)
    truth[30:33] = 40
    cost = np.ones((n, R))
    cost[np.arange(n), truth] = 0.0
    cost[30:33, 10] = 0.6  # cutting the spike off is cheaper than the edgeless rows, dearer than its tip
    params = SegmentationParams(n_angles=n, max_jump=0, jump_cost=1.0)
    step = np.ones((n, R))
    step[[30, 33], 10:40] = 0.01  # radial edges along both sides of the spike
    radii, total = closed_contour(cost, params, r_min=3, step_cost=step)
    np.testing.assert_array_equal(radii, truth)
    assert total == pytest.approx(2 * 30 * 0.01, abs=1e-3)
    radii_uniform, _ = closed_contour(cost, params, r_min=3)
    assert np.all(radii_uniform == 10)


def test_fixation_foreground_is_the_fixated_colour():
    frame, masks = _textured_scene(3)
    work = cv2.resize(frame, (480, 270), interpolation=cv2.INTER_AREA)
    params = SegmentationParams()
    small = [cv2.resize(m.astype(np.uint8), (480, 270), interpolation=cv2.INTER_NEAREST) > 0 for m in masks]
    ys, xs = np.nonzero(small[1])
    fg = fixation_foreground(cue_channels(work, params), (float(xs.mean()), float(ys.mean())), params)
    assert fg.shape == (270, 480) and 0.0 <= fg.min() and fg.max() <= 1.0
    assert fg[small[1]].mean() > 0.8  # the fixated (blue) object
    assert fg[small[0]].mean() < 0.1 and fg[small[2]].mean() < 0.1  # other objects: rare but not fixated
    table = ~(small[0] | small[1] | small[2])
    assert fg[table].mean() < 0.1


def test_gaze_at_frame_corner_and_small_frames():
    frame, _ = _textured_scene(2, W=320, H=240)
    for g in ((0.0, 0.0), (1.0, 1.0), (0.0, 1.0)):
        seg = segment(frame, g)
        assert seg.mask.shape == (240, 320)
        gx, gy = min(int(g[0] * 320), 319), min(int(g[1] * 240), 239)
        assert seg.area > 0
        x0, y0, x1, y1 = seg.bbox
        assert 0 <= x0 <= gx < x1 <= 320 and 0 <= y0 <= gy < y1 <= 240


@pytest.mark.parametrize("bad", [
    np.zeros((100, 100), np.uint8), np.zeros((100, 100, 3), np.float32), np.zeros((4, 4, 3), np.uint8)])
def test_rejects_bad_frames(bad):
    with pytest.raises(ValueError, match="frame"):
        segment(bad, (0.5, 0.5))


@pytest.mark.parametrize("gaze", [(np.nan, 0.5), (1.2, 0.5), (-0.1, 0.2), (0.1, 0.2, 0.3)])
def test_rejects_bad_gaze(gaze):
    with pytest.raises(ValueError, match="gaze"):
        segment(np.zeros((100, 100, 3), np.uint8), gaze)


def test_uniform_step_path_min_is_the_windowed_cone_minimum():
    rng = np.random.default_rng(0)
    prev = rng.uniform(0, 1, (3, 40))
    prev[1, 5:9] = np.inf
    for k, lam in ((1, 0.1), (3, 0.05), (4, 0.0)):
        got = _path_min(prev, lam * np.arange(prev.shape[1], dtype=np.float64), k)
        want = np.full_like(prev, np.inf)
        for d in range(-k, k + 1):
            shifted = np.full_like(prev, np.inf)
            if d >= 0:
                shifted[:, :prev.shape[1] - d] = prev[:, d:]
            else:
                shifted[:, -d:] = prev[:, :d]
            want = np.minimum(want, shifted + lam * abs(d))
        np.testing.assert_allclose(got, want)


def test_closed_contour_follows_a_cheap_closed_path_and_wraps():
    n, R = 90, 60
    theta = np.arange(n) * 2 * np.pi / n
    truth = np.round(30 + 8 * np.sin(2 * theta + 0.7)).astype(int)  # smooth, |dr| <= 2 per row
    cost = np.ones((n, R))
    cost[np.arange(n), truth] = 0.0
    cost[: n // 3, 10] = 0.0  # a tempting open path that cannot close
    radii, total = closed_contour(cost, SegmentationParams(n_angles=n, max_jump=4, jump_cost=0.0), r_min=3)
    np.testing.assert_array_equal(radii, truth)
    assert total == pytest.approx(0.0)
    assert abs(int(radii[0]) - int(radii[-1])) <= 4


def test_closed_contour_respects_floor():
    cost = np.ones((32, 30))
    cost[:, 5] = 0.0
    cost[:, 20] = 0.1
    radii, _ = closed_contour(cost, SegmentationParams(n_angles=32), r_min=np.full(32, 10))
    assert np.all(radii == 20)


def test_params_validation():
    with pytest.raises(ValueError):
        SegmentationParams(n_angles=4)
    with pytest.raises(ValueError):
        SegmentationParams(max_jump=-1)
    with pytest.raises(ValueError):
        SegmentationParams(region_model="grabcut")
    with pytest.raises(ValueError):
        SegmentationParams(frame_reward=1.5)
    with pytest.raises(ValueError):
        PatchParams(background="blur")


def _seg_box(shape, box):
    H, W = shape[:2]
    x0, y0, x1, y1 = box
    mask = np.zeros((H, W), bool)
    mask[max(y0, 0):y1, max(x0, 0):x1] = True
    return Segmentation(mask, np.zeros((4, 2), np.float32), box, ((x0 + x1) / 2, (y0 + y1) / 2), 0.0)


def test_patch_is_square_with_margin_inside_frame():
    frame = np.random.default_rng(0).integers(0, 255, (400, 600, 3), dtype=np.uint8)
    patch = object_patch(frame, _seg_box(frame.shape, (200, 100, 300, 150)), margin=0.1,
                         params=PatchParams(background="keep"))
    assert patch.shape == (120, 120, 3) and patch.dtype == np.uint8
    # bbox centre (250, 125), side 120 -> x 190..310, y 65..185: a plain crop
    np.testing.assert_array_equal(patch, frame[65:185, 190:310])


def test_patch_at_frame_borders_is_padded_and_object_stays_centred():
    frame = np.full((300, 400, 3), 200, np.uint8)
    frame[:50, :60] = (10, 20, 30)
    keep = PatchParams(background="keep")
    patch = object_patch(frame, _seg_box(frame.shape, (0, 0, 60, 50)), margin=0.5, params=keep)
    assert patch.shape == (120, 120, 3)
    # square 120 around centre (30, 25): x -30..90, y -35..85
    np.testing.assert_array_equal(patch[0, 0], PAD_RGB)
    np.testing.assert_array_equal(patch[35 + 10, 30 + 10], (10, 20, 30))
    np.testing.assert_array_equal(patch[100, 100], (200, 200, 200))
    bottom_right = object_patch(frame, _seg_box(frame.shape, (380, 290, 400, 300)), margin=0.0, params=keep)
    assert bottom_right.shape == (20, 20, 3)
    np.testing.assert_array_equal(bottom_right[-1, -1], PAD_RGB)


def test_patch_background_grey_keeps_only_the_mask():
    assert PatchParams().background == "grey"
    frame = np.full((200, 200, 3), 50, np.uint8)
    mask = np.zeros((200, 200), bool)
    mask[80:120, 80:120] = True
    seg = Segmentation(mask, np.zeros((4, 2), np.float32), (80, 80, 120, 120), (100.0, 100.0), 0.0)
    patch = object_patch(frame, seg, params=PatchParams(margin=0.5, background="grey", mask_dilate=0))
    assert patch.shape == (80, 80, 3)
    np.testing.assert_array_equal(patch[0, 0], PAD_RGB)
    np.testing.assert_array_equal(patch[40, 40], (50, 50, 50))


def test_patch_of_degenerate_segmentation_has_min_side():
    frame = np.zeros((100, 100, 3), np.uint8)
    patch = object_patch(frame, _seg_box(frame.shape, (50, 50, 51, 51)))
    assert patch.shape == (16, 16, 3)
