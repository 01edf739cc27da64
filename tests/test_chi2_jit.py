"""The compiled exp-chi2 distance (edge.chi2_jit) against the direct formula and the torch reference path."""

import numpy as np
import pytest
import torch

from edge.kernels import KernelInputError, chi2_distance, chi2_distance_torch
from tests.learning_util import one_torch_thread  # noqa: F401  (autouse fixture)


def _direct(x, y):
    """The definition in float64, a term with x + y = 0 counting 0."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    num = (x[:, None, :] - y[None, :, :]) ** 2
    den = x[:, None, :] + y[None, :, :]
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0).sum(-1)


def _edge_case_inputs(rng, n, m, d):
    x = rng.random((n, d))
    y = rng.random((m, d)) * 3
    x[0, : d // 2] = 0.0  # zero entries: x_i + y_i > 0 terms with one side 0
    y[0] = 0.0  # a zero row: x + y = 0 where x is 0 too
    if n > 1:
        x[1] = 0.0
        y[min(1, m - 1)] = x[min(2, n - 1)]  # an identical pair: distance 0
    return x, y


@pytest.mark.parametrize("shape", [(1, 1, 1), (1, 7, 3), (7, 1, 5), (17, 257, 48), (33, 600, 4), (5, 513, 1)])
def test_jit_equals_direct_formula_and_torch_path(shape):
    n, m, d = shape
    rng = np.random.default_rng(n * 1000 + m + d)
    x, y = _edge_case_inputs(rng, n, m, d)
    ref = _direct(x, y)
    d64 = chi2_distance(x, y, torch.float64)
    assert d64.dtype == torch.float64 and tuple(d64.shape) == (n, m)
    np.testing.assert_allclose(d64.numpy(), ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(chi2_distance_torch(x, y, torch.float64).numpy(), ref, rtol=1e-9, atol=1e-12)
    d32 = chi2_distance(x, y, torch.float32)
    assert d32.dtype == torch.float32
    tol = 4 * d * np.finfo(np.float32).eps  # float32 rounding of d terms, relative to the sum
    np.testing.assert_allclose(d32.numpy(), ref, rtol=tol, atol=tol * max(1.0, ref.max()))
    t32 = chi2_distance_torch(x, y, torch.float32).numpy()
    np.testing.assert_allclose(d32.numpy(), t32, rtol=tol, atol=tol * max(1.0, ref.max()))
    assert (d32.numpy() >= 0).all()
    assert d64[0, 0] == pytest.approx(ref[0, 0], abs=1e-12)  # zeros: the 0/0 terms count 0, no NaN
    assert np.isfinite(d32.numpy()).all()


def test_zero_rows_and_identical_rows_give_exact_zeros():
    x = np.zeros((3, 6), np.float32)
    x[1] = np.arange(6)
    y = x.copy()
    for dt in (torch.float32, torch.float64):
        d = chi2_distance(x, y, dt).numpy()
        assert d[0, 0] == 0.0 and d[1, 1] == 0.0 and d[2, 2] == 0.0
        assert d[0, 1] == pytest.approx(np.arange(6).sum())  # (0 - v)^2 / v = v, the 0 + 0 term counts 0


def test_random_block_larger_than_tiles_and_thread_count_do_not_change_results():
    rng = np.random.default_rng(3)
    x = rng.random((70, 48)).astype(np.float32)
    y = rng.random((1100, 48)).astype(np.float32)
    n_threads = torch.get_num_threads()
    one = chi2_distance(x, y)
    try:
        torch.set_num_threads(2)
        two = chi2_distance(x, y)
    finally:
        torch.set_num_threads(n_threads)
    assert torch.equal(one, two)  # each output element is summed in the same order whatever the split
    np.testing.assert_allclose(one.numpy(), _direct(x, y), rtol=1e-5)
    # a sub-block of rows gives the same values as the whole (the sharing in edge.evaluation relies on it)
    assert torch.equal(chi2_distance(x[5:9], y[100:700]), one[5:9, 100:700])


def test_empty_inputs_and_explicit_cpu_device():
    y = np.ones((4, 3))
    assert tuple(chi2_distance(np.zeros((0, 3)), y).shape) == (0, 4)
    assert tuple(chi2_distance(y, np.zeros((0, 3))).shape) == (4, 0)
    np.testing.assert_array_equal(chi2_distance(y, y, device="cpu").numpy(),
                                  chi2_distance_torch(y, y, device=torch.device("cpu")).numpy())


@pytest.mark.parametrize("fn", [chi2_distance, chi2_distance_torch])
def test_both_paths_check_their_inputs(fn):
    x = np.ones((3, 4))
    bad = x.copy()
    bad[1, 2] = -1e-6
    with pytest.raises(KernelInputError, match="non-negative"):
        fn(bad, x)
    with pytest.raises(KernelInputError, match="non-negative"):
        fn(x, bad)
    bad[1, 2] = np.inf
    with pytest.raises(KernelInputError, match="NaN or infinite"):
        fn(x, bad)
    with pytest.raises(KernelInputError, match="dimensions"):
        fn(np.ones((2, 3)), np.ones((2, 4)))
    with pytest.raises(KernelInputError, match="2-D"):
        fn(np.ones(3), np.ones((2, 3)))


def test_concurrent_calls_from_threads_are_safe():
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(4)
    pairs = [(rng.random((40, 12)), rng.random((300, 12))) for _ in range(6)]
    with ThreadPoolExecutor(3) as pool:
        results = list(pool.map(lambda p: chi2_distance(*p, torch.float64).numpy(), pairs))
    for (x, y), d in zip(pairs, results, strict=True):
        np.testing.assert_allclose(d, _direct(x, y), rtol=1e-12)


@pytest.mark.parametrize("n", [1, 15, 16, 17, 63, 65, 300, 531])
def test_symmetric_path_is_bit_identical_to_the_general_one(n):
    """chi2_distance(x, x) (the same object) computes the upper half and mirrors it: the same bits as the general
    kernel on a copy of x, for sizes around the row-block (16) and mirror-block (64) boundaries, zero entries
    and rows included, float32 and float64."""
    from edge.chi2_jit import chi2_distance_jit

    rng = np.random.default_rng(n)
    x, _ = _edge_case_inputs(rng, n, 2, 7)
    for dtype in (torch.float32, torch.float64):
        xd = x.astype(np.float32 if dtype == torch.float32 else np.float64)
        general = chi2_distance_jit(xd, xd.copy(), 2)
        np.testing.assert_array_equal(chi2_distance(xd, xd, dtype).numpy(), general)
        np.testing.assert_array_equal(chi2_distance_jit(xd, None, 1), general)
        np.testing.assert_array_equal(general, general.T)


def test_out_buffer_is_written_and_checked():
    from edge.chi2_jit import chi2_distance_jit

    rng = np.random.default_rng(9)
    x, y = _edge_case_inputs(rng, 40, 300, 6)
    x, y = x.astype(np.float32), y.astype(np.float32)
    buf = torch.full((40, 300), np.nan)
    assert chi2_distance(x, y, out=buf) is buf
    np.testing.assert_array_equal(buf.numpy(), chi2_distance(x, y).numpy())
    for bad in (np.empty((40, 299), np.float32), np.empty((40, 300), np.float64), np.empty((300, 40), np.float32).T):
        with pytest.raises(ValueError, match="out must be"):
            chi2_distance_jit(x, y, out=bad)
