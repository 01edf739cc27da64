"""Reader (and writer, for tests and interchange) of MeganePro dataset 1 files, ``S<NNN>_ex1.mat``.

Layout (classic MATLAB file, all modalities resampled onto the EMG time axis, T rows):
``emg`` (T, 12) single volts (electrodes 1-8 upper ring, 9-12 lower), ``ts`` (T, 1) seconds with pauses,
``acc`` (T, 36), ``gazepoint`` (T, 2) + ``gazepoint_invalid`` (T, 1), ``pupildiameterleft/right`` (+ ``_invalid``),
``tobiiacc``/``tobiigyr`` (T, 3) (+ ``_invalid``); per-sample labels ``grasp``, ``grasprepetition``, ``object``,
``objectpart``, ``objectrepetition``, ``position``, ``dynamic`` and their relabeled twins ``regrasp``,
``regrasprepetition``, ``reobject``, ``reobjectpart``, ``reobjectrepetition``, ``reposition``, ``redynamic``.
Exceptions: S024 lacks electrode 8, S039 and S115 have 7 upper electrodes (11 columns), S108 has the upper
ring only (8 columns).

Choices where the dataset documentation is not available here (all recorded in ``Recording.meta``):
- Required fields: ``emg``, ``ts``, ``grasp``, ``grasprepetition``, ``object``, ``position``, ``dynamic``,
  ``gazepoint``, ``gazepoint_invalid``; everything else is optional (``regrasp``/``regrasprepetition`` fill the
  relabeled labels when present).
- ``meta["electrodes"]``: 1-based electrode numbers of the columns: 11 columns -> 1-7, 9-12 (electrode 8
  missing; for S039/S115 this numbers the 7 upper electrodes 1-7), 8 columns -> 1-8, 12 -> 1-12.
- ``emg_fs`` is the median sample rate of ``ts`` (1926 Hz nominal); gaps in ``ts`` are kept as they are.
  ``ts`` must be non-decreasing.
- Gaze: the EMG-rate copy is decimated back to ~``gaze_fs`` (every k-th sample, k = round(emg_fs / gaze_fs));
  ``gaze_fs=None`` keeps every row. If the valid gaze values exceed 1.5 they are taken as scene-camera pixels
  and divided by 1920 x 1080 (``meta["gaze_units"]`` says which). Invalid samples (flag set, or NaN) are NaN.
- Label values are passed through as stored (object and position codings of MDS1 are not verified to match
  :mod:`edge.taxonomy`); movements are the runs of constant non-zero ``grasp`` (with their repetition).
- Video: a file beside the .mat with the same stem (``S010_ex1.mp4``/``.avi``/``.mkv``), frame i at
  ``ts[0] + i / fps``; unverified against the real dataset's naming and alignment.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io

from edge.recording import Labels, Recording, RecordingError, movements_from_labels
from sim_sources.video_file import FileVideo

REQUIRED = ("emg", "ts", "grasp", "grasprepetition", "object", "position", "dynamic", "gazepoint",
            "gazepoint_invalid")
LABEL_FIELDS = ("grasp", "grasprepetition", "object", "objectpart", "objectrepetition", "position", "dynamic")
RELABEL_FIELDS = tuple("re" + f for f in LABEL_FIELDS)
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mkv")
GAZE_PIXELS = (1920.0, 1080.0)


def subject_from_filename(path: str | os.PathLike) -> str:
    name = Path(path).name
    m = re.match(r"^(S\d+)_ex\d+\.mat$", name)
    if not m:
        raise RecordingError(f"{path}: not an MDS1 file name (expected S<NNN>_ex1.mat)")
    return m.group(1)


def electrodes_for(n_columns: int) -> list[int]:
    if n_columns == 11:
        return [*range(1, 8), *range(9, 13)]
    return list(range(1, n_columns + 1))


def _column(mat: dict[str, Any], name: str, n: int | None, path: Path, width: int = 1) -> np.ndarray:
    if name not in mat:
        raise RecordingError(f"{path}: missing field {name!r}")
    a = np.asarray(mat[name])
    if width == 1 and a.ndim == 2 and 1 in a.shape:
        a = a.reshape(-1)
    ok = (a.ndim == 1) if width == 1 else (a.ndim == 2 and a.shape[1] == width)
    if not ok or (n is not None and len(a) != n):
        want = f"({n if n is not None else 'T'}{', ' + str(width) if width > 1 else ', 1'})"
        raise RecordingError(f"{path}: field {name!r} has shape {a.shape}, expected {want}")
    if not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise RecordingError(f"{path}: field {name!r} is not numeric ({a.dtype})")
    return a


def load_mds1(path: str | os.PathLike, gaze_fs: float | None = 100.0) -> Recording:
    """Read one MDS1 subject file into a :class:`Recording` (see the module docstring for the choices)."""
    p = Path(path)
    subject = subject_from_filename(p)
    try:
        # only the fields used: a 40-minute subject's acc/IMU columns alone are hundreds of MB
        mat = scipy.io.loadmat(str(p), variable_names=[*REQUIRED, "regrasp", "regrasprepetition"])
    except NotImplementedError as exc:  # MATLAB v7.3 = HDF5
        raise RecordingError(f"{p}: MATLAB v7.3 (HDF5) files are not supported; MDS1 files are classic .mat") from exc
    except Exception as exc:  # scipy's parser raises many types on a corrupt file (IndexError, MatReadError, ...)
        raise RecordingError(f"{p}: unreadable MATLAB file ({type(exc).__name__}: {exc})") from exc
    for name in REQUIRED:
        if name not in mat:
            raise RecordingError(f"{p}: missing field {name!r}")
    emg = np.asarray(mat["emg"])
    if emg.ndim != 2 or emg.shape[0] < 2 or not 1 <= emg.shape[1] <= 12:
        raise RecordingError(f"{p}: field 'emg' has shape {emg.shape}, expected (T, 8..12)")
    if not np.issubdtype(emg.dtype, np.floating):
        raise RecordingError(f"{p}: field 'emg' must be floating point volts, got {emg.dtype}")
    n, n_ch = emg.shape
    ts = _column(mat, "ts", n, p).astype(np.float64)
    if not np.all(np.isfinite(ts)):
        raise RecordingError(f"{p}: field 'ts' has non-finite time stamps")
    dts = np.diff(ts)
    if np.any(dts < 0):
        raise RecordingError(f"{p}: field 'ts' is not non-decreasing (first backwards step at row "
                             f"{int(np.argmax(dts < 0)) + 1})")
    pos_dts = dts[dts > 0]
    if len(pos_dts) == 0:
        raise RecordingError(f"{p}: field 'ts' does not advance")
    emg_fs = float(1.0 / np.median(pos_dts))
    labels = {name: _column(mat, name, n, p) for name in ("grasp", "grasprepetition", "object", "position", "dynamic")}
    regrasp = _column(mat, "regrasp", n, p).astype(np.int16) if "regrasp" in mat else None
    rerep = _column(mat, "regrasprepetition", n, p).astype(np.int16) if "regrasprepetition" in mat else None
    lab = Labels(labels["grasp"].astype(np.int16), labels["grasprepetition"].astype(np.int16),
                 labels["object"].astype(np.int16), labels["position"].astype(np.int8),
                 labels["dynamic"].astype(np.int8), regrasp, rerep)

    gp = _column(mat, "gazepoint", n, p, width=2).astype(np.float64)
    inv = _column(mat, "gazepoint_invalid", n, p).astype(bool)
    step = 1 if gaze_fs is None else max(int(round(emg_fs / gaze_fs)), 1)
    g_t, g_xy, g_inv = ts[::step].copy(), gp[::step], inv[::step]
    valid = ~g_inv & np.all(np.isfinite(g_xy), axis=1)
    units = "normalized"
    if valid.any() and np.nanmax(np.abs(g_xy[valid])) > 1.5:
        g_xy = g_xy / np.array(GAZE_PIXELS)
        units = "pixels"
    g_xy = g_xy.astype(np.float32)
    g_xy[~valid] = np.nan

    video = None
    for ext in VIDEO_EXTENSIONS:
        vp = p.with_suffix(ext)
        if vp.is_file():
            video = FileVideo(vp, float(ts[0]))
            break
    movements = movements_from_labels(lab, ts, emg_fs)
    meta = {"format": "mds1", "source": str(p), "subject": subject, "electrodes": electrodes_for(n_ch),
            "gaze_units": units, "gaze_decimation": step, "ts_gaps": int(np.sum(dts > 5.0 / emg_fs)),
            "video": None if video is None else {"kind": "file", "path": video.path.name}}
    emg32 = np.ascontiguousarray(emg, dtype=np.float32)  # the one copy (MATLAB arrays are column-major)
    return Recording(subject, emg32, ts, emg_fs, g_t, g_xy, valid, lab, video, None, movements, meta)


def export_mds1(rec: Recording, path: str | os.PathLike, columns: list[int] | None = None,
                ts_gaps: list[tuple[float, float]] = (), gaze_pixels: bool = False) -> Path:
    """Write ``rec`` as an MDS1-layout ``.mat`` file (every field of the real files; tests and interchange).

    ``columns``: 0-based EMG columns to keep (e.g. 11 or 8 of them, as for S024/S108). ``ts_gaps``:
    (at time s, gap length s) pauses inserted into ``ts``. Gaze is sample-and-hold resampled onto the EMG axis.
    """
    p = Path(path)
    n = len(rec.emg_t)
    emg = np.asarray(rec.emg, np.float32)
    if columns is not None:
        emg = emg[:, columns]
    ts = np.asarray(rec.emg_t, np.float64).copy()
    for at, gap in ts_gaps:
        ts[ts >= at] += gap
    k = np.clip(np.searchsorted(rec.gaze_t, rec.emg_t, side="right") - 1, 0, max(len(rec.gaze_t) - 1, 0))
    gp = np.asarray(rec.gaze_xy, np.float64)[k] if len(rec.gaze_t) else np.zeros((n, 2))
    inv = (~np.asarray(rec.gaze_valid)[k]) if len(rec.gaze_t) else np.ones(n, bool)
    gp = np.where(np.isfinite(gp), gp, 0.0)  # Tobii writes zeros where the gaze is invalid
    if gaze_pixels:
        gp = gp * np.array(GAZE_PIXELS)
    lab = rec.labels
    if lab is None:
        raise ValueError("export_mds1 needs labels")
    col = lambda a: np.asarray(a).reshape(-1, 1)  # noqa: E731
    zeros1 = np.zeros((n, 1))
    rg = lab.regrasp if lab.regrasp is not None else lab.grasp
    rr = lab.rerepetition if lab.rerepetition is not None else lab.repetition
    data = {
        "emg": emg, "ts": col(ts), "acc": np.zeros((n, 36), np.float32),
        "gazepoint": gp, "gazepoint_invalid": col(inv.astype(np.uint8)),
        "pupildiameterleft": zeros1 + 3.5, "pupildiameterleft_invalid": col(inv.astype(np.uint8)),
        "pupildiameterright": zeros1 + 3.5, "pupildiameterright_invalid": col(inv.astype(np.uint8)),
        "tobiiacc": np.zeros((n, 3)), "tobiiacc_invalid": zeros1.astype(np.uint8),
        "tobiigyr": np.zeros((n, 3)), "tobiigyr_invalid": zeros1.astype(np.uint8),
        "grasp": col(lab.grasp.astype(np.uint8)), "grasprepetition": col(lab.repetition.astype(np.uint8)),
        "object": col(lab.object.astype(np.uint8)), "objectpart": col(np.zeros(n, np.uint8)),
        "objectrepetition": col(lab.repetition.astype(np.uint8)), "position": col(lab.position.astype(np.uint8)),
        "dynamic": col(lab.dynamic.astype(np.uint8)),
        "regrasp": col(rg.astype(np.uint8)), "regrasprepetition": col(rr.astype(np.uint8)),
        "reobject": col(lab.object.astype(np.uint8)), "reobjectpart": col(np.zeros(n, np.uint8)),
        "reobjectrepetition": col(rr.astype(np.uint8)), "reposition": col(lab.position.astype(np.uint8)),
        "redynamic": col(lab.dynamic.astype(np.uint8)),
    }
    scipy.io.savemat(str(p), data, do_compression=False)
    return p
