import numpy as np
import pytest

from edge.feature_hold import hold_indices


def test_holds_until_next_fixation():
    fix_t = np.array([1.0, 2.5, 2.6, 7.0])
    queries = np.array([0.0, 0.99, 1.0, 2.0, 2.5, 2.55, 2.6, 6.99, 7.0, 9.0])
    np.testing.assert_array_equal(hold_indices(fix_t, queries), [-1, -1, 0, 0, 1, 1, 2, 2, 3, 3])


def test_max_age_and_bad_fixation_times():
    np.testing.assert_array_equal(hold_indices([1.0, 5.0], [0.5, 1.0, 2.9, 3.5, 5.5], max_age_s=2.0),
                                  [-1, 0, 0, -1, 1])
    with pytest.raises(ValueError):
        hold_indices([2.0, 1.0], [0.0])
