"""Kernel functions of the paper (Gigli et al. 2018, III-C and IV-B): exp-chi2, RBF and the multi-cue sum.

- exp-chi2 (mDWT EMG cue): ``k(x, y) = exp(-gamma * sum_i (x_i - y_i)^2 / (x_i + y_i))``; inputs must be
  non-negative (:class:`KernelInputError` otherwise); a term with ``x_i + y_i = 0`` counts 0.
- RBF (CNN cue): ``k(x, y) = exp(-gamma * ||x - y||^2)``.
- multi-cue: ``k_mc(x, y) = sum_c w_c k_c(x^c, y^c)`` over named cues (:class:`MultiCueKernel`).

Distances are separated from the ``exp`` so that a grid search computes each distance matrix once and reuses
it for every gamma (:func:`cue_distances`, :func:`kernel_from_distance`).

Implementation: float32 by default. The chi2 distance runs compiled on the CPU (:mod:`edge.chi2_jit`, numba:
the sum over dimensions inside cache-sized tiles, compute-bound) and with torch ops on other devices
(:func:`chi2_distance_torch`, the reference, row blocks). Tested equal to the direct formula and to each other.
Shapes: features (n, d), distance/kernel matrices (n, m).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

from edge.low_rank import row_groups

KERNEL_TYPES = ("chi2", "rbf")
_BLOCK_ROWS = 512


class KernelInputError(ValueError):
    """Kernel input of the wrong shape, non-finite, or (exp-chi2) negative."""


def _as_tensor(x: np.ndarray | torch.Tensor, name: str, dtype: torch.dtype, check: bool = True) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x).to(dtype)
    if t.ndim != 2:
        raise KernelInputError(f"{name} must be 2-D (n, d), got shape {tuple(t.shape)}")
    if check:
        _check_finite(t, name)
    return t


def _check_finite(t: torch.Tensor, name: str) -> None:
    if not bool(torch.isfinite(t).all()):
        raise KernelInputError(f"{name} contains NaN or infinite values")


def check_nonnegative(x: torch.Tensor | np.ndarray, name: str = "x") -> None:
    """Raise :class:`KernelInputError` if any entry is negative (exp-chi2 needs x + y > 0 per term)."""
    t = torch.as_tensor(x)
    if t.numel() and float(t.min()) < 0:
        raise KernelInputError(
            f"exp-chi2 kernel needs non-negative features: {name} has minimum {float(t.min()):.3g} "
            "(mDWT features are sums of absolute values; check the feature extraction)")


def _check_chi2_inputs(x, y, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    xt, yt = _as_tensor(x, "x", dtype), _as_tensor(y, "y", dtype)
    if xt.shape[1] != yt.shape[1]:
        raise KernelInputError(f"feature dimensions differ: x has {xt.shape[1]}, y has {yt.shape[1]}")
    check_nonnegative(xt, "x")
    check_nonnegative(yt, "y")
    return xt, yt


def _jit_available() -> bool:
    global _JIT
    if _JIT is None:
        try:
            # imported here, not at the top: an optional extra (compute)
            from edge import chi2_jit  # noqa: F401  (numba: the ``compute`` extra)
            _JIT = True
        except ImportError:
            _JIT = False
    return _JIT


_JIT: bool | None = None


def chi2_distance(x: np.ndarray | torch.Tensor, y: np.ndarray | torch.Tensor,
                  dtype: torch.dtype = torch.float32, device: torch.device | str | None = None,
                  out: torch.Tensor | None = None) -> torch.Tensor:
    """Chi-square distance matrix ``D[i, j] = sum_k (x_ik - y_jk)^2 / (x_ik + y_jk)``, shape (n, m), >= 0.

    On the CPU (``device`` None or "cpu") by the compiled kernel :mod:`edge.chi2_jit` (numba, compute-bound;
    ``y is x``: the symmetric matrix from half of the terms, bit-identical); on another torch device, or without
    numba, by the torch formulation :func:`chi2_distance_torch` (the reference; tested equal within float32
    rounding). Returns a tensor on ``device`` (CPU by default); ``out``: a C-contiguous CPU (n, m) tensor of
    ``dtype`` to write into on the compiled path (a buffer reused across calls; other paths copy into it).
    Without ``out`` the result is allocated by torch: numpy advises the kernel to back large arrays with huge
    pages, and where transparent huge pages are "madvise" with direct compaction (this VM) the first touch of
    a fresh 20,000^2 float32 result then stalls for compaction: 4-6 s instead of 1.3-1.6 s for the whole
    symmetric distance computation after other large allocations (measured, one process).
    """
    symmetric = y is x
    xt, yt = _check_chi2_inputs(x, y, dtype)
    if (device is None or torch.device(device).type == "cpu") and _jit_available():
        # imported here, not at the top: keeps start-up fast
        from edge.chi2_jit import chi2_distance_jit

        if out is None:  # torch's allocation, not numpy's: see the docstring
            out = torch.empty((xt.shape[0], yt.shape[0]), dtype=dtype)
        chi2_distance_jit(xt.numpy(), None if symmetric else yt.numpy(), torch.get_num_threads(), out.numpy())
        return out
    d = _chi2_torch(xt, yt, dtype, device)
    return d if out is None else out.copy_(d)


def chi2_distance_torch(x: np.ndarray | torch.Tensor, y: np.ndarray | torch.Tensor,
                        dtype: torch.dtype = torch.float32, device: torch.device | str | None = None) -> torch.Tensor:
    """:func:`chi2_distance` with torch ops on ``device`` (default CPU): the reference, and the GPU path.

    Row blocks of :data:`_BLOCK_ROWS` using ``(x-y)^2/(x+y) = x + y - 4 / (1/x + 1/y)``: per dimension an add, a
    reciprocal and an accumulate over the (rows, m) block (x = 0 gives 1/x = inf and a 0 term, as it should).
    Memory-bound on a CPU (three passes over the block per dimension)."""
    xt, yt = _check_chi2_inputs(x, y, dtype)
    return _chi2_torch(xt, yt, dtype, device)


def _chi2_torch(xt: torch.Tensor, yt: torch.Tensor, dtype: torch.dtype,
                device: torch.device | str | None) -> torch.Tensor:
    dev = torch.device(device) if device is not None else torch.device("cpu")
    xt, yt = xt.to(dev), yt.to(dev)
    rx = 1.0 / xt  # inf where x == 0: then 1/(1/x + 1/y) = 0, the correct limit
    ry_t = (1.0 / yt).T.contiguous()
    sx, sy = xt.sum(1), yt.sum(1)
    n, m = xt.shape[0], yt.shape[0]
    out = torch.empty((n, m), dtype=dtype, device=dev)
    tmp = torch.empty((min(_BLOCK_ROWS, max(n, 1)), m), dtype=dtype, device=dev)
    for r0 in range(0, n, _BLOCK_ROWS):
        r1 = min(r0 + _BLOCK_ROWS, n)
        acc = out[r0:r1]
        acc.zero_()
        t = tmp[: r1 - r0]
        for d in range(xt.shape[1]):
            torch.add(rx[r0:r1, d : d + 1], ry_t[d], out=t)
            t.reciprocal_()
            acc.add_(t)
        acc.mul_(-4.0).add_(sx[r0:r1, None]).add_(sy[None, :])
    return out.clamp_min_(0.0)


def sq_euclidean_distance(x: np.ndarray | torch.Tensor, y: np.ndarray | torch.Tensor,
                          dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Squared Euclidean distance matrix, shape (n, m), >= 0.

    Held CNN features repeat (one vector per fixation, held for many samples), so the distances are computed
    between the unique rows only and gathered: cost O(U_x U_y d) instead of O(n m d).
    """
    xt, yt = _as_tensor(x, "x", dtype, check=False), _as_tensor(y, "y", dtype, check=False)
    if xt.shape[1] != yt.shape[1]:
        raise KernelInputError(f"feature dimensions differ: x has {xt.shape[1]}, y has {yt.shape[1]}")
    du, ix, iy = _distinct_sq_distances(xt, yt, dtype)
    return du[ix][:, iy]


def _distinct_sq_distances(xt: torch.Tensor, yt: torch.Tensor, dtype: torch.dtype
                           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Squared distances (U_x, U_y) in ``dtype`` between the distinct rows, and each row's distinct-row index."""
    fx, ix = row_groups(xt.numpy())
    fy, iy = row_groups(yt.numpy())
    ux, uy = xt[torch.as_tensor(fx)], yt[torch.as_tensor(fy)]
    _check_finite(ux, "x")  # on the distinct rows only: held features repeat
    _check_finite(uy, "y")
    du = _sq_dist_dense(ux.to(torch.float64), uy.to(torch.float64)).to(dtype)
    return du, torch.as_tensor(ix), torch.as_tensor(iy)


def _sq_dist_dense(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    d = (x * x).sum(1)[:, None] + (y * y).sum(1)[None, :] - 2.0 * (x @ y.T)
    return d.clamp_min_(0.0)


def distance(kind: str, x: np.ndarray | torch.Tensor, y: np.ndarray | torch.Tensor,
             dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The distance matrix the kernel ``kind`` ("chi2" or "rbf") exponentiates."""
    if kind == "chi2":
        return chi2_distance(x, y, dtype)
    if kind == "rbf":
        return sq_euclidean_distance(x, y, dtype)
    raise KernelInputError(f"unknown kernel {kind!r}; expected one of {KERNEL_TYPES}")


def kernel_from_distance(dist: torch.Tensor, gamma: float) -> torch.Tensor:
    """``exp(-gamma * dist)`` (new tensor)."""
    if not gamma > 0:
        raise KernelInputError(f"gamma must be > 0, got {gamma}")
    return torch.exp(dist * (-float(gamma)))


def exp_chi2_kernel(x, y, gamma: float, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """exp-chi2 kernel matrix (n, m) of the paper's equation for the mDWT cue."""
    return kernel_from_distance(chi2_distance(x, y, dtype), gamma)


def rbf_kernel(x, y, gamma: float, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """RBF kernel matrix (n, m) of the paper's equation for the CNN cue."""
    return kernel_from_distance(sq_euclidean_distance(x, y, dtype), gamma)


@dataclass(frozen=True)
class CueKernel:
    """One cue of a multi-cue kernel: a named feature block, its kernel type, width and weight."""

    name: str
    kind: str  # "chi2" | "rbf"
    gamma: float
    weight: float

    def __post_init__(self) -> None:
        if self.kind not in KERNEL_TYPES:
            raise KernelInputError(f"cue {self.name!r}: unknown kernel {self.kind!r}; expected {KERNEL_TYPES}")
        if not self.gamma > 0:
            raise KernelInputError(f"cue {self.name!r}: gamma must be > 0, got {self.gamma}")
        if not (self.weight >= 0 and np.isfinite(self.weight)):
            raise KernelInputError(f"cue {self.name!r}: weight must be finite and >= 0, got {self.weight}")


Cues = Mapping[str, "np.ndarray | torch.Tensor"]


class MultiCueKernel:
    """``k_mc(x, y) = sum_c w_c k_c(x^c, y^c)`` over any number of named cues.

    Samples are given as a mapping cue name -> (n, d_c) array; all cues must have the same n. Cues of weight 0
    are skipped (their features may then be absent).
    """

    def __init__(self, cues: list[CueKernel] | tuple[CueKernel, ...]):
        names = [c.name for c in cues]
        if not cues or len(set(names)) != len(names):
            raise KernelInputError(f"need at least one cue with distinct names, got {names}")
        if sum(c.weight for c in cues) <= 0:
            raise KernelInputError("at least one cue weight must be > 0")
        self.cues = tuple(cues)

    @property
    def active(self) -> tuple[CueKernel, ...]:
        return tuple(c for c in self.cues if c.weight > 0)

    def __call__(self, x: Cues, y: Cues, dtype: torch.dtype = torch.float32,
                 distances: Mapping[str, torch.Tensor] | None = None) -> torch.Tensor:
        """Kernel matrix (n, m). ``distances`` may give a cue's precomputed (n, m) distance matrix in ``dtype``
        (e.g. a sub-matrix of one computed for a larger set); it is consumed (overwritten in place)."""
        out = None
        for cue in self.active:
            if cue.name not in x or cue.name not in y:
                raise KernelInputError(f"cue {cue.name!r} missing from the samples (have {sorted(x)})")
            if distances is not None and cue.name in distances:
                d = distances[cue.name]
                if d.dtype != dtype or tuple(d.shape) != (len(x[cue.name]), len(y[cue.name])):
                    raise KernelInputError(f"cue {cue.name!r}: precomputed distances {tuple(d.shape)} {d.dtype}, "
                                           f"need {(len(x[cue.name]), len(y[cue.name]))} {dtype}")
            elif cue.kind == "rbf":  # held features: the kernel of the distinct rows, gathered (one n x m pass)
                out = _add_gathered_rbf(out, cue, x[cue.name], y[cue.name], dtype)
                continue
            else:
                d = distance(cue.kind, x[cue.name], y[cue.name], dtype)
            k = d.mul_(-cue.gamma).exp_()  # in place: memory
            if out is None:
                out = k if cue.weight == 1.0 else k.mul_(cue.weight)
            else:
                out.add_(k, alpha=cue.weight)
            del k
        assert out is not None
        return out


def _add_gathered_rbf(out: torch.Tensor | None, cue: CueKernel, x, y, dtype: torch.dtype) -> torch.Tensor:
    """``out + w exp(-gamma D)`` (or a new matrix if ``out`` is None) with D of the distinct rows, gathered in row
    blocks (no n x m temporary)."""
    xt, yt = _as_tensor(x, "x", dtype, check=False), _as_tensor(y, "y", dtype, check=False)
    if xt.shape[1] != yt.shape[1]:
        raise KernelInputError(f"feature dimensions differ: x has {xt.shape[1]}, y has {yt.shape[1]}")
    du, ix, iy = _distinct_sq_distances(xt, yt, dtype)
    ku = du.mul_(-cue.gamma).exp_().mul_(cue.weight)
    kx = ku[ix]  # (n, U_y)
    if out is None:
        return kx[:, iy]
    for r0 in range(0, len(kx), _BLOCK_ROWS):
        out[r0:r0 + _BLOCK_ROWS].add_(kx[r0:r0 + _BLOCK_ROWS][:, iy])
    return out


def principal_submatrix(d: torch.Tensor, rows: np.ndarray) -> torch.Tensor:
    """``d[rows][:, rows]`` as a new C-contiguous (k, k) tensor, for sorted distinct ``rows`` (k,) of (n, n) ``d``.

    Copied run by run of consecutive rows (slices: memcpy-speed) rather than by a two-step gather (which
    writes an extra (k, n) copy and gathers every element): 0.4 s against 1.4 s at n = 20,000 when the rows are
    one range (the protocol's visual rows: all but those before the first fixation). Many short runs (more
    than :data:`_MAX_RUNS`) fall back to ``index_select``; the result is the same either way."""
    runs = index_runs(rows)
    if not runs or len(runs) > _MAX_RUNS:
        idx = torch.as_tensor(np.asarray(rows, dtype=np.int64))
        return d.index_select(0, idx).index_select(1, idx)
    k = sum(hi - lo for lo, hi in runs)
    out = torch.empty((k, k), dtype=d.dtype)
    at = np.cumsum([0] + [hi - lo for lo, hi in runs])[:-1]  # where each run starts in the result
    for (lo, hi), a in zip(runs, at, strict=True):
        for (lo2, hi2), a2 in zip(runs, at, strict=True):
            out[a:a + hi - lo, a2:a2 + hi2 - lo2] = d[lo:hi, lo2:hi2]
    return out


def index_runs(rows: np.ndarray) -> list[tuple[int, int]]:
    """The maximal ranges ``[lo, hi)`` of consecutive values of sorted distinct indices ``rows`` (k,), in order
    (``[(3, 7)]`` for 3, 4, 5, 6; ``[]`` for none). Raises ValueError for unsorted, repeated or non-1-D rows."""
    rows = np.asarray(rows, dtype=np.int64)
    step = np.diff(rows) if rows.ndim == 1 else None
    if step is None or bool(np.any(step <= 0)):
        raise ValueError("rows must be a sorted 1-D array of distinct indices")
    breaks = np.flatnonzero(step != 1) + 1
    starts, ends = np.r_[0, breaks], np.r_[breaks, len(rows)]
    return [] if len(rows) == 0 else [(int(rows[a]), int(rows[b - 1]) + 1) for a, b in zip(starts, ends, strict=True)]


_MAX_RUNS = 16


def n_samples(x: Cues) -> int:
    """Number of samples of a cue mapping (all cues must agree)."""
    sizes = {name: len(v) for name, v in x.items()}
    if len(set(sizes.values())) != 1:
        raise KernelInputError(f"cues have different sample counts: {sizes}")
    return next(iter(sizes.values()))
