import cv2
import numpy as np
import pytest

from edge.recording import RecordingError
from sim_sources.scene import STYLES, SceneDescription, SyntheticScene

SIZE = (640, 360)


def _frame_of_layout(scene, layout_index):
    t = scene.desc.layout_starts[layout_index] + 1.0
    return int(np.searchsorted(scene.frame_times, t))


def test_layouts_have_five_distinct_objects_and_the_block_target(small_recording):
    scene = small_recording.video
    for b, lay in enumerate(scene.desc.layouts):
        objs = lay.objects()
        assert len(objs) >= 5 and len(set(objs)) == len(objs)
        targets = {m.object for m in small_recording.movements if scene.desc.layout_index(m.stimulus_start) == b}
        assert len(targets) == 1 and targets <= set(objs)


def test_masks_are_exact_and_objects_have_clear_boundaries(small_recording):
    scene = small_recording.video
    i = _frame_of_layout(scene, 1)
    frame = scene.frame(i, SIZE).astype(np.float32)
    lab = scene.label_map(i, SIZE)
    kernel = np.ones((5, 5), np.uint8)
    for obj in scene.objects_at(scene.frame_times[i]):
        mask = (lab == obj).astype(np.uint8)
        assert mask.sum() > 150, obj  # visible at 640x360
        np.testing.assert_array_equal(scene.object_mask(i, obj, SIZE), mask > 0)
        inner = cv2.erode(mask, kernel) > 0
        ring = (cv2.dilate(mask, kernel) > 0) & (lab == 0)
        contrast = np.abs(frame[inner].mean(0) - frame[ring].mean(0)).max()
        assert contrast > 20, (obj, contrast)  # colour step across the mask boundary
    assert set(np.unique(lab)) == {0, *scene.objects_at(scene.frame_times[i])}


def test_object_appearance_is_consistent_and_distinguishable(small_recording):
    scene = small_recording.video
    colour: dict[int, list[np.ndarray]] = {}
    for b in range(len(scene.desc.layouts)):
        i = _frame_of_layout(scene, b)
        frame, lab = scene.frame(i, SIZE), scene.label_map(i, SIZE)
        for obj in scene.objects_at(scene.frame_times[i]):
            sel = lab == obj
            if sel.sum() > 200:
                colour.setdefault(obj, []).append(frame[sel].astype(np.float32).mean(0))
    repeated = [v for v in colour.values() if len(v) > 1]
    assert repeated, "no object appears in two layouts"
    for v in repeated:  # the same object looks the same in another layout (lighting changes a little)
        assert np.abs(v[0] - v[1]).max() < 25
    means = {k: np.mean(v, 0) for k, v in colour.items()}
    keys = sorted(means)
    dists = [np.abs(means[a] - means[b]).max() for a in keys for b in keys if a < b]
    assert np.median(dists) > 30


def test_head_motion_moves_objects_and_lighting_varies(small_recording):
    scene = small_recording.video
    i = _frame_of_layout(scene, 0)
    obj = scene.objects_at(scene.frame_times[i])[0]
    c0 = np.argwhere(scene.object_mask(i, obj, SIZE)).mean(0)
    c1 = np.argwhere(scene.object_mask(i + 40, obj, SIZE)).mean(0)
    assert np.abs(c0 - c1).max() > 0.5  # pixels, 1.6 s later
    gains = np.array([scene.desc.gain(t) for t in np.linspace(0, 120, 50)])
    assert gains.std(0).min() > 0.005 and np.all(np.abs(gains - 1) < 0.2)


def test_sizes_errors_and_caching(small_recording):
    scene = small_recording.video
    assert scene.frame(0).shape == (1080, 1920, 3) and scene.frame(0, (320, 240)).shape == (240, 320, 3)
    assert scene.label_map(5, (320, 240)).shape == (240, 320)
    with pytest.raises(IndexError):
        scene.frame(len(scene.frame_times))
    with pytest.raises(ValueError):
        scene.frame(0, (4, 4))
    a = scene.frame(10, SIZE)
    for b in range(len(scene.desc.layouts)):  # evict the cache, re-render
        scene.frame(_frame_of_layout(scene, b), (200, 100))
    np.testing.assert_array_equal(scene.frame(10, SIZE), a)


def test_description_roundtrip_and_errors(small_recording):
    desc = small_recording.video.desc
    again = SyntheticScene(SceneDescription.from_dict(desc.to_dict()))
    np.testing.assert_array_equal(again.frame(123, SIZE), small_recording.video.frame(123, SIZE))
    d = desc.to_dict()
    d["layouts"][0]["objects"][0][0] = 99
    with pytest.raises(RecordingError, match="unknown object id"):
        SceneDescription.from_dict(d)
    d = desc.to_dict()
    del d["head"]
    with pytest.raises(RecordingError, match="head"):
        SceneDescription.from_dict(d)
    d = desc.to_dict()
    d["layout_starts"] = d["layout_starts"][:1]
    with pytest.raises(RecordingError, match="layout_starts"):
        SceneDescription.from_dict(d)


def test_every_object_has_anchors_inside_its_shape():
    from sim_sources.scene import Layout, Placement

    for oid, st in STYLES.items():
        desc = SceneDescription(0, 25.0, 1, 0.0, [Layout((Placement(oid, 960.0, 700.0, 20.0, 1.0),))],
                                np.zeros(1), {k: [0.0] for k in ("ax", "fx", "px", "ay", "fy", "py", "ar", "fr", "pr",
                                                                 "as", "fs", "ps")},
                                {k: [0.0] for k in ("ag", "fg", "pg", "ac", "fc", "pc")})
        lab = SyntheticScene(desc).label_map(0, (960, 540))  # half the reference resolution
        pl = desc.layouts[0].placements[0]
        for ax, ay in pl.anchors():
            for dx, dy in ((0, 0), (pl.anchor_radius() * 0.6, 0), (0, -pl.anchor_radius() * 0.6)):
                assert lab[int((ay + dy) / 2), int((ax + dx) / 2)] == oid, (st.name, ax, ay)


def test_prefetch_builds_a_layout_once_in_the_background_with_identical_frames(small_recording, monkeypatch):
    import threading

    import sim_sources.scene as scene_mod

    desc = small_recording.video.desc
    builds = []
    real = scene_mod.render_canvas

    def counting(d, li, size):
        builds.append((li, size))
        return real(d, li, size)

    monkeypatch.setattr(scene_mod, "render_canvas", counting)
    size = (320, 180)
    later = SyntheticScene(desc)
    t_next = float(desc.layout_starts[1]) + 0.01
    index = int(np.searchsorted(later.frame_times, t_next))
    assert later.prefetch(t_next, size) and not later.prefetch(t_next, size)  # second call: already building
    out = []
    threads = [threading.Thread(target=lambda: out.append(later.frame(index, size))) for _ in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert builds == [(1, size)]  # one build, shared by the prefetch and three waiting renders
    reference = real(desc, 1, size)
    assert all(np.array_equal(o, out[0]) for o in out)
    assert np.array_equal(later.canvas(1, size)[0], reference[0])
    fresh = SyntheticScene(desc)
    assert np.array_equal(fresh.frame(index, size), out[0])
    assert len(builds) == 2 and not fresh.prefetch(t_next, size)  # cached: nothing to build


def test_shadows_blurred_in_their_box_equal_the_whole_canvas_blur():
    """_apply_shadow blurs only around the shadows: the same pixels as blurring and applying the whole canvas,
    for shadows inside, at a border and at a corner of the canvas, and none."""
    from sim_sources.scene import _apply_shadow

    rng = np.random.default_rng(0)
    for sigma in (0.8, 3.0, 9.0):
        for box in ((70, 50, 40, 30), (0, 20, 30, 25), (170, 105, 30, 15), None):
            img = rng.integers(0, 256, (120, 200, 3), dtype=np.uint8)
            shadow = np.zeros((120, 200), np.uint8)
            if box is not None:
                x, y, w, h = box
                cv2.ellipse(shadow, (x + w // 2, y + h // 2), (w // 2, h // 2), 20, 0, 360, 255, -1)
            whole = cv2.GaussianBlur(shadow, (0, 0), sigma).astype(np.float32) * (0.35 / 255.0)
            expected = (img * (1.0 - whole[..., None])).astype(np.uint8)
            _apply_shadow(img, shadow, sigma)
            np.testing.assert_array_equal(img, expected)


def test_canvas_background_is_shared_read_only_and_unchanged_by_layouts(small_recording):
    from sim_sources.scene import _background, render_canvas

    desc = small_recording.video.desc
    bg = _background(int(desc.seed), (320, 180)).copy()
    a, lab_a = render_canvas(desc, 0, (320, 180))
    b, lab_b = render_canvas(desc, 1, (320, 180))
    shared = _background(int(desc.seed), (320, 180))
    assert not shared.flags.writeable
    np.testing.assert_array_equal(shared, bg)
    assert a.flags.writeable and not np.array_equal(a, b)  # objects and shadows differ by layout
    free = (lab_a == 0) & (lab_b == 0) & (a == bg).all(axis=2)
    assert free.mean() > 0.5  # away from objects and shadows the canvas is the background
