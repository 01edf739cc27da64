"""Training a subject's multi-cue model from a recording: the grid by name, the visual cue, :func:`train_recording`.

Shared by ``gazegrasp train``, ``gazegrasp evaluate``'s jobs and the demo's model cache.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from edge.reduced_set import DEFAULT_TICK_BUDGET, TickBudgetParams

GRIDS = ("paper", "small")


def grid_by_name(name: str):
    """"paper" (IV-B), "small" (demo), or a JSON file of :meth:`edge.model_selection.GridSpec.to_json` fields."""
    # imported here, not at the top: keeps start-up fast
    from edge.model_selection import GridSpec

    if name == "paper":
        return GridSpec()
    if name == "small":
        return GridSpec.small()
    if name.endswith(".json"):
        return GridSpec.from_json({**GridSpec().to_json(), **json.loads(Path(name).read_text())})
    raise ValueError(f"unknown grid {name!r}; expected one of {GRIDS} or a .json file")


def visual_cue(rec, frontend_output, backbone: str | None = None, cache_dir: str | Path | None = None,
               progress: bool = True) -> tuple[np.ndarray | None, np.ndarray | None, str | None]:
    """(fixation detection times (K,) s, features (K, dim), backbone name) of a recording; Nones without video.

    ``frontend_output``: :func:`edge.frontend.process_recording` of ``rec`` (its fixation start events).
    """
    if rec.video is None or len(rec.gaze_t) == 0:
        return None, None, None
    # imported here, not at the top: keeps start-up fast
    from edge.backbones import DEFAULT_BACKBONE
    from sim_sources.feature_cache import fixation_features

    name = backbone or DEFAULT_BACKBONE
    fixations = [f for f in frontend_output.fixations if not f.ended]
    if not fixations:
        return None, None, name
    feats = np.asarray(fixation_features(rec, fixations, name, None, cache_dir, progress=progress), np.float32)
    times = np.array([f.t for f in fixations], np.float64)
    keep = np.r_[True, np.diff(times) > 0]  # one feature per detection time (hold needs increasing times)
    return times[keep], feats[keep], name


DEFAULT_TICK_ROWS = DEFAULT_TICK_BUDGET.rows


def tick_budget_rows(text: str) -> int | None:
    """``--tick-budget``: a positive row count, or "all" (None: the full model on the tick path)."""
    if text.strip().lower() == "all":
        return None
    try:
        rows = int(text)
    except ValueError:
        rows = 0
    if rows < 1:
        raise argparse.ArgumentTypeError(f"expected a row count >= 1 or 'all', got {text!r}")
    return rows


def session_samples(rec, dataset, vision: bool = True, backbone: str | None = None,
                    cache_dir: str | Path | None = None):
    """(samples, excluded sample count, fixation times or None, backbone name or None, (front-end end, vision end)
    perf_counter times) of a recording: its relabeled :class:`edge.datasets.SampleSet` with the visual cue when
    ``vision`` and the recording has video, the samples in the recording's excluded spans left out."""
    # imported here, not at the top: keeps start-up fast
    from edge.datasets import recording_samples
    from edge.frontend import process_recording

    times = feats = name = None
    front = process_recording(rec, dataset.frontend)
    t1 = time.perf_counter()
    if vision:
        times, feats, name = visual_cue(rec, front, backbone, cache_dir)
    t2 = time.perf_counter()
    samples = recording_samples(rec, dataset, True, times, feats, front)
    excluded = 0
    spans = rec.meta.get("excluded_spans") or []
    if spans:
        # imported here, not at the top: keeps start-up fast
        from edge.cue_labels import excluded_mask

        drop = excluded_mask(samples.t, spans, dataset.frontend.mdwt.window_s)
        excluded = int(drop.sum())
        samples = samples.take(np.flatnonzero(~drop))
    return samples, excluded, times, name, (t1, t2)


def train_recording(rec, grid: str = "paper", backbone: str | None = None, vision: bool = True,
                    cache_dir: str | Path | None = None, repetitions=None, progress: bool = False,
                    tick_budget_rows: int | None = DEFAULT_TICK_ROWS):
    """Train a :class:`edge.model_io.GraspModel` for ``rec`` (the demo calls this). ``grid``: "paper" | "small".
    ``tick_budget_rows``: the most training rows on the per-tick path (:mod:`edge.reduced_set`; None: all)."""
    # imported here, not at the top: keeps start-up fast
    from edge.evaluation import TrainParams, train_model

    params = TrainParams(grid=grid_by_name(grid))
    t0 = time.perf_counter()
    samples, excluded, times, name, (t1, t2) = session_samples(rec, params.dataset, vision, backbone, cache_dir)
    model = train_model(rec, params, backbone=name, repetitions=repetitions, progress=progress, samples=samples,
                        tick_budget=TickBudgetParams(tick_budget_rows))
    model.info.update({"frontend_s": t1 - t0, "vision_s": t2 - t1, "total_s": time.perf_counter() - t0,
                       "grid_name": grid if grid in GRIDS else Path(grid).name, "excluded_samples": excluded,
                       "cue_labels": rec.meta.get("cue_labels")})
    model.info["n_fixations"] = 0 if times is None else len(times)
    model.info.update(onset_calibration(rec, params.dataset.frontend))
    return model


def onset_calibration(rec, frontend) -> dict:
    """The onset rule's parameters and the user's rest reference learned from the recording's labelled rest
    (what the fusion peer's detector starts from: :func:`peers.fusion._front_end`)."""
    # imported here, not at the top: keeps start-up fast
    from edge.onset_rules import ReferenceError, fit_reference_masked
    from edge.powerline import causal_powerline

    out: dict = {"onset_params": asdict(frontend.onsets)}
    if frontend.onsets.referenced and rec.labels is not None:
        y = causal_powerline(np.asarray(rec.emg), rec.emg_fs, frontend.powerline)
        try:
            ref = fit_reference_masked(y, rec.emg_fs, np.asarray(rec.labels.repetition) == 0, frontend.onsets)
            out["onset_reference"] = ref.to_dict()
        except ReferenceError as exc:  # the peer then learns the rest level from its first seconds
            out["onset_reference_error"] = str(exc)
    return out


def format_choice(name: str, c: dict) -> str:
    """One line per classifier: CV accuracy, weights, lambda and gammas as powers of two, grid edges."""
    def power(v):
        return "-" if v is None else f"2^{np.log2(v):.0f}"

    parts = [f"{name:<8} cv accuracy {100 * c.get('cv_accuracy', float('nan')):5.1f} %",
             f"w_emg {c.get('w_emg', 1.0):.2f}", f"lambda {power(c.get('lambda'))}"]
    if c.get("gamma_emg") is not None:
        parts.append(f"gamma_emg {power(c['gamma_emg'])}")
    if c.get("gamma_cnn") is not None:
        parts.append(f"gamma_cnn {power(c['gamma_cnn'])}")
    edges = c.get("grid_edges") or []
    line = ", ".join(parts)
    return line + (f"  (at a grid edge: {', '.join(edges)}; widen the grid?)" if edges else "")
