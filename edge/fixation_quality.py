"""Scoring detected fixations and relabeled onsets against a synthetic recording's ground truth.

Evaluation only (reads ``Recording.truth``; the online pipeline never does). Definitions:
- a movement is HIT when a detected fixation (start event) on the movement's target object is detected at a
  time t in [previous movement's true EMG offset, true EMG onset + ``after_onset_s`` = 0.5 s];
- "on the target": the target's ground-truth mask in the scene frame at t (the latest frame at or before t)
  contains a pixel within ``radius`` (normalized, default 0.01 ~ 1 degree horizontally, the tracker's
  accuracy budget) of the fixation point; without masks, the true fixation in progress at t is on the target;
- false fixations: detected fixations that are not on the target of a movement within such a window,
  per minute of recording;
- timing error: first on-target detection time minus the true EMG onset (ms; negative = before the onset);
- relabel error: |relabeled onset - true EMG onset| per movement (ms), median and 90th percentile.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.fixations import Fixation
from edge.recording import Movement, Recording, frame_index_at
from edge.relabel import RelabeledMovement


@dataclass(frozen=True)
class QualityParams:
    after_onset_s: float = 0.5
    radius: float = 0.01
    mask_size: tuple[int, int] = (480, 270)


def _movements(rec: Recording) -> tuple[Movement, ...]:
    return rec.truth.movements if rec.truth is not None and rec.truth.movements else rec.movements


class _TargetCheck:
    def __init__(self, rec: Recording, params: QualityParams) -> None:
        self.rec, self.p = rec, params
        truth = rec.truth
        self.use_masks = truth is not None and truth.masks is not None and rec.video is not None
        self.method = "mask" if self.use_masks else "true-fixation"

    def __call__(self, f: Fixation, object_id: int) -> bool:
        truth = self.rec.truth
        if truth is None:
            return False
        if self.use_masks:
            w, h = self.p.mask_size
            idx = frame_index_at(self.rec.video.frame_times, f.t)
            mask = np.asarray(truth.masks(idx, object_id, self.p.mask_size), bool)
            px, py = f.x * w, f.y * h
            r = max(self.p.radius * w, 1.0)
            x0, x1 = int(max(np.floor(px - r), 0)), int(min(np.ceil(px + r) + 1, w))
            y0, y1 = int(max(np.floor(py - r), 0)), int(min(np.ceil(py + r) + 1, h))
            if x1 <= x0 or y1 <= y0:
                return False
            yy, xx = np.mgrid[y0:y1, x0:x1]
            near = (xx + 0.5 - px) ** 2 + (yy + 0.5 - py) ** 2 <= r * r
            return bool(np.any(mask[y0:y1, x0:x1] & near))
        fx = np.asarray(truth.fixations)
        if fx.size == 0:
            return False
        now = (fx[:, 0] <= f.t) & (fx[:, 1] >= f.t)
        return bool(np.any(fx[now, 2] == object_id))


def score_fixations(rec: Recording, fixations: list[Fixation], relabeled: list[RelabeledMovement] | None = None,
                    params: QualityParams | None = None) -> dict:
    """Quality figures (see module docstring) as a JSON-ready dict."""
    p = params or QualityParams()
    moves = _movements(rec)
    check = _TargetCheck(rec, p)
    starts = [f for f in fixations if not f.ended]
    t = np.array([f.t for f in starts])
    true_ids: set[int] = set()
    hits, timing = 0, []
    for k, m in enumerate(moves):
        if not np.isfinite(m.emg_onset):
            continue
        lo = moves[k - 1].emg_offset if k and np.isfinite(moves[k - 1].emg_offset) else -np.inf
        hi = m.emg_onset + p.after_onset_s
        cand = [starts[i] for i in np.flatnonzero((t >= lo) & (t <= hi))] if len(t) else []
        on = [f for f in cand if check(f, m.object)]
        true_ids.update(f.id for f in on)
        if on:
            hits += 1
            timing.append((on[0].t - m.emg_onset) * 1e3)
    n_moves = sum(1 for m in moves if np.isfinite(m.emg_onset))
    minutes = rec.duration_s / 60.0
    n_false = sum(1 for f in starts if f.id not in true_ids)
    out = {
        "movements": n_moves,
        "hits": hits,
        "hit_rate": hits / n_moves if n_moves else float("nan"),
        "fixations": len(starts),
        "false": n_false,
        "false_per_min": n_false / minutes if minutes > 0 else float("nan"),
        "timing_error_ms_median": float(np.median(timing)) if timing else float("nan"),
        "timing_error_ms_abs_median": float(np.median(np.abs(timing))) if timing else float("nan"),
        "target_method": check.method,
    }
    out.update(_relabel_errors(rec, moves, relabeled))
    return out


def _relabel_errors(rec: Recording, moves: tuple[Movement, ...], relabeled: list[RelabeledMovement] | None) -> dict:
    nan = float("nan")
    if not relabeled:
        return {"relabel_error_ms_median": nan, "relabel_error_ms_p90": nan, "relabel_offset_error_ms_median": nan}
    stim_t = np.array([rec.emg_t[r.stim_start] for r in relabeled])
    on_err, off_err = [], []
    for m in moves:
        if not np.isfinite(m.emg_onset):
            continue
        j = int(np.argmin(np.abs(stim_t - m.stimulus_start)))
        if abs(stim_t[j] - m.stimulus_start) > 0.05:
            continue
        r = relabeled[j]
        on_err.append(abs(rec.emg_t[r.start] - m.emg_onset) * 1e3)
        if np.isfinite(m.emg_offset):
            off_err.append(abs(rec.emg_t[min(r.end, len(rec.emg_t) - 1)] - m.emg_offset) * 1e3)
    return {
        "relabel_error_ms_median": float(np.median(on_err)) if on_err else nan,
        "relabel_error_ms_p90": float(np.percentile(on_err, 90)) if on_err else nan,
        "relabel_offset_error_ms_median": float(np.median(off_err)) if off_err else nan,
    }
