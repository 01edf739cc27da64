"""``gazegrasp armband --driver brainflow`` against BrainFlow's own PLAYBACK_FILE_BOARD and SYNTHETIC_BOARD."""

import time

import numpy as np
import pytest
import zenoh

from peers.runtime.loopback import wait_for
from tests.armband_watch import ArmbandWatch

pytest.importorskip("brainflow")

FS = 250.0  # the synthetic board's rate (the playback board takes its master board's layout)
ROWS, PKG_ROW, TS_ROW = 32, 0, 30  # SYNTHETIC_BOARD: 32 rows, package counter row 0, timestamp row 30
EMG_ROWS = np.arange(1, 17)


def wall_minus_monotonic() -> float:
    m1 = time.monotonic()
    w = time.time()
    return w - (m1 + time.monotonic()) / 2


def playback_file(path, n: int, t_wall0: float, skip_at: int | None = None, skip: int = 0):
    """A BrainFlow playback file (tab-separated, one sample per line) of the synthetic board's layout:
    EMG row r of sample k is ``(k % 500) + 1000 r`` µV, package counter k % 256, timestamp t_wall0 + k / FS.
    ``skip`` samples are left out at ``skip_at`` (a gap the board's counter and timestamps show)."""
    k = np.arange(n + skip)
    if skip_at is not None:
        k = np.concatenate([k[:skip_at], k[skip_at + skip:]])
    data = np.zeros((ROWS, len(k)))
    data[PKG_ROW] = k % 256
    data[TS_ROW] = t_wall0 + k / FS
    data[EMG_ROWS] = (k % 500)[None, :] + 1000.0 * EMG_ROWS[:, None]
    return data, k


def write(path, data) -> None:
    np.savetxt(path, data.T, delimiter="\t", fmt="%.6f")


def _args(path, *opts, timeout=0.5):
    out = ["--driver", "brainflow", "--driver-opt", "board=PLAYBACK_FILE_BOARD", "--driver-opt",
           "master_board=SYNTHETIC_BOARD", "--driver-opt", f"file={path}", "--driver-opt", f"timeout={timeout}"]
    for o in opts:
        out += ["--driver-opt", o]
    return out


def test_brainflow_playback_values_clock_gaps_and_bad_rows(router, tmp_path):
    """µV -> V exactly, every good sample in order, BrainFlow's wall-time stamps mapped onto the synced
    clock (<= 2 ms); NaN, backwards timestamp and duplicate package rejected; a skipped stretch is a gap;
    the file's end is a lost device, and its replay (old timestamps) is refused, never published."""
    path = tmp_path / "playback.csv"
    t_wall0 = time.time() + 1.5
    data, k = playback_file(path, 400, t_wall0, skip_at=250, skip=10)
    data[5, 60] = np.nan  # NaN EMG value
    data[TS_ROW, 120] = data[TS_ROW, 119] - 0.02  # timestamp going backwards
    data[:, 180] = data[:, 179]  # duplicated package (same counter, same time)
    write(path, data)
    with ArmbandWatch(router.endpoint) as w:
        w.spawn(*_args(path, "config=old_timestamps", timeout=1.5))
        w.wait_samples(400 - 3, timeout=20)
        # the first report with every sample (1 Hz): before the board is re-opened (>= 2 s after the last one)
        done = w.wait_health(lambda h: h.counters.get("emg.samples") == 400 - 3, timeout=10, first=True)
        w.wait_health(lambda h: h.status == "degraded" and "no data" in h.message, timeout=10)
        # the driver re-opens the board: the file replays with stamps from the past
        refused = w.wait_health(lambda h: h.counters.get("emg.rejected_backwards", 0) > 100, timeout=15)
        offset = wall_minus_monotonic()
        assert w.stop() == 0
        x, t = w.samples()
        local = w.to_local(t)
        seqs = [c.seq for c in w.chunks]
    assert seqs == list(range(len(seqs)))
    good = np.setdiff1d(np.arange(len(k)), [60, 120, 180])
    assert len(x) == len(good)  # nothing of the refused replay was published
    np.testing.assert_array_equal(x, (data[EMG_ROWS][:, good].T * 1e-6).astype(np.float32))
    err = local - (data[TS_ROW, good] - offset)
    assert np.abs(err).max() <= 2e-3, np.abs(err).max()
    c = done.counters
    assert c["emg.rejected_nan"] == 1 and c["emg.rejected_backwards"] == 1 and c["emg.rejected_duplicate"] == 1
    assert c["emg.gaps"] == 1 and c["emg.gap_samples"] == 10
    assert refused.counters["emg.reconnects"] >= 1


def test_brainflow_board_stops_lost_and_back_in_presence(router, tmp_path):
    """The board stops sending (end of the playback file): lost in health and presence; the re-opened board
    (fresh timestamps) is back, its samples published again."""
    path = tmp_path / "short.csv"
    data, _ = playback_file(path, 150, time.time())
    write(path, data)
    with ArmbandWatch(router.endpoint) as w:
        w.spawn(*_args(path, "config=new_timestamps"))
        w.wait_samples(150, timeout=20)
        wait_for(lambda: zenoh.SampleKind.PUT in w.presence, 5, what="presence")
        w.wait_health(lambda h: h.status == "degraded" and "device lost" in h.message)
        wait_for(lambda: zenoh.SampleKind.DELETE in w.presence, 5, what="presence withdrawn")
        wait_for(lambda: w.presence.count(zenoh.SampleKind.PUT) >= 2, 10, what="presence back")
        w.wait_samples(300, timeout=10)
        assert w.stop() == 0
        x, t = w.samples()
    expected = (data[EMG_ROWS].T * 1e-6).astype(np.float32)
    np.testing.assert_array_equal(x[:150], expected)
    np.testing.assert_array_equal(x[150:300], expected)  # the replay after the reconnect
    assert t[150] - t[149] > 0.5  # the outage is a jump in the times, not squeezed out
    assert np.all(np.diff(t) > 0)


def test_brainflow_synthetic_board_peer(router):
    """BrainFlow's synthetic board: 16 EMG rows at 250 Hz in volts, times on the synced clock just before
    their arrival."""
    with ArmbandWatch(router.endpoint) as w:
        w.spawn("--driver", "brainflow", "--driver-opt", "board=synthetic", "--driver-opt", "channels=1-12")
        w.wait_samples(375, timeout=20)
        assert w.stop() == 0
        x, t = w.samples()
        last = w.to_local([c.times()[-1] for c in w.chunks])  # each chunk's last sample, on this clock
        received = np.asarray(w.received)
        assert [c.fs for c in w.chunks] == [FS] * len(w.chunks)
    assert x.shape[1] == 12 and np.isfinite(x).all() and np.all(np.diff(t) > 0)
    assert 1e-6 < np.abs(x).max() < 1e-2  # µV-scale values converted to volts (synthetic EMG is ~1 mV)
    lag = received - last  # never before the sample was taken; after the start-up backlog, soon after it
    assert np.all(lag > -2e-3) and np.median(lag[len(lag) // 2:]) < 0.05
