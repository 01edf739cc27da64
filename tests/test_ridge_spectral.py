"""The grid search's spectral solver (edge.ridge_spectral) against the direct Cholesky solves."""

import numpy as np
import pytest
import torch

from edge.kernels import exp_chi2_kernel
from edge.model_selection import GridSpec, grid_search
from edge.ridge_spectral import distinct_rows, ridge_path_solve, spectral_applies
from tests.learning_util import one_torch_thread  # noqa: F401  (autouse fixture)


def _held_problem(seed=0, n_rep=3, per=24, hold=6):
    """Four classes; 'emg' separates {0,1} from {2,3}, 'cnn' {0,2} from {1,3}; the cnn vector is held for
    ``hold`` consecutive samples (as a fixation's CNN feature is), so it has few distinct rows."""
    rng = np.random.default_rng(seed)
    y = np.tile(np.repeat(np.arange(4), per), n_rep)
    rep = np.repeat(np.arange(1, n_rep + 1), 4 * per)
    emg = np.where(y < 2, 1.0, 3.0)[:, None] + 0.6 * rng.random((len(y), 5))
    held = np.where(y % 2 == 0, 0.0, 3.0)[:, None] + rng.normal(size=(len(y), 6))
    cnn = held[(np.arange(len(y)) // hold) * hold]
    return {"emg": emg, "cnn": cnn}, y, rep


def test_ridge_path_equals_direct_solves():
    rng = np.random.default_rng(1)
    x = rng.random((60, 4))
    k = exp_chi2_kernel(x, x, 2.0, torch.float64)
    y = torch.as_tensor(rng.normal(size=(60, 3)))
    ridges = (1e-3, 0.1, 3.0)
    for w in (1.0, 0.3):
        for r, a in zip(ridges, ridge_path_solve(k, y, ridges, weight=w), strict=True):
            direct = torch.linalg.solve(w * k + r * torch.eye(60, dtype=torch.float64), y)
            torch.testing.assert_close(a, direct, rtol=1e-8, atol=1e-10)


def test_spectral_grid_search_gives_the_cholesky_scores():
    X, y, rep = _held_problem()
    kw = dict(lams=(2.0**-12, 2.0**-8, 2.0**-4, 2.0**0), gammas=((0.25, 1.0, 4.0), (0.01, 0.1)),
              weights=(0.0, 0.3, 0.7, 1.0), dtype="float64")
    chol = grid_search(X, y, rep, GridSpec(solver="cholesky", **kw))
    spec = grid_search(X, y, rep, GridSpec(solver="spectral", **kw))
    auto = grid_search(X, y, rep, GridSpec(**kw))  # 16 distinct cnn vectors per fold of 192 rows: spectral
    np.testing.assert_array_equal(spec.scores, chol.scores)
    np.testing.assert_array_equal(auto.scores, chol.scores)
    assert spec.n_factorizations == 3 * 3  # one eigendecomposition per fold and emg gamma
    assert auto.n_factorizations == spec.n_factorizations
    assert spec.best == chol.best and spec.best_single == chol.best_single
    assert spec.best.weights[0] not in (0.0, 1.0)  # the combination wins, as the problem is built
    # the float32 Cholesky path (the protocol's dtype) agrees with the float64 spectral one here too
    chol32 = grid_search(X, y, rep, GridSpec(solver="cholesky", **{**kw, "dtype": "float32"}))
    assert np.abs(chol32.scores - spec.scores).max() <= 1.0 / (4 * 24) + 1e-12  # at most one sample apart


def test_spectral_unscaled_lambda_and_single_cue_fallback():
    X, y, rep = _held_problem(1)
    kw = dict(lams=(2.0**-6, 2.0**-2), gammas=((0.5, 2.0), (0.05,)), weights=(0.5,), dtype="float64",
              scale_lambda_by_n=False)
    np.testing.assert_array_equal(grid_search(X, y, rep, GridSpec(solver="spectral", **kw)).scores,
                                  grid_search(X, y, rep, GridSpec(solver="cholesky", **kw)).scores)
    one = GridSpec(lams=(2.0**-6,), gammas=((0.5,),), weights=(1.0,), cues=(("emg", "chi2"),), dtype="float64")
    assert grid_search(X, y, rep, one).n_factorizations == 3  # auto: Cholesky per lambda without a second cue
    with pytest.raises(ValueError, match="two cues"):
        grid_search(X, y, rep, GridSpec(**{**one.to_json(), "solver": "spectral"}))


def test_auto_keeps_cholesky_when_the_second_cue_is_not_low_rank():
    X, y, rep = _held_problem(2, hold=1)  # every cnn row distinct
    kw = dict(lams=(2.0**-8,), gammas=((1.0,), (0.1,)), weights=(0.5,), dtype="float64")
    res = grid_search(X, y, rep, GridSpec(**kw))
    assert res.n_factorizations == len(res.configurations) * 3
    u, inv = distinct_rows(X["cnn"])
    np.testing.assert_array_equal(u[inv], X["cnn"])
    assert spectral_applies(100, 25) and not spectral_applies(100, 26) and not spectral_applies(100, 0)


def test_sqrt_factor_drops_only_negligible_eigenvalues():
    from edge.kernels import rbf_kernel
    from edge.ridge_spectral import _sqrt_factor

    x = np.random.default_rng(3).normal(size=(80, 4))
    k = rbf_kernel(x, x, 1e-3, torch.float64)  # smooth: numerically low-rank
    full = _sqrt_factor(k)
    low = _sqrt_factor(k, negligible=1e-9)
    assert low.shape[1] < 0.75 * full.shape[1]
    assert float((low @ low.T - k).abs().max()) <= 1e-9
    torch.testing.assert_close(full @ full.T, k, rtol=0, atol=1e-12)


def _woodbury_problem(seed=4, n=300, m=60, c=5):
    """H (n, m) with a decaying column scale (as Q^T P G of a smooth kernel), eigenvalue-like e spanning 1e-6..1e3,
    and ridges from 0.1 to 100 (the paper grid's ridge / largest eigenvalue ratios): C = I / s + H^T diag(1 / (w e +
    r)) H has a condition number up to ~1e5."""
    rng = np.random.default_rng(seed)
    h = torch.as_tensor(rng.normal(size=(n, m)) * np.logspace(1, -3, m)[None, :])
    e = torch.as_tensor(np.sort(10.0 ** rng.uniform(-6, 3, n)))
    b = torch.as_tensor(rng.normal(size=(n, c)))
    ridges = torch.tensor([0.1, 1.0, 10.0, 100.0], dtype=torch.float64)
    return h, e, b, ridges


def test_mixed_precision_woodbury_equals_the_float64_and_the_n_sized_solves():
    from edge.ridge_spectral import gram32, woodbury_direct, woodbury_solve

    h, e, b, ridges = _woodbury_problem()
    for w in (0.1, 0.5, 0.9):
        s = 1.0 - w
        dinv = 1.0 / (w * e[None, :] + ridges[:, None])
        c32 = gram32(h.to(torch.float32), dinv)
        c32.diagonal(dim1=1, dim2=2).add_(1.0 / s)
        x, hx = woodbury_solve(h, dinv, b, s, c32)
        x64, hx64 = woodbury_direct(h, dinv, b, s)
        assert x.dtype == torch.float64 and x.shape == (len(ridges), h.shape[1], b.shape[1])
        torch.testing.assert_close(x, x64, rtol=1e-9, atol=1e-12 * float(x64.abs().max()))
        torch.testing.assert_close(hx, h @ x, rtol=1e-12, atol=1e-12)
        for j, r in enumerate(ridges):  # z = D^-1 (b - H x) solves (diag(w e + r) + s H H^T) z = b
            z = dinv[j, :, None] * (b - hx[j])
            direct = torch.linalg.solve(torch.diag(w * e + r) + s * h @ h.T, b)
            torch.testing.assert_close(z, direct, rtol=1e-8, atol=1e-9 * float(direct.abs().max()))


def test_mixed_precision_woodbury_falls_back_to_float64_when_refinement_does_not_converge():
    from edge.ridge_spectral import gram32, woodbury_direct, woodbury_solve

    h, e, b, ridges = _woodbury_problem(5)
    dinv = 1.0 / (0.5 * e[None, :] + ridges[:, None])
    x64, _ = woodbury_direct(h, dinv, b, 0.5)
    for kw in ({"max_iter": 0}, {"tol": 0.0}):  # no step allowed / a tolerance never reached
        c32 = gram32(h.to(torch.float32), dinv) + 2.0 * torch.eye(h.shape[1])
        x, _ = woodbury_solve(h, dinv, b, 0.5, c32, **kw)
        torch.testing.assert_close(x, x64, rtol=0, atol=0)


def test_fold_scores_equal_with_the_shared_and_the_per_gamma_gram():
    from edge.kernels import distance
    from edge.model_selection import _spectral_setup, repetition_folds, spectral_fold_inputs
    from edge.ridge_spectral import fold_scores

    X, y, rep = _held_problem(6, hold=3)
    grid = GridSpec(lams=(2.0**-12, 2.0**-6, 2.0**0), gammas=((0.25, 4.0), (0.01, 0.1)), weights=(0.3, 0.7),
                    dtype="float64", solver="spectral")
    folds = repetition_folds(rep)
    spectral = _spectral_setup(X, grid, folds)
    inputs = spectral_fold_inputs(distance("chi2", X["emg"], X["emg"], torch.float64), spectral, *folds[0], y,
                                  np.unique(y), grid)
    shared, n = fold_scores(*inputs, shared_gram=True)
    assert n == 2
    np.testing.assert_array_equal(shared, fold_scores(*inputs, shared_gram=False)[0])
    np.testing.assert_array_equal(shared, fold_scores(*inputs)[0])


def test_fold_scores_share_the_float32_gram_of_equal_ridge_to_weight_ratios():
    """Weights 0.1 / 0.4 and 0.2 / 0.8 with ridges 4x apart repeat r / w: the float32 C of those pairs comes from
    one Gram (N(t) / w), the float64 refinement keeps each pair's own system; scores equal the float64 Cholesky
    solver's, with the shared and the per-gamma Gram."""
    X, y, rep = _held_problem(7, hold=3)
    kw = dict(lams=(2.0**-10, 2.0**-8, 2.0**-6, 2.0**-4), gammas=((0.25, 2.0), (0.01, 0.1)),
              weights=(0.0, 0.1, 0.2, 0.4, 0.8, 1.0), dtype="float64")
    chol = grid_search(X, y, rep, GridSpec(solver="cholesky", **kw))
    spec = grid_search(X, y, rep, GridSpec(solver="spectral", **kw))
    np.testing.assert_array_equal(spec.scores, chol.scores)
    assert spec.best == chol.best


def test_mixed_precision_woodbury_stops_on_the_observed_contraction(monkeypatch):
    """Refinement contracting by ~1e-5 per step stops after two corrections at tol 1e-13 (the error left after
    the second is ~|dx_2|^2 / |dx_1| ~ 1e-15), where the rule 'last correction <= tol' alone needs a third; the
    result still equals the float64 direct solve."""
    import edge.ridge_spectral as rs

    h, e, b, ridges = _woodbury_problem(8)
    dinv = 1.0 / (0.5 * e[None, :] + ridges[:, None])
    c32 = rs.gram32(h.to(torch.float32), dinv) + 2.0 * torch.eye(h.shape[1])
    calls = []
    real = torch.cholesky_solve
    monkeypatch.setattr(torch, "cholesky_solve", lambda *a: calls.append(1) or real(*a))
    x, _ = rs.woodbury_solve(h, dinv, b, 0.5, c32, tol=1e-13)
    assert len(calls) == 1 + 2  # the first solve and two corrections
    x64, _ = rs.woodbury_direct(h, dinv, b, 0.5)
    torch.testing.assert_close(x, x64, rtol=1e-9, atol=1e-12 * float(x64.abs().max()))
