"""The fusion pipeline's scheduling core: watermark, bounded wait, stale streams, reordering, rejections,
clock maps, the vision worker off the tick path, majority vote. Deterministic: all times are injected."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.majority_vote import PAPER_K, MajorityVote, MajorityVoteParams, majority_vote_batch
from edge.pipeline import FusionPipeline, PipelineEvents, PipelineParams
from edge.vision_jobs import VirtualLatencyWorker, decode_frame
from peers.runtime.loopback import wait_for
from tests.pipeline_stages import TinyFrontEnd, TinyPredictor

FS = 1000.0
C = 2


def make_session(duration=3.0, seed=0):
    """EMG active in [1, 2) s, gaze still at (0.3, 0.6) in [0.7, 2.3) s, moving elsewhere."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration * FS)) / FS
    amp = np.where((t >= 1.0) & (t < 2.0), 1.0, 0.1)
    emg = (amp[:, None] * np.sign(rng.standard_normal((len(t), C)))).astype(np.float32)
    gt = np.arange(int(duration * 100)) / 100.0
    still = (gt >= 0.7) & (gt < 2.3)
    gxy = np.where(still[:, None], [0.3, 0.6], rng.uniform(0, 1, (len(gt), 2)))
    return t, emg, gt, gxy


def pipeline(k=1, worker=None, describe=None, **params):
    fe = TinyFrontEnd(FS, C)
    pred = TinyPredictor()
    worker = worker or VirtualLatencyWorker(describe or (lambda f, xy: np.array([7.0, 1.0], np.float32)), 0.0)
    p = FusionPipeline(fe, pred, worker, FS, C, PipelineParams(vote=MajorityVoteParams(k), **params),
                       frame_fetch=lambda tt: np.zeros((4, 4, 3), np.uint8))
    return p, fe, pred


def replay(p, t, emg, gt, gxy, emg_delay=0.002, gaze_delay=0.004, gaze_until=np.inf, emg_until=np.inf,
           t_end=None, frames=None, emg_clock=0.0, gaze_clock=0.0):
    """Push 10 ms EMG chunks and gaze samples in arrival order, poll every 5 ms."""
    ev = PipelineEvents()
    arrivals = []
    for i in range(0, len(t), 10):
        if t[i] < emg_until:
            arrivals.append((t[i + 9] + emg_delay, 0, i))
    for j in range(len(gt)):
        if gt[j] < gaze_until:
            arrivals.append((gt[j] + gaze_delay, 1, j))
    for f, (ft, _frame) in enumerate(frames or []):
        arrivals.append((ft + 0.02, 2, f))
    t_end = t[-1] + 0.5 if t_end is None else t_end
    arrivals += [(x, 3, 0) for x in np.arange(t[0], t_end, 0.005)]
    for now, kind, i in sorted(arrivals):
        if kind == 0:
            ev.extend(p.push_emg(t[i] + emg_clock, emg[i:i + 10], now))
        elif kind == 1:
            ev.extend(p.push_gaze(gt[i:i + 1] + gaze_clock, gxy[i:i + 1], [True], now))
        elif kind == 2:
            ev.extend(p.push_frame(frames[i][0], frames[i][1], now))
        else:
            ev.extend(p.poll(now))
    return ev


def test_commands_every_step_follow_the_movement_and_fixation_drives_the_visual_cue():
    t, emg, gt, gxy = make_session()
    p, fe, pred = pipeline()
    ev = replay(p, t, emg, gt, gxy)
    cmds = [c for c in ev.commands if not c.safe]
    times = np.array([c.t for c in cmds])
    # one command per 10 ms of EMG once the 200 ms window is full, in order, none lost
    assert len(cmds) == len(np.arange(0.199, 3.0, 0.01))
    assert np.allclose(np.diff(times), 0.01)
    assert [c.seq for c in ev.commands] == list(range(len(ev.commands)))
    g = np.array([c.grasp for c in cmds])
    active = (times >= 1.2) & (times < 2.0)
    assert np.all(g[(times >= 0.2) & (times < 1.0)] == 0)
    assert len(ev.fixations) == 1 and ev.fixations[0].x == pytest.approx(0.3)
    # the fixation's feature (first value 7) decides the active class after it was detected
    t_fix = ev.fixations[0].t
    assert 1.0 <= t_fix < 1.2
    assert np.all(g[active] == 7)
    cues = {c.cues for c in cmds if c.t > t_fix + 0.011}
    assert cues == {("emg", "cnn")}
    assert all(c.cues == ("emg",) for c in cmds if c.t < t_fix)
    assert all(c.status == "ok" for c in cmds)
    assert p.rejected_total() == 0 and ev.alerts[0].kind == "live"


def test_watermark_gaze_is_handed_over_before_the_emg_it_belongs_to():
    t, emg, gt, gxy = make_session(2.0)
    # gaze arrives 30 ms after capture, EMG after 2 ms: EMG must wait for it (bounded wait is 50 ms)
    p, fe, _ = pipeline()
    ev = replay(p, t, emg, gt, gxy, emg_delay=0.002, gaze_delay=0.030)
    emg_pushes = [(a, b) for k, a, b in fe.log if k == "emg"]
    # TinyFrontEnd asserts that no gaze sample comes after the EMG it belongs to; none was rejected as late,
    # so every gaze sample was handed over in order with its EMG
    assert sum(b - a + 1 / FS for a, b in emg_pushes) == pytest.approx(2.0, abs=1e-6)
    lat = np.array([c.latency_s for c in ev.commands if not c.safe])
    assert 0.015 < np.median(lat) < 0.035  # waited for the gaze (28 ms later, 9 ms lookahead), not the 50 ms bound
    assert p.rejected_total() == 0


def test_device_times_far_in_the_past_keep_every_gaze_sample():
    """Device times taken as they are (no clock map) an hour behind ``now``: pending gaze is aged by its
    arrival, so none is dropped as unaligned while its EMG comes; the fixation is found as on time."""
    t, emg, gt, gxy = make_session()
    p, fe, _ = pipeline()
    ev = replay(p, t, emg, gt, gxy, emg_clock=-3600.0, gaze_clock=-3600.0)
    assert p.rejected_total() == 0, p.health(t[-1])
    pushed = sum(int(round((b - a) * 100)) + 1 for k, a, b in fe.log if k == "gaze")
    assert pushed == len(gt)
    assert len(ev.fixations) == 1 and 1.0 <= ev.fixations[0].t + 3600.0 < 1.2


def test_gaze_without_emg_is_dropped_as_unaligned_max_pending_s_after_its_arrival():
    t, emg, gt, gxy = make_session(4.0)
    p, fe, _ = pipeline(max_pending_s=0.5, stale_after_s=10.0)
    replay(p, t, emg, gt, gxy, emg_until=1.0, t_end=4.0)  # the armband stops at 1 s, the glasses go on
    rejected = p.streams["gaze"].rejected
    assert set(rejected) == {"unaligned"}
    # gaze up to ~1.0 s went to the front end with its EMG; what arrived after it until 0.5 s before the end
    # (4.0 s) was dropped, the last ~0.5 s is still pending
    assert abs(rejected["unaligned"] - (3.5 - 1.0) * 100) <= 3
    assert abs(p.health(4.0)["queues"]["gaze"] - 0.5 * 100) <= 3


def test_bounded_wait_then_glasses_stale_then_back():
    t, emg, gt, gxy = make_session(4.0)
    p, fe, pred = pipeline(max_wait_s=0.05, stale_after_s=0.25)
    # the glasses stop at 1.5 s (during the movement, after the fixation) and come back at 2.5 s
    ev = PipelineEvents()
    ev.extend(replay(p, t[:1500], emg[:1500], gt[:150], gxy[:150], t_end=1.5))
    mid = replay(p, t[1500:2500], emg[1500:2500], gt[:0], gxy[:0], t_end=2.5)
    mid_cmds = [c for c in mid.commands if not c.safe]
    # commands never stop: one per 10 ms while the glasses are silent, none lost, none safe
    assert len(ev.commands) + len(mid_cmds) == len(np.arange(0.199, 2.5, 0.01))
    assert len(mid_cmds) >= 100 and not any(c.safe for c in ev.commands + mid.commands)
    lat = np.array([c.latency_s for c in mid_cmds])
    assert lat.max() <= 0.05 + 0.005 + 1e-9  # bounded wait (+ poll period)
    stale = [a for a in mid.alerts if a.stream == "gaze" and a.kind == "stale"]
    assert len(stale) == 1 and 1.74 <= stale[0].t <= 1.76
    after = [c for c in mid_cmds if c.emitted > stale[0].t]
    assert after and all(c.cues == ("emg",) and c.status == "glasses_stale" for c in after)
    assert pred.visual_log[-1] is None and p.visual_fixation is None
    assert all(c.grasp == 1 for c in after if c.t < 1.99)  # EMG-only decision
    back = replay(p, t[2500:], emg[2500:], gt[250:], gxy[250:], t_end=4.01)
    assert [(a.stream, a.kind) for a in back.alerts] == [("gaze", "resumed")]
    assert all(a.kind == "live" for a in ev.alerts)
    resumed = [c for c in back.commands if c.emitted > back.alerts[0].t + 0.01]
    assert len(resumed) > 140 and all(c.status == "ok" for c in resumed)
    assert p.health(4.01)["mode"] == "fusion"


def test_armband_stale_gives_safe_commands_holding_the_grasp_and_an_alert_then_recovers():
    t, emg, gt, gxy = make_session(4.0)
    p, _, _ = pipeline(k=5)
    ev = replay(p, t, emg, gt, gxy, emg_until=1.5, t_end=2.0)
    normal = [c for c in ev.commands if not c.safe]
    safe = [c for c in ev.commands if c.safe]
    alerts = [a for a in ev.alerts if a.stream == "emg" and a.kind == "stale"]
    assert len(alerts) == 1 and 1.74 <= alerts[0].t <= 1.76
    assert normal[-1].t == pytest.approx(1.499)
    assert safe and all(c.grasp == normal[-1].grasp == 7 and c.status == "armband_stale" and c.cues == ()
                        for c in safe)
    gaps = np.diff([c.emitted for c in safe])
    assert np.allclose(gaps, 0.01, atol=0.0051)  # paced every tick (poll every 5 ms)
    assert p.health(2.0)["mode"] == "safe"
    back = replay(p, t[2500:], emg[2500:], gt[250:], gxy[250:], t_end=4.5)
    assert any(a.kind == "resumed" and a.stream == "emg" for a in back.alerts)
    cmds = [c for c in back.commands if not c.safe]
    assert cmds and cmds[-1].grasp == 0 and len(p.vote) <= 5


def test_safe_commands_when_the_armband_never_shows_up_after_a_grace_period():
    p, _, _ = pipeline()
    ev = PipelineEvents()
    for now in np.arange(0, 0.5, 0.005):
        ev.extend(p.poll(float(now)))
    assert ev.commands and all(c.safe and c.grasp == 0 for c in ev.commands)
    assert min(c.emitted for c in ev.commands) > 0.25
    assert [(a.stream, a.kind) for a in ev.alerts] == [("emg", "stale"), ("gaze", "stale")]


def test_out_of_order_chunks_are_reordered_and_bad_input_is_counted_not_raised():
    t, emg, gt, gxy = make_session(1.0)
    p, fe, _ = pipeline()
    p.push_gaze(gt, gxy, np.ones(len(gt), bool), now=0.0)  # all gaze known in advance
    order = list(range(0, 1000, 10))
    order[10], order[11] = order[11], order[10]  # chunk 11 arrives before chunk 10
    now = 0.0
    for i in order:
        now = max(now, t[i + 9] + 0.001)
        p.push_emg(t[i], emg[i:i + 10], now)
    p.push_emg(t[500], emg[500:510], now)  # duplicate: late
    bad = emg[0:10].copy()
    bad[3, 1] = np.nan
    p.push_emg(1.0, bad, now)  # NaN
    p.push_emg(1.0, emg[:10, :1], now)  # wrong channel count
    p.push_gaze([np.nan], [[0.1, 0.2]], [True], now)
    p.push_gaze([0.1, 0.2], [[0.1, 0.2]], [True, True], now)  # shapes disagree
    p.push_gaze([0.5], [[0.1, 0.2]], [True], now)  # late (EMG for 0.5 s already processed)
    p.push_gaze([now + 100.0], [[0.1, 0.2]], [True], now)  # far future (bad clock)
    p.push_frame(0.3, np.zeros((4, 4), np.uint8), now)
    p.poll(now + 0.1)
    pushed = [(a, b) for k, a, b in fe.log if k == "emg"]
    assert pushed[0][0] == 0.0 and sum(b - a + 1 / FS for a, b in pushed) == pytest.approx(1.0)
    assert all(b0 < a1 for (_, b0), (a1, _) in zip(pushed, pushed[1:], strict=False))
    r = {name: s.rejected for name, s in p.streams.items()}
    assert r["emg"] == {"late": 1, "non_finite": 1, "shape": 1}
    assert r["gaze"] == {"non_finite": 1, "shape": 1, "late": 1, "future": 1}
    assert r["frames"] == {"shape": 1}
    assert p.health(now)["rejected"] == 8


def test_gaze_messages_out_of_order_or_repeated_are_merged_in_time_order_and_duplicates_counted():
    """A message of 30 samples (an accelerated replay's size) in order is appended; one that overlaps what is
    pending, or is out of order inside, is merged sample by sample: every time once, in order."""
    t, emg, gt, gxy = make_session(1.0)
    p, fe, _ = pipeline()
    ok = np.ones(30, bool)
    p.push_gaze(gt[30:60], gxy[30:60], ok, now=0.0)
    p.push_gaze(gt[:30], gxy[:30], ok, now=0.0)  # earlier than what is pending
    p.push_gaze(gt[50:80], gxy[50:80], ok, now=0.0)  # 10 repeated
    shuffled = np.r_[85, 81, 84, 82, 83]
    p.push_gaze(gt[shuffled], gxy[shuffled], ok[:5], now=0.0)
    p.push_gaze(gt[:0], gxy[:0], ok[:0], now=0.0)  # empty: a shape rejection
    assert p.streams["gaze"].rejected == {"duplicate": 10, "shape": 1}
    assert p.streams["gaze"].accepted == 85
    pending = [row[0] for row in p._gaze]
    assert pending == sorted(set(pending)) and len(pending) == 85
    np.testing.assert_array_equal(pending, np.r_[gt[:80], gt[81:86]])


def test_missing_chunk_is_waited_for_then_skipped():
    """A lost chunk holds the chunks after it for max_wait_s (it may still arrive), then they all go through."""
    t, emg, gt, gxy = make_session(1.0)
    max_wait = 0.05
    p, fe, _ = pipeline(max_wait_s=max_wait)
    p.push_gaze(gt, gxy, np.ones(len(gt), bool), now=0.0)
    released_at = {}  # command time (rounded) -> the push's `now` that produced it
    first_after_gap_arrival = None
    for i in range(0, 1000, 10):
        if i == 300:  # chunk 300..309 (0.300-0.309 s) is lost
            continue
        now = t[i + 9] + 0.001
        if i == 310:
            first_after_gap_arrival = now
        for c in p.push_emg(t[i], emg[i:i + 10], now).commands:
            released_at[round(c.t, 3)] = now
    # before the gap: each chunk's command at its own arrival
    assert released_at[0.299] == pytest.approx(t[299] + 0.001)
    # after the gap: nothing until the bound has passed, then everything held at once, in order
    held = [k for k in released_at if 0.31 <= k < 0.37]
    assert held and all(released_at[k] >= first_after_gap_arrival + max_wait - 1e-9 for k in held)
    assert all(released_at[k] <= first_after_gap_arrival + max_wait + 0.0101 for k in held)
    pushed = [round(a, 3) for k, a, _ in fe.log if k == "emg"]
    assert 0.31 in pushed and 0.3 not in pushed and pushed == sorted(pushed)
    # the samples after the gap are processed, not dropped as late
    assert p.streams["emg"].rejected == {}
    # without the gap, the same chunk is not held
    p2, _, _ = pipeline(max_wait_s=max_wait)
    p2.push_gaze(gt, gxy, np.ones(len(gt), bool), now=0.0)
    for i in range(0, 320, 10):
        cmds = p2.push_emg(t[i], emg[i:i + 10], t[i + 9] + 0.001).commands
    assert [round(c.t, 3) for c in cmds] == [0.319]


def test_future_dated_chunk_is_held_and_displaced_by_the_real_samples_never_making_them_late():
    """A forged chunk 0.5 s ahead of the clock (inside future_tolerance_s) does not move the watermark: the real
    chunk for its time displaces it (rejected.future); a future chunk nothing contradicts is processed once the
    clock reaches it (a clock map that is off delays, never loses)."""
    t, emg, gt, gxy = make_session(1.0)
    p, fe, _ = pipeline(max_wait_s=0.05)
    p.push_gaze(gt, gxy, np.ones(len(gt), bool), now=0.0)
    forged = np.full((10, C), 9.0, np.float32)
    for i in range(0, 1000, 10):
        now = t[i + 9] + 0.001
        if i == 200:
            p.push_emg(t[700], forged, now)  # 0.5 s ahead, twice
            p.push_emg(t[700], forged, now)
        p.push_emg(t[i], emg[i:i + 10], now)
    p.poll(1.2)
    st = p.streams["emg"]
    assert st.rejected == {"future": 2}
    assert st.accepted == 1000  # every real sample, nothing forged
    pushed = [(a, b) for k, a, b in fe.log if k == "emg"]
    assert sum(b - a + 1 / FS for a, b in pushed) == pytest.approx(1.0)
    # alone (the armband's clock map 0.3 s ahead): held until the clock reaches it, then processed
    p2, fe2, _ = pipeline(max_wait_s=0.05)
    p2.push_gaze(gt, gxy, np.ones(len(gt), bool), now=0.0)
    p2.push_emg(t[500], emg[500:510], now=0.209)
    assert not [e for e in fe2.log if e[0] == "emg"] and p2.streams["emg"].accepted == 0
    p2.poll(0.55)
    assert not [e for e in fe2.log if e[0] == "emg"]
    p2.poll(0.51 + 0.05)
    assert [round(a, 3) for k, a, _ in fe2.log if k == "emg"] == [0.5] and p2.streams["emg"].accepted == 10


def test_clock_maps_put_streams_on_the_compute_unit_clock():
    t, emg, gt, gxy = make_session(3.0)
    p0, _, _ = pipeline()
    ev0 = replay(p0, t, emg, gt, gxy)
    # the armband's clock is 1000 s ahead, the glasses' 3 s behind; the shell's maps undo that
    fe = TinyFrontEnd(FS, C)
    p = FusionPipeline(fe, TinyPredictor(), VirtualLatencyWorker(lambda f, xy: np.array([7.0]), 0.0), FS, C,
                       PipelineParams(vote=MajorityVoteParams(1)), frame_fetch=lambda tt: np.zeros((4, 4, 3), np.uint8),
                       clocks={"emg": lambda x: x - 1000.0, "gaze": lambda x: x + 3.0})
    ev = replay(p, t, emg, gt, gxy, emg_clock=1000.0, gaze_clock=-3.0)
    key = [(round(c.t, 6), c.grasp, c.cues, c.safe) for c in ev.commands]
    assert key == [(round(c.t, 6), c.grasp, c.cues, c.safe) for c in ev0.commands]
    assert len(ev.fixations) == 1 and p.rejected_total() == 0
    live = [c for c in ev.commands if not c.safe]
    assert np.allclose([c.device_t - c.t for c in live], 1000.0)  # commands name their armband time


def test_vision_latency_delays_the_visual_cue_in_data_time():
    t, emg, gt, gxy = make_session()
    p, _, _ = pipeline(worker=VirtualLatencyWorker(lambda f, xy: np.array([7.0, 1.0]), latency_s=0.3))
    ev = replay(p, t, emg, gt, gxy)
    fix = ev.fixations[0]
    (feat,) = ev.features
    assert feat.applied and feat.latency_s == 0.3 and feat.error is None
    first_cnn = min(c.emitted for c in ev.commands if "cnn" in c.cues)
    assert fix.emitted + 0.3 <= first_cnn <= fix.emitted + 0.3 + 0.011
    # before the feature arrives the active movement is decided by EMG alone
    assert all(c.grasp == 1 for c in ev.commands if fix.t < c.t and c.emitted < fix.emitted + 0.3)
    h = p.health(3.5)
    assert h["vision_latency_ms"]["last"] == pytest.approx(300.0)


def test_failed_vision_is_counted_and_keeps_emg_only():
    t, emg, gt, gxy = make_session()

    def broken(frame, xy):
        raise RuntimeError("segmentation found nothing")

    p, _, _ = pipeline(worker=VirtualLatencyWorker(broken, 0.0))
    ev = replay(p, t, emg, gt, gxy, frames=[(0.9, np.zeros((8, 8, 3), np.uint8))])
    (feat,) = ev.features
    assert not feat.applied and "segmentation found nothing" in feat.error
    assert all(c.cues == ("emg",) for c in ev.commands if not c.safe)
    assert p.counters["vision_failed"] == 1


def test_fixation_frame_is_the_latest_at_or_before_it_and_bytes_are_decoded():
    import cv2

    t, emg, gt, gxy = make_session()
    seen = []

    def describe(frame, xy):
        seen.append((frame.shape, frame[0, 0].tolist(), tuple(xy)))
        return np.array([7.0, 1.0])

    frames = []
    for k, ft in enumerate(np.arange(0, 3.0, 0.04)):
        img = np.full((6, 8, 3), k % 250, np.uint8)
        frames.append((float(ft), cv2.imencode(".png", img[:, :, ::-1])[1].tobytes() if k % 2 else img))
    p, _, _ = pipeline(describe=describe)
    ev = replay(p, t, emg, gt, gxy, frames=frames)
    fix = ev.fixations[0]
    k = int(np.floor(fix.t / 0.04 + 1e-9))
    assert fix.frame_t == pytest.approx(frames[k][0])
    assert seen == [((6, 8, 3), [k] * 3, pytest.approx((0.3, 0.6)))]
    assert decode_frame(frames[1][1]).shape == (6, 8, 3)


def test_thread_worker_never_blocks_the_tick_path():
    from peers.runtime.vision_worker import ThreadVisionWorker

    release, returned = threading.Event(), threading.Event()

    def slow(frame, xy):
        release.wait(60.0)  # a CNN that takes as long as we like
        returned.set()
        return np.array([7.0, 1.0])

    worker = ThreadVisionWorker(slow)
    try:
        t, emg, gt, gxy = make_session()
        p, _, _ = pipeline(worker=worker)
        p.frame_fetch = lambda tt: np.zeros((4, 4, 3), np.uint8)
        ev = replay(p, t, emg, gt, gxy, t_end=3.0)
        assert not returned.is_set()  # the whole replay ran while the CNN was still busy: causality, not speed
        assert len(ev.fixations) == 1 and all(c.cues == ("emg",) for c in ev.commands if not c.safe)
        assert worker.pending == 1
        release.set()
        got = PipelineEvents()
        wait_for(lambda: got.extend(p.poll(3.05)) or got.features, 5, interval=0.01, what="the feature")
        assert got.features and got.features[0].applied and got.features[0].latency_s > 0
        assert p.visual_fixation == ev.fixations[0].id
    finally:
        worker.close()


def test_thread_worker_keeps_only_the_newest_pending_job():
    from edge.vision_jobs import VisionJob
    from peers.runtime.vision_worker import ThreadVisionWorker

    gate = threading.Event()
    done, started = [], []

    def describe(frame, xy):
        started.append(float(xy[0]))
        gate.wait(5.0)
        done.append(float(xy[0]))
        return np.array([float(xy[0])])

    w = ThreadVisionWorker(describe)
    try:
        frame = np.zeros((2, 2, 3), np.uint8)
        w.submit(VisionJob(0, 0.0, np.array([0, 0.0]), frame, 0.0, 0.0))
        wait_for(lambda: started, 5, interval=0.005, what="job 0 running")  # the others then queue behind it
        for i in range(1, 4):
            w.submit(VisionJob(i, float(i), np.array([i, 0.0]), frame, 0.0, float(i)))
        gate.set()
        res = []
        wait_for(lambda: (res.extend(w.poll(0.0)) or len(res) >= 2), 5, interval=0.01, what="two results")
        assert [r.fixation_id for r in res] == [0, 3] and w.superseded == 2
    finally:
        w.close()


# ------------------------------------------------------------------ majority vote
def test_majority_vote_window_and_tie_break():
    v = MajorityVote(MajorityVoteParams(3))
    assert [v.update(x) for x in [1, 2, 2, 1, 1, 3, 3]] == [1, 2, 2, 2, 1, 1, 3]
    v1 = MajorityVote(MajorityVoteParams(1))
    assert [v1.update(x) for x in [4, 0, 4]] == [4, 0, 4]
    v4 = MajorityVote(MajorityVoteParams(4))
    assert [v4.update(x) for x in [1, 1, 2, 2]] == [1, 1, 1, 2]  # tie → most recent of the tied
    with pytest.raises(ValueError):
        MajorityVoteParams(0)
    assert PAPER_K == (1, 3, 5, 11, 25, 50, 100, 150, 250)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 5), min_size=1, max_size=120), st.sampled_from(PAPER_K[:6]))
def test_majority_vote_online_equals_batch(labels, k):
    v = MajorityVote(MajorityVoteParams(k))
    assert [v.update(x) for x in labels] == majority_vote_batch(np.array(labels), k).tolist()
