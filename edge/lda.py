"""Linear discriminant analysis, as scikit-learn's ``LinearDiscriminantAnalysis()`` computes it (solver "svd").

LibEMG's ``EMGClassifier('LDA')`` is that estimator with its defaults; this is a dependency-free port of its
fit and prediction (tested equal to scikit-learn 1.9's predictions when it is installed; its decision values are
on another scale, so only the argmax is claimed equal), so the
baseline runs without scikit-learn and on the device side.

Fit (X (n, d) float64, y (n,)): class priors = class frequencies; the within-class deviations, scaled per feature
by their standard deviation (1 where it is 0), give by SVD the whitening of the pooled covariance (singular
values <= ``tol`` = 1e-4 dropped); the class means in that space, weighted by sqrt(n prior / (n - n_classes)),
give by a second SVD the discriminant directions (relative ``tol``). Decision: ``X @ coef_.T + intercept_``
(n, n_classes); prediction: the class of the largest value.
"""

from __future__ import annotations

import numpy as np


class LDAClassifier:
    """scikit-learn estimator style: ``fit(X, y)``, ``decision_function(X)``, ``predict(X)``; learned ``classes_``,
    ``priors_``, ``means_``, ``coef_`` (n_classes, d), ``intercept_`` (n_classes,)."""

    def __init__(self, tol: float = 1e-4):
        self.tol = tol

    def get_params(self, deep: bool = False) -> dict:
        return {"tol": self.tol}

    def fit(self, X: np.ndarray, y: np.ndarray) -> LDAClassifier:
        x = np.asarray(X, dtype=np.float64)
        y = np.asarray(y)
        if x.ndim != 2 or len(x) != len(y):
            raise ValueError(f"LDA needs X (n, d) and y (n,), got {x.shape} and {y.shape}")
        if not np.isfinite(x).all():
            raise ValueError("LDA input contains NaN or infinite values")
        self.classes_, yi = np.unique(y, return_inverse=True)
        n, n_classes = len(x), len(self.classes_)
        if n_classes < 2 or n <= n_classes:
            raise ValueError(f"LDA needs >= 2 classes and more samples than classes, got {n_classes} and {n}")
        counts = np.bincount(yi, minlength=n_classes)
        self.priors_ = counts / n
        self.means_ = np.stack([x[yi == k].mean(axis=0) for k in range(n_classes)])
        xc = x - self.means_[yi]
        std = xc.std(axis=0)
        std[std == 0] = 1.0
        fac = 1.0 / (n - n_classes)
        _, s, vt = np.linalg.svd(np.sqrt(fac) * (xc / std), full_matrices=False)
        rank = int(np.sum(s > self.tol))
        scalings = (vt[:rank] / std).T / s[:rank]
        xbar = self.priors_ @ self.means_
        between = (np.sqrt(n * self.priors_ * fac) * (self.means_ - xbar).T).T @ scalings
        _, s2, vt2 = np.linalg.svd(between, full_matrices=False)
        rank2 = int(np.sum(s2 > self.tol * s2[0]))
        scalings = scalings @ vt2.T[:, :rank2]
        coef = (self.means_ - xbar) @ scalings
        self.intercept_ = -0.5 * np.sum(coef**2, axis=1) + np.log(self.priors_)
        self.coef_ = coef @ scalings.T
        self.intercept_ -= xbar @ self.coef_.T
        return self

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        if not hasattr(self, "coef_"):
            raise ValueError("LDAClassifier is not fitted")
        return np.asarray(X, dtype=np.float64) @ self.coef_.T + self.intercept_

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[np.argmax(self.decision_function(X), axis=1)]
