"""Many ridge values and kernel weights from one eigendecomposition: the grid search's spectral solver.

The grid search (:mod:`edge.model_selection`) solves, per fold, ``(w K_1 + (1 - w) K_2 + r I) alpha = Y`` for
every configuration (w, gamma_1, gamma_2) and every ridge ``r = lam * n`` of the grid: 2,736 Choleskys of
~3,300^2 per split with the paper grid. Two facts make almost all of them unnecessary, exactly (up to float
rounding, tested against the direct Cholesky solve):

1. **One eigendecomposition per (fold, gamma_1) serves every ridge and every weight of the first cue.** With
   ``K_1 = Q diag(e) Q^T``, ``w K_1 + r I = Q diag(w e + r) Q^T``: its solve is a diagonal scaling in the
   eigenbasis, ``alpha = Q (Q^T Y / (w e + r))`` (:func:`ridge_path_solve`).
2. **The second cue's kernel has low rank.** The CNN feature is held from one fixation to the next, so the
   n_t training rows carry only U_t distinct vectors (U_t ~ the fixations of the fold, a few hundred) and
   ``K_2 = P K_U P^T`` with P the (n_t, U_t) 0/1 row-to-vector matrix and K_U the (U_t, U_t) kernel of the
   distinct vectors. With ``K_U = G G^T`` (its own small eigendecomposition) and ``H = Q^T P G`` (n_t, U_t),
   the mixed system in the eigenbasis is ``diag(d) + s H H^T`` (``d = w e + r``, ``s = 1 - w``), which
   Woodbury's identity solves through a (U_t, U_t) SPD system:

       z = b / d - (H / d) C^{-1} H^T (b / d),   C = I / s + H^T diag(1 / d) H,   b = Q^T Y,   alpha = Q z.

   The CNN-only configurations (w = 0) need no n_t-sized work at all:
   ``(r I + P G G^T P^T)^{-1} Y = (Y - P G (r I + G^T P^T P G)^{-1} G^T P^T Y) / r``.

Validation scores ``K_vt alpha`` use the same factors: ``K_1,vt Q`` (one product per fold and gamma_1) times z,
plus the second cue's ``K_U,vu (P^T alpha)`` with ``P^T alpha = (Q^T P)^T z``.

Cost per fold (n_t training rows, U_t distinct second-cue vectors, m <= U_t retained, c classes, R ridges):
|G_1| eigendecompositions of n_t^2 (float64, ~9 n_t^3 flops each) and |G_1| products (n_v, n_t) @ (n_t, n_t),
then per (gamma_1, w) one ``B^T diag(1/d) B`` (B = Q^T P, n_t U_t^2 per ridge, float32) shared by every gamma_2
(or, where cheaper, ``H^T diag(1/d) H`` per gamma_2, n_t m^2), whose ``C = I / s + G^T (B^T diag(1/d) B) G``
(2 U_t^2 m) is Cholesky-factored in float32. These float32 products depend on (w, r) only through t = r / w
(``1 / d = (1 / (e + t)) / w``) and are formed once per distinct t: the paper grid repeats t for w = 0.1 / 0.4
and 0.2 / 0.8 (ridges 4x apart), 44 distinct of 54 per gamma_1. The float64 solution comes from iterative
refinement through H
(:func:`woodbury_solve`: tested equal to the float64 direct solve to ~1e-9 relative, and the grid search's
scores to the Cholesky solver's). Instead of one n_t^3 / 3 Cholesky per
configuration and ridge. It pays while U_t is well below n_t; :func:`spectral_applies` decides (U_t <= n_t / 4).
K_U's negligible eigenvalues are dropped (:func:`_sqrt_factor`: a 1e-9 relative change of the system), which
shrinks m to the kernel's numerical rank for smooth (small gamma) kernels. The eigendecompositions, the
right-hand sides, residuals and validation products are float64 (the eigendecomposition's rounding is then far
below the float32 Cholesky path's).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np
import torch

from edge.krls import one_vs_all_targets

_F64 = torch.float64


def ridge_path_solve(k: torch.Tensor, targets: torch.Tensor, ridges: Sequence[float],
                     weight: float = 1.0) -> list[torch.Tensor]:
    """Solutions of ``(weight K + r I) alpha = targets`` for every ``r`` in ``ridges`` from one eigendecomposition.

    ``k`` (n, n) symmetric PSD, ``targets`` (n, c); returns float64 (n, c) tensors, one per ridge. Equal to the
    direct solves up to rounding (tested): ``K = Q diag(e) Q^T`` gives ``(weight K + r I)^{-1} = Q diag(1 / (weight
    e + r)) Q^T``.
    """
    e, q = torch.linalg.eigh(k.to(_F64))
    b = q.T @ targets.to(_F64)
    return [q @ (b / (weight * e + float(r))[:, None]) for r in ridges]


def distinct_rows(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(U, d) distinct rows of ``x`` (n, d) and the (n,) index of each row's distinct row."""
    u, inv = np.unique(np.asarray(x), axis=0, return_inverse=True)
    return u, inv.reshape(-1)


def spectral_applies(n_train: int, n_distinct: int) -> bool:
    """Whether the low-rank second cue makes the spectral solver cheaper than a Cholesky per grid point."""
    return 0 < n_distinct <= n_train // 4


DROP_RELATIVE = 1e-9


def _sqrt_factor(k_u: torch.Tensor, negligible: float = 0.0) -> torch.Tensor:
    """G (U, m) with ``G G^T = k_u`` (PSD, float64) up to the smallest eigenvalues summing to <= ``negligible``.

    Smooth RBF kernels (small gamma) are numerically low-rank; dropping eigenvalues changes ``P K_U P^T`` by at
    most ``max count x their sum`` in norm, so with ``negligible = DROP_RELATIVE x min ridge / max count`` the
    solved system changes by <= 1e-9 relative (far below the float32 path's rounding) and the U_t^2 work per
    grid point shrinks to U_t m."""
    s, v = torch.linalg.eigh(k_u)  # ascending
    s = torch.clamp(s, min=0.0)
    keep = int((torch.cumsum(s, 0) > negligible).nonzero()[0]) if float(s.sum()) > negligible else len(s) - 1
    return v[:, keep:] * torch.sqrt(s[keep:])[None, :]


REFINE_TOL = 1e-11
REFINE_MAX_ITER = 30


def _apply(a: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``a @ x[j]`` for every j of ``x`` (R, k, c), as one (n, k) @ (k, R c) product: (R, n, c)."""
    r, k, c = x.shape
    return (a @ x.permute(1, 0, 2).reshape(k, r * c)).reshape(-1, r, c).permute(1, 0, 2)


def gram32(a32: torch.Tensor, dinv: torch.Tensor) -> torch.Tensor:
    """``A^T diag(dinv_j) A`` for every row j of ``dinv`` (R, n), float32 (R, k, k) from ``a32`` (n, k).

    One (k, n) @ (n, k) product per j of the scaled transpose (A^T diag(dinv_j)) and A: faster here than a
    batched product of the (R, n, k) scaled copies (``benchmarks/bench_grid_solvers.py``)."""
    at = a32.T.contiguous()
    d32 = dinv.to(torch.float32)
    out = torch.empty((len(d32), a32.shape[1], a32.shape[1]), dtype=torch.float32)
    for j in range(len(d32)):
        torch.mm(at * d32[j][None, :], a32, out=out[j])
    return out


def woodbury_solve(h: torch.Tensor, dinv: torch.Tensor, b: torch.Tensor, s: float, c32: torch.Tensor,
                   tol: float = REFINE_TOL, max_iter: int = REFINE_MAX_ITER) -> tuple[torch.Tensor, torch.Tensor]:
    """x_j = C_j^{-1} H^T diag(dinv_j) b with ``C_j = I / s + H^T diag(dinv_j) H``, for every ridge j; and H x_j.

    ``h`` (n, m) float64, ``dinv`` (R, n) > 0, ``b`` (n, c), ``s`` > 0, ``c32`` (R, m, m): C_j rounded to float32
    (any float32 computation of it: ``gram32(h32, dinv) + I / s``, or through a shared factor). Returns float64 x
    (R, m, c) and H x (R, n, c).

    Mixed precision with iterative refinement (as LAPACK's dsposv): C_j is Cholesky-factored in float32 (forming
    C, n m^2, is the grid search's largest cost; float32 halves it), then every correction ``dx = C32^{-1} (rhs -
    C x)`` uses the float64 residual, applied through H (2 n m c flops: C itself is never formed in float64).
    The iteration contracts by ``rho = ||C32^{-1} (C - C32)|| <= s ||C - C32||`` (C >= I / s), float32 rounding
    (~1e-5 per step on the paper grid). It stops, for every ridge, once the error left in x is <= ``tol`` max|x|
    (1e-11; the float64 direct solve's own forward error is of order kappa(C) 1e-16, kappa up to ~1e5 on the
    paper grid): either the last correction is that small (``max|dx| <= tol max|x|``, the error before it), or
    the error after it, estimated from the observed contraction ``max|dx_k|^2 / max|dx_{k-1}|`` (a linear
    iteration's error after step k is ~ rho |dx_k|, rho ~ |dx_k| / |dx_{k-1}|), is, with a contraction below 1/2
    (so typically two corrections instead of three). Where the float32 factor is not positive definite or the
    iteration does not reach ``tol`` in ``max_iter`` steps, the float64 direct solve (:func:`woodbury_direct`)
    is used instead. Tested against it and against the n-sized solve.
    """
    rhs = h.T @ (dinv[:, :, None] * b[None])  # (R, m, c)
    l32, info = torch.linalg.cholesky_ex(c32)
    if bool((info == 0).all()):
        x = torch.cholesky_solve(rhs.to(torch.float32), l32).to(_F64)
        last = None
        for _ in range(max_iter):
            hx = _apply(h, x)
            res = rhs - x / s - _apply(h.T, dinv[:, :, None] * hx)
            dx = torch.cholesky_solve(res.to(torch.float32), l32).to(_F64)
            x = x + dx
            step, scale = dx.abs().amax(dim=(1, 2)), tol * x.abs().amax(dim=(1, 2))
            done = step <= scale
            if last is not None:  # the error left after this step, from the observed contraction
                done |= (step <= 0.5 * last) & (step * step <= scale * last)
            if bool(done.all()):
                return x, _apply(h, x)
            last = step
    return woodbury_direct(h, dinv, b, s)


def woodbury_direct(h: torch.Tensor, dinv: torch.Tensor, b: torch.Tensor, s: float
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`woodbury_solve` by float64 Cholesky factorizations of the formed C_j (the reference)."""
    hd = h[None] * dinv[:, :, None]
    c = hd.transpose(1, 2) @ h[None]
    c.diagonal(dim1=1, dim2=2).add_(1.0 / s)
    x = torch.cholesky_solve(h.T @ (dinv[:, :, None] * b[None]), torch.linalg.cholesky(c))  # C >= I / s: SPD
    return x, _apply(h, x)


def fold_scores(d1_tt: torch.Tensor, d1_vt: torch.Tensor, inv_t: np.ndarray, inv_v: np.ndarray,
                d2_u: torch.Tensor, y_t: np.ndarray, y_v: np.ndarray, classes: np.ndarray,
                configs: Sequence[tuple[float, tuple[float | None, ...]]], ridges: Sequence[float],
                shared_gram: bool | None = None) -> tuple[np.ndarray, int]:
    """Validation accuracy of every (configuration, ridge) of one fold, and the number of n_t eigendecompositions.

    ``d1_tt`` (n_t, n_t), ``d1_vt`` (n_v, n_t): the first cue's distances (kernel ``exp(-gamma_1 D)``);
    ``inv_t`` (n_t,), ``inv_v`` (n_v,): index of each row's second-cue vector into ``d2_u`` (U, U), the
    distances between the distinct vectors (kernel ``exp(-gamma_2 D)``); ``y_t`` (n_t,), ``y_v`` (n_v,) class ids
    among ``classes``. ``configs``: (w_first, (gamma_1 | None, gamma_2 | None)) as
    :meth:`edge.model_selection.GridSpec.configurations`; ``ridges``: the ridge (lam * n_t or lam) per lambda.
    ``shared_gram``: form C through the one B^T diag(1/d) B per (gamma_1, w) (True) or per gamma_2 (False);
    None: whichever costs fewer flops. Returns scores (n_configs, n_ridges).
    """
    targets = torch.as_tensor(one_vs_all_targets(y_t, classes), dtype=_F64)
    ut, lt = np.unique(inv_t, return_inverse=True)  # the fold's distinct training vectors; row -> local id
    lt_t = torch.as_tensor(lt.reshape(-1))
    iv_t = torch.as_tensor(np.asarray(inv_v))
    ut_t = torch.as_tensor(ut)
    cnt = torch.bincount(lt_t, minlength=len(ut)).to(_F64)
    p_y = torch.zeros((len(ut), targets.shape[1]), dtype=_F64).index_add_(0, lt_t, targets)  # P^T Y
    scores = np.zeros((len(configs), len(ridges)))
    index = {cfg: i for i, cfg in enumerate((w, tuple(g)) for w, g in configs)}
    g1s = sorted({g[0] for _, g in configs if g[0] is not None})
    g2s = sorted({g[1] for _, g in configs if len(g) > 1 and g[1] is not None})
    inner = sorted({w for w, g in configs if len(g) > 1 and g[0] is not None and g[1] is not None})

    accuracy = _accuracy(classes, y_v)
    second = _second_cue(d2_u, g2s, ut_t, iv_t, cnt, p_y, ridges, index, scores, accuracy)
    n_eig = 0
    for g1 in g1s:
        e, q = torch.linalg.eigh(torch.exp(d1_tt.to(_F64) * -g1))
        n_eig += 1
        b = q.T @ targets
        bv = torch.exp(d1_vt.to(_F64) * -g1) @ q  # K_1,vt Q
        i = index.get((1.0, (g1, None)) if len(configs[0][1]) > 1 else (1.0, (g1,)))
        if i is not None:
            for j, r in enumerate(ridges):
                scores[i, j] = accuracy(bv @ (b / (e + r)[:, None]))
        if inner:
            _combined_scores(g1, e, q, b, bv, lt_t, len(ut), second, g2s, inner, ridges, shared_gram, index, scores,
                             _accuracies(classes, y_v))
    return scores, n_eig


def _accuracy(classes: np.ndarray, y_v: np.ndarray):
    """Validation accuracy of scores (n_v, c)."""
    def accuracy(s: torch.Tensor) -> float:
        return float(np.mean(classes[torch.argmax(s, dim=1).numpy()] == y_v))
    return accuracy


def _accuracies(classes: np.ndarray, y_v: np.ndarray):
    """Validation accuracies of a batch of scores (n_ridges, n_v, c) -> (n_ridges,)."""
    def accuracies(s: torch.Tensor) -> np.ndarray:
        return np.mean(classes[torch.argmax(s, dim=2).numpy()] == y_v[None, :], axis=1)
    return accuracies


def _second_cue(d2_u: torch.Tensor, g2s: list[float], ut_t: torch.Tensor, iv_t: torch.Tensor, cnt: torch.Tensor,
                p_y: torch.Tensor, ridges: Sequence[float], index: dict, scores: np.ndarray, accuracy) -> dict:
    """gamma_2 -> (G (U_t, m) square-root factor of the training vectors' kernel, K_U validation rows x training
    vectors (n_v, U_t)); fills the second-cue-only configurations' scores."""
    second = {}
    for g2 in g2s:
        k_u = torch.exp(d2_u.to(_F64) * -g2)
        negligible = DROP_RELATIVE * min(ridges) / float(cnt.max())
        second[g2] = (_sqrt_factor(k_u[ut_t][:, ut_t], negligible), k_u[iv_t][:, ut_t])
        i = index.get((0.0, (None, g2)))
        if i is None:
            continue
        g, k_vu = second[g2]
        f = g.T @ (cnt[:, None] * g)
        rhs = g.T @ p_y
        eye = torch.eye(g.shape[1], dtype=_F64)
        for j, r in enumerate(ridges):
            x = torch.linalg.solve(f + r * eye, rhs)  # SPD, eigenvalues >= r
            scores[i, j] = accuracy(k_vu @ ((p_y - cnt[:, None] * (g @ x)) / r))
    return second


def _combined_scores(g1: float, e: torch.Tensor, q: torch.Tensor, b: torch.Tensor, bv: torch.Tensor,
                     lt_t: torch.Tensor, n_ut: int, second: dict, g2s: list[float], inner: list[float],
                     ridges: Sequence[float], shared_gram: bool | None, index: dict, scores: np.ndarray,
                     accuracies) -> None:
    """Fill the scores of the two-cue configurations (w, (gamma_1, gamma_2)) of one gamma_1 (its eigendecomposition
    ``e``, ``q`` of the first cue's training kernel; ``b = Q^T Y``, ``bv = K_1,vt Q``)."""
    n_t = q.shape[0]
    r_all = torch.tensor([float(r) for r in ridges], dtype=_F64)
    qp = torch.zeros((n_ut, n_t), dtype=_F64).index_add_(0, lt_t, q).T  # Q^T P (n_t, U_t)
    qp32 = qp.to(torch.float32)
    hs = {g2: qp @ second[g2][0] for g2 in g2s}  # H = Q^T P G (n_t, m) per gamma_2
    ms = [second[g2][0].shape[1] for g2 in g2s]
    # C = I / s + G^T (B^T D^-1 B) G with B = Q^T P: one n_t U_t^2 product for every gamma_2, unless the
    # per-gamma_2 H^T D^-1 H (n_t m^2 each) is cheaper (smooth kernels of small rank m)
    shared = shared_gram if shared_gram is not None else (
        n_t * n_ut ** 2 + sum(2 * n_ut ** 2 * m for m in ms) < sum(n_t * m * m for m in ms))
    h32s = {} if shared else {g2: hs[g2].to(torch.float32) for g2 in g2s}
    g32s = {g2: second[g2][0].to(torch.float32) for g2 in g2s} if shared else {}
    # The float32 C depends on (w, r) only through t = r / w: (w e + r)^-1 = (e + t)^-1 / w, so C32 =
    # N(t) / w + I / s with N(t) = G^T B^T (E + t I)^-1 B G. The grid repeats t (w = 0.1 and 0.4, or 0.2 and
    # 0.8, with ridges 4x apart): each distinct t's N is formed once (the float64 refinement uses the exact
    # dinv of (w, r), so the solution is the same to ``REFINE_TOL``)
    uses = Counter(float(r) / w for w in inner for r in ridges)
    parts: dict[float, dict[float, torch.Tensor]] = {}  # t -> gamma_2 -> N(t) (m, m) float32
    for w in inner:  # all ridges at once: batched (n_ridges, ...) products
        s = 1.0 - w
        dinv = 1.0 / (w * e[None, :] + r_all[:, None])  # (n_ridges, n_t)
        t_w = [float(r) / w for r in ridges]
        new = [t for t in dict.fromkeys(t_w) if t not in parts]
        if new:
            dinv_t = 1.0 / (e[None, :] + torch.tensor(new, dtype=_F64)[:, None])  # (n_new, n_t)
            if shared:
                m32 = gram32(qp32, dinv_t)  # (n_new, U_t, U_t)
                per = {g2: g32s[g2].T @ (m32 @ g32s[g2]) for g2 in g2s}
                del m32
            else:
                per = {g2: gram32(h32s[g2], dinv_t) for g2 in g2s}
            for k, t in enumerate(new):  # kept beyond this weight: an own copy, not a view of the batch
                parts[t] = {g2: per[g2][k].clone() if uses[t] > 1 else per[g2][k] for g2 in g2s}
            del per
        for g2 in g2s:
            _, k_vu = second[g2]
            c32 = torch.stack([parts[t][g2] for t in t_w]).div_(w)
            c32.diagonal(dim1=1, dim2=2).add_(1.0 / s)
            _, hx = woodbury_solve(hs[g2], dinv, b, s, c32)
            z = dinv[:, :, None] * (b[None] - hx)  # (n_ridges, n_t, c)
            scores[index[(w, (g1, g2))]] = accuracies(w * _apply(bv, z) + s * _apply(k_vu, _apply(qp.T, z)))
        for t in t_w:
            uses[t] -= 1
            if uses[t] == 0:
                del parts[t]
