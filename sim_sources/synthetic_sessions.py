"""Several sessions of one synthetic subject, with drift, as recordings and as a segment dataset.

``gazegrasp synth --sessions N --drift SPEC`` generates N sessions of each subject: the same anatomy
(``subject_seed``), a new timeline, noise and scene per session, and each session's drift drawn by
:func:`sim_sources.synthetic_drift.session_drifts` (session 1 the reference donning). Each session is a
recording (``OUT/S001_s1``, ``OUT/S001_s2``, ...: gaze, video and ground truth included, for the vision-supervised
adaptation), and ``--segments DIR`` also writes the EMG as an imported segment dataset (the format of
``gazegrasp import``) so that the cross-session evaluation of real data runs on it unchanged::

    gazegrasp evaluate --data DIR --train s1 --test s2,s3 --adapt none,recalibrate

Segments: one per movement (its stimulus interval; class = the grasp id, rep = the repetition, field ``task`` =
the task's index in the session, so two tasks of one grasp stay apart) and one rest segment per repetition
(class 0, rep = that repetition: the rest between the previous movement's stimulus end + ``release_s`` and the
first movement of the repetition), never glued.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from edge.recording import Recording
from edge.taxonomy import GRASPS
from sim_sources.segments import SegmentInfo

REST_CLASS = "0"
#: rest after a movement's stimulus end that still holds its release burst, s
RELEASE_S = 1.0
#: shortest rest segment kept, s
MIN_REST_S = 0.5


def session_name(subject: str, k: int) -> str:
    """The recording directory / subject name of session ``k`` (1-based) of ``subject``."""
    return f"{subject}_s{k}"


def recording_segments(rec: Recording, subject: str, session: str) -> Iterator[tuple[SegmentInfo, np.ndarray]]:
    """(info, (T, C) float64 volts) of every movement and of one rest stretch per repetition (module doc)."""
    t = rec.emg_t
    rest_done: set[int] = set()
    prev_end = 0.0
    for m in rec.movements:
        rep = int(m.repetition)
        if rep not in rest_done:
            a, b = np.searchsorted(t, prev_end + (RELEASE_S if prev_end > 0 else 0.0)), np.searchsorted(
                t, m.stimulus_start)
            if (b - a) / rec.emg_fs >= MIN_REST_S:
                rest_done.add(rep)
                yield _info(subject, session, rep, REST_CLASS, None, a, b), np.asarray(rec.emg[a:b], np.float64)
        a, b = np.searchsorted(t, m.stimulus_start), np.searchsorted(t, m.stimulus_end)
        if b > a:
            yield _info(subject, session, rep, str(int(m.grasp)), m.index, a, b), np.asarray(rec.emg[a:b],
                                                                                           np.float64)
        prev_end = m.stimulus_end


def segment_classes() -> dict[str, str]:
    """Class field value -> grasp name (0 = rest)."""
    return {str(i): name for i, name in enumerate(GRASPS)}


def _info(subject: str, session: str, rep: int, label: str, task: int | None, a: int, b: int) -> SegmentInfo:
    fields = {"subject": subject, "session": session, "rep": str(rep), "class": label,
              "task": "rest" if task is None else str(task)}
    rel = f"{subject}/{session}/{fields['task']}_R{rep}_C{label}[{a}:{b}]"  # the source: recording samples a..b
    return SegmentInfo(path=Path(rel), relpath=rel, subject=subject, session=session, rep=str(rep), label=label,
                       fields=fields)
