import numpy as np
import pytest

from edge.fixations import FixationDetector, FixationParams, GazeTrack, fixations_offline, window_volatility
from edge.ticks import SignalError

GAZE_FS = 100.0


def _gaze(seconds: float = 40.0, seed: int = 0):
    """Fixations of 0.4-1.2 s at random targets, 40 ms saccades between them, small noise; some blinks."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * GAZE_FS)) / GAZE_FS + 0.003
    xy = np.zeros((len(t), 2))
    valid = np.ones(len(t), bool)
    i, target = 0, rng.uniform(0.2, 0.8, 2)
    while i < len(t):
        n_fix = int(rng.uniform(0.4, 1.2) * GAZE_FS)
        xy[i:i + n_fix] = target + rng.normal(0, 0.003, (min(n_fix, len(t) - i), 2))
        i += n_fix
        new = rng.uniform(0.2, 0.8, 2)
        n_sac = 4
        steps = min(n_sac, len(t) - i)
        if steps > 0:
            xy[i:i + steps] = target + (new - target) * np.linspace(0.25, 1, n_sac)[:steps, None]
        i += n_sac
        target = new
    for b in rng.integers(0, len(t) - 20, size=8):
        valid[b:b + 15] = False
        xy[b:b + 15] = -1.0
    return t, xy, valid


def _onsets(tick_t: np.ndarray, seed: int = 1):
    rng = np.random.default_rng(seed)
    active = np.zeros(len(tick_t), bool)
    for s in rng.uniform(2, tick_t[-1] - 1, size=15):
        active[(tick_t >= s) & (tick_t < s + rng.uniform(0.05, 0.4))] = True
    ids = np.cumsum(active & ~np.concatenate([[False], active[:-1]]))
    return active, ids


def _run_online(t, xy, valid, tick_t, active, ids, seed=2, resets=(), max_ticks=8):
    det = FixationDetector()
    rng = np.random.default_rng(seed)
    parts, starts, ends, g = [], [], [], 0
    i = 0
    while i < len(tick_t):
        n = int(rng.integers(1, max_ticks))
        idx = np.arange(i, min(i + n, len(tick_t)))
        if i in resets:
            ends += det.reset()
        hi = int(np.searchsorted(t, tick_t[idx[-1]], side="right"))
        if hi > g:  # gaze pushed up to the last tick's time, in random pieces
            cut = int(rng.integers(g, hi + 1))
            for a, b in ((g, cut), (cut, hi)):
                if b > a:
                    det.push_gaze(t[a:b], xy[a:b], valid[a:b])
            g = hi
        tr, s, e = det.tick(tick_t[idx], active[idx], ids[idx])
        parts.append(tr)
        starts += s
        ends += e
        i += n
    return GazeTrack.concatenate(parts), starts, ends


def test_window_volatility_matches_direct():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, (50, 2))
    v, cx, cy = window_volatility(pts, np.array([0, 10, 49, 5]), np.array([30, 12, 50, 5]))
    for k, (a, b) in enumerate([(0, 30), (10, 12), (49, 50)]):
        w = pts[a:b]
        c = w.mean(axis=0)
        assert v[k] == pytest.approx(np.mean(np.linalg.norm(w - c, axis=1)), rel=1e-12)
        assert (cx[k], cy[k]) == pytest.approx(tuple(c), rel=1e-12)
    assert np.isnan(v[3])


def test_online_equals_offline_and_thresholds():
    t, xy, valid = _gaze()
    tick_t = np.arange(1, 4000) * 0.01
    active, ids = _onsets(tick_t)
    track, starts, ends = fixations_offline(t, xy, valid, tick_t, active, ids)
    on_track, on_starts, on_ends = _run_online(t, xy, valid, tick_t, active, ids)
    for f in ("volatility", "threshold", "x", "y", "confidence"):
        np.testing.assert_array_equal(getattr(on_track, f), getattr(track, f), err_msg=f)
    assert on_starts == starts and on_ends == ends
    assert len(starts) >= 8
    # the windows of many ticks per call (a 300 ms chunk has 30) are evaluated together: the same numbers
    on30 = _run_online(t, xy, valid, tick_t, active, ids, seed=3, max_ticks=40)
    for f in ("volatility", "threshold", "x", "y", "confidence"):
        np.testing.assert_array_equal(getattr(on30[0], f), getattr(track, f), err_msg=f)
    assert on30[1] == starts and on30[2] == ends
    # threshold: 40th percentile of the finite volatility of the last 30 s, updated every 50 ticks
    p = FixationParams()
    for g in (100, 150, 1000, 3500):
        h = track.volatility[max(g - 3000, 0):g]
        h = h[np.isfinite(h)]
        if len(h) < 100:  # less than min_history_s of defined volatility: no threshold yet
            assert np.isnan(track.threshold[g - 1])
            continue
        assert track.threshold[g - 1] == np.percentile(h, 40)
        assert track.threshold[g + 10] == track.threshold[g - 1]
    assert np.isnan(track.threshold[:p.min_history_ticks() - 1]).all()
    # every start is during an onset, below threshold; ends follow their start
    for s in starts:
        i = int(round(s.t / 0.01)) - 1
        assert active[i] and s.dispersion < s.threshold and s.onset_id == ids[i]
        assert 0 <= s.x <= 1 and 0 <= s.y <= 1 and s.start <= s.t and s.duration == s.t - s.start
    for e in ends:
        (s,) = [s for s in starts if s.id == e.id]
        assert e.ended and e.duration >= s.duration


def test_invalid_gaze_never_fixates():
    t, xy, valid = _gaze(20.0)
    tick_t = np.arange(1, 2000) * 0.01
    active = np.ones(len(tick_t), bool)
    ids = np.ones(len(tick_t), int)
    blink = (t > 5) & (t < 15)
    valid2 = valid & ~blink
    xy2 = xy.copy()
    xy2[blink] = 0.5  # perfectly stable coordinates, but flagged invalid
    track, starts, _ = fixations_offline(t, xy2, valid2, tick_t, active, ids)
    in_blink = (tick_t > 5.01) & (tick_t < 15)
    assert np.isnan(track.volatility[in_blink]).all()
    assert not any(5.01 < s.t < 15 for s in starts)
    # NaN coordinates with valid=True are treated as invalid
    xy3 = xy.copy()
    xy3[blink] = np.nan
    track3, starts3, _ = fixations_offline(t, xy3, valid, tick_t, active, ids)
    assert np.isnan(track3.volatility[in_blink]).all()
    det = FixationDetector()
    det.push_gaze(t[:10], xy3[:10], valid[:10])
    assert det.rejected_gaze == 0
    det.push_gaze(t[600:610], xy3[600:610], valid[600:610])
    assert det.rejected_gaze == 10


def test_fixation_started_before_onset_reports_duration():
    t = np.arange(0, 10, 0.01) + 0.005
    rng = np.random.default_rng(0)
    xy = rng.uniform(0.1, 0.9, (len(t), 2))  # wandering gaze (high volatility) ...
    stable = (t > 6.0) & (t < 8.0)
    xy[stable] = [0.3, 0.6] + rng.normal(0, 0.001, (stable.sum(), 2))  # ... then a 2 s fixation
    tick_t = np.arange(1, 1000) * 0.01
    active = (tick_t >= 7.0) & (tick_t < 7.2)
    ids = active.astype(int)
    _, starts, ends = fixations_offline(t, xy, np.ones(len(t), bool), tick_t, active, ids)
    assert len(starts) == 1 and len(ends) == 1
    s = starts[0]
    # below threshold since shortly after 6.0 s (the 40th percentile of wandering gaze is high)
    assert s.t == pytest.approx(7.0) and 6.0 < s.start < 6.3
    assert (s.x, s.y) == pytest.approx((0.3, 0.6), abs=0.003) and s.onset_id == 1
    assert ends[0].start == s.start and 7.9 < ends[0].start + ends[0].duration < 8.3


def test_reset_ends_open_fixation_like_offline_segments():
    t, xy, valid = _gaze()
    tick_t = np.arange(1, 4000) * 0.01
    active = np.ones(len(tick_t), bool)
    ids = np.ones(len(tick_t), int)
    seg = np.zeros(len(tick_t), bool)
    seg[[1000, 2500]] = True
    _, starts, ends = fixations_offline(t, xy, valid, tick_t, active, ids, segment_start=seg)
    # online: reset at the same ticks (push boundaries at those ticks)
    det = FixationDetector()
    on_s, on_e = [], []
    g = 0
    for i in range(len(tick_t)):
        if seg[i]:
            on_e += det.reset()
        hi = int(np.searchsorted(t, tick_t[i], side="right"))
        if hi > g:
            det.push_gaze(t[g:hi], xy[g:hi], valid[g:hi])
            g = hi
        _, s, e = det.tick(tick_t[i:i + 1], active[i:i + 1], ids[i:i + 1])
        on_s += s
        on_e += e
    assert on_s == starts and on_e == ends


def test_bad_gaze():
    det = FixationDetector()
    det.push_gaze(np.array([1.0, 1.01]), np.zeros((2, 2)), np.ones(2, bool))
    with pytest.raises(SignalError, match="backwards"):
        det.push_gaze(np.array([1.005]), np.zeros((1, 2)), np.ones(1, bool))
    with pytest.raises(SignalError, match="shapes"):
        det.push_gaze(np.array([2.0]), np.zeros((2, 2)), np.ones(1, bool))
    with pytest.raises(SignalError, match="increasing"):
        det.push_gaze(np.array([3.0, 3.0]), np.zeros((2, 2)), np.ones(2, bool))


def test_gaze_buffer_bounded_without_ticks_and_empty_inputs():
    det = FixationDetector()
    t = np.arange(60_000) / 100.0
    for i in range(0, len(t), 10):
        det.push_gaze(t[i:i + 10], np.full((10, 2), 0.5), np.ones(10, bool))
    assert len(det._t) < 1000
    track, s, e = det.tick(np.array([599.99]), np.array([True]), np.array([1]))
    assert np.isfinite(track.volatility[0]) and s == [] and e == []
    tr, s, e = fixations_offline(np.zeros(0), np.zeros((0, 2)), np.zeros(0, bool), np.zeros(0), np.zeros(0, bool),
                                 np.zeros(0, int))
    assert len(tr.volatility) == 0 and s == [] and e == []
    tr, s, e = fixations_offline(np.zeros(0), np.zeros((0, 2)), np.zeros(0, bool), np.arange(1, 50) * 0.01,
                                 np.ones(49, bool), np.ones(49, int))
    assert np.isnan(tr.volatility).all() and s == []
