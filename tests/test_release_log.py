"""The armband's ``--release-log`` is matched to commands by scheduled time (``gazegrasp bench``)."""

from __future__ import annotations

import numpy as np

from peers.runtime.devices import match_release_log


def test_rows_are_found_by_scheduled_time_not_position():
    sched = 100.0 + 0.01 * np.arange(10)
    log = np.column_stack([sched, sched + 0.002])
    kept = np.delete(log, 3, axis=0)  # a chunk missing from the log shifts no later chunk
    rows = match_release_log(sched, kept)
    assert rows[3] == -1
    assert np.array_equal(kept[rows[rows >= 0], 0], np.delete(sched, 3))


def test_times_outside_the_log_or_not_finite_are_unmatched():
    sched = 100.0 + 0.01 * np.arange(5)
    log = np.column_stack([sched, sched])
    rows = match_release_log(np.array([99.99, np.nan, sched[4] + 0.01, sched[2] + 2e-6, sched[2]]), log)
    assert rows.tolist() == [-1, -1, -1, -1, 2]  # before, NaN, after, between, exact
    assert match_release_log(sched, np.zeros((0, 2))).tolist() == [-1] * 5
    assert match_release_log(sched[:1], log[:1]).tolist() == [0]
