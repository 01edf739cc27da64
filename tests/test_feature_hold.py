import numpy as np
import pytest

from edge.feature_hold import FeatureHold, hold_indices


def test_holds_until_next_fixation_and_matches_offline_twin():
    rng = np.random.default_rng(0)
    fix_t = np.array([1.0, 2.5, 2.6, 7.0])
    feats = rng.normal(size=(4, 5)).astype(np.float32)
    queries = np.arange(0.0, 9.0, 0.05)
    hold = FeatureHold(dim=5)
    online = []
    k = 0
    for q in queries:  # features become available at their fixation time
        while k < len(fix_t) and fix_t[k] <= q:
            assert hold.update(feats[k], fixation_id=10 + k, t=fix_t[k])
            k += 1
        held = hold.get(q)
        online.append(-1 if held is None else held.fixation_id - 10)
    np.testing.assert_array_equal(online, hold_indices(fix_t, queries))
    held = hold.get()
    np.testing.assert_array_equal(held.vector, feats[3])
    assert held.t == 7.0 and held.fixation_id == 13
    with pytest.raises(ValueError):
        held.vector[0] = 1.0  # read-only: the caller cannot corrupt the held feature


def test_rejects_stale_and_bad_features_and_counts_them():
    hold = FeatureHold(dim=3)
    assert hold.get() is None
    assert hold.update(np.ones(3), 1, 5.0)
    assert not hold.update(np.zeros(3), 0, 4.0)  # late result of an older fixation
    assert not hold.update(np.zeros(3), 1, 5.0)  # duplicate
    assert not hold.update(np.array([1.0, np.nan, 0.0]), 2, 6.0)
    assert not hold.update(np.ones(4), 2, 6.0)
    assert hold.rejected == {"stale": 2, "bad_vector": 2} and hold.accepted == 1
    np.testing.assert_array_equal(hold.get().vector, np.ones(3))


def test_max_age_online_and_offline():
    hold = FeatureHold(max_age_s=2.0)
    hold.update(np.ones(2), 0, 1.0)
    assert hold.get(2.9) is not None and hold.get(3.5) is None
    np.testing.assert_array_equal(hold_indices([1.0, 5.0], [0.5, 1.0, 2.9, 3.5, 5.5], max_age_s=2.0),
                                  [-1, 0, 0, -1, 1])
    with pytest.raises(ValueError):
        FeatureHold(max_age_s=0)
    with pytest.raises(ValueError):
        hold_indices([2.0, 1.0], [0.0])
