"""Recording directory format v1: write and read (memory-mapped, crash tolerant).

A recording directory holds one subject session::

    meta.json     {"format": "gazegrasp-recording", "version": 1, "subject", "emg_fs", "emg_channels",
                   "video": null | {"kind": "synthetic" | "jpeg-log" | "file", ...}, ...}
    emg.f32       raw little-endian float32, row-major (T, C), volts                     (append-only)
    emg_t.f64     raw little-endian float64 (T,), seconds                                 (append-only)
    gaze.f64      raw little-endian float64 rows (t, x, y, valid): (G, 4); x, y normalized  (append-only)
    frames.idx    (kind "jpeg-log") float64 rows (t, byte offset, byte length)            (append-only)
    frames.bin    (kind "jpeg-log") the JPEG frames, concatenated                         (append-only)
    labels.npz    optional: int16 grasp, repetition, object, position, dynamic[, regrasp, rerepetition]
    movements.json  optional: list of :class:`edge.recording.Movement` fields (NaN stored as null)
    truth.npz     optional: ``fixations`` (K, 3) start s, end s, object id (synthetic ground truth)
    events.log    optional (``gazegrasp record``): other messages with their receive time
                  (:mod:`sim_sources.event_log`); protocol cues in it label a session without labels.npz
    clock_<dev>.f64  optional (``gazegrasp record``): clock bursts (local time, offset device - local, rtt)
    scene.json    optional: the synthetic scene description (video kind "synthetic" renders from it)

Several subjects: ``DIR/S001/``, ``DIR/S002/``, ...

Reading: ``emg.f32`` and ``emg_t.f64`` are memory-mapped (never copied) and truncated to whole rows, then to
the shorter of the two when they differ by at most a crash tail (``MAX_TAIL_S`` of samples: the recorder
appends both per chunk, so a crash leaves at most a few chunks in one and not the other); the repair is
loud (a ``RecordingWarning`` and ``meta["repairs"]``). Files that disagree by more are refused. The same
truncation applies to gaze rows and frame index rows
(a frame whose bytes are not all in ``frames.bin`` is dropped). Labels longer than the EMG are truncated
with it. Anything else wrong raises :class:`edge.recording.RecordingError` naming the file and field.
Gaze x, y of invalid samples are NaN in memory (whatever the file holds).

A session recorded live (``gazegrasp record`` while ``gazegrasp protocol`` ran) has no ``labels.npz``: its labels,
movements and excluded spans come from the cues in ``events.log`` (:func:`edge.cue_labels.labels_from_cues`),
mapped to the EMG axis: identity when the recorder wrote local times (``meta.clock == "local"``), else through the
armband's clock bursts (``clock_armband.f64``: EMG time = local + offset, offset interpolated between bursts).
``meta`` then carries ``excluded_spans`` ([start s, end s, reason] on the EMG axis, left out of training) and
``cue_labels`` (a summary: runs, movements, clock steps, spans per reason).
"""

from __future__ import annotations

import json
import math
import os
import warnings
import zipfile
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from edge import wire
from edge.cue_labels import labels_from_cues
from edge.json_values import json_safe
from edge.recording import GroundTruth, Labels, Movement, Recording, RecordingError, VideoSource
from sim_sources.event_log import read_event_log
from sim_sources.scene import SceneDescription, SyntheticScene
from sim_sources.video_file import FileVideo
from sim_sources.xdf import load_xdf

FORMAT = "gazegrasp-recording"
VERSION = 1
MAX_TAIL_S = 1.0  # the most EMG one of emg.f32 / emg_t.f64 may hold beyond the other (a crash tail), s


class RecordingWarning(UserWarning):
    """A recording was loaded after a repair (the message says which)."""


_LABEL_FIELDS = ("grasp", "repetition", "object", "position", "dynamic", "regrasp", "rerepetition")
_LABEL_DTYPES = {"position": np.int8, "dynamic": np.int8}


# ---------------------------------------------------------------------------------------------------------------
# Video sources backed by files


class JpegLogVideo:
    """Frames recorded as concatenated JPEGs (``frames.bin``) with an index (``frames.idx``: t, offset, length)."""

    def __init__(self, directory: str | os.PathLike, fps: float | None = None,
                 size: tuple[int, int] | None = None) -> None:
        d = Path(directory)
        idx_path, bin_path = d / "frames.idx", d / "frames.bin"
        for p in (idx_path, bin_path):
            if not p.is_file():
                raise RecordingError(f"{p}: missing (video kind 'jpeg-log')")
        idx = _read_rows(idx_path, np.dtype("<f8"), 3)
        self._bin = _memmap(bin_path, np.dtype("u1"), (bin_path.stat().st_size,))
        ok = (idx[:, 1] >= 0) & (idx[:, 2] > 0) & (idx[:, 1] + idx[:, 2] <= len(self._bin))
        # the crash-truncated tail: keep the prefix of complete frames
        n_ok = int(np.argmin(ok)) if not ok.all() else len(ok)
        idx = np.array(idx[:n_ok])
        if len(idx) > 1 and np.any(np.diff(idx[:, 0]) < 0):
            raise RecordingError(f"{idx_path}: field 't' (frame time) is not non-decreasing")
        self._idx = idx
        self.frame_times = idx[:, 0].copy()
        if fps is None:
            fps = float(1.0 / np.median(np.diff(self.frame_times))) if len(idx) > 1 else 0.0
        self.fps = float(fps)
        if size is None:
            size = self._decode(0).shape[1::-1] if len(idx) else (0, 0)
        self.size = (int(size[0]), int(size[1]))
        self.path = d

    def __len__(self) -> int:
        return len(self._idx)

    def jpeg(self, index: int) -> bytes:
        """Frame ``index`` as recorded (the JPEG bytes, not decoded)."""
        _, off, length = self._idx[index]
        return bytes(self._bin[int(off):int(off) + int(length)])

    def _decode(self, index: int) -> np.ndarray:
        _, off, length = self._idx[index]
        buf = np.asarray(self._bin[int(off):int(off) + int(length)])
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if img is None:
            raise RecordingError(f"{self.path / 'frames.bin'}: frame {index} is not a decodable JPEG")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def frame(self, index: int, size: tuple[int, int] | None = None) -> np.ndarray:
        if not 0 <= index < len(self._idx):
            raise IndexError(f"frame index {index} out of range [0, {len(self._idx)})")
        img = self._decode(index)
        if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
            img = cv2.resize(img, tuple(int(v) for v in size), interpolation=cv2.INTER_AREA)
        return img


# ---------------------------------------------------------------------------------------------------------------
# Low-level readers


def _memmap(path: Path, dtype: np.dtype, shape: tuple[int, ...]) -> np.ndarray:
    if math.prod(shape) == 0:
        return np.zeros(shape, dtype)
    return np.memmap(path, dtype=dtype, mode="r", shape=shape)


def _read_rows(path: Path, dtype: np.dtype, width: int) -> np.ndarray:
    """Memory-map a raw row-major file as (rows, width), dropping a partial tail row."""
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read ({exc.strerror})") from exc
    rows = size // (dtype.itemsize * width)
    return _memmap(path, dtype, (rows, width))


def _load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read ({exc.strerror})") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{path}: not valid JSON ({exc})") from exc


def _meta_field(meta: dict[str, Any], key: str, kind: type, path: Path) -> Any:
    if key not in meta:
        raise RecordingError(f"{path}: missing field {key!r}")
    value = meta[key]
    try:
        return kind(value)
    except (TypeError, ValueError) as exc:
        raise RecordingError(f"{path}: field {key!r} must be {kind.__name__}, got {value!r}") from exc


def _movements_from_json(data: Any, path: Path) -> tuple[Movement, ...]:
    names = {f.name for f in fields(Movement)}
    out = []
    if not isinstance(data, list):
        raise RecordingError(f"{path}: expected a list of movements")
    for i, item in enumerate(data):
        if not isinstance(item, dict):
            raise RecordingError(f"{path}: movement {i} is not an object")
        try:
            kw = {k: (float("nan") if v is None else v) for k, v in item.items() if k in names}
            out.append(Movement(**kw))
        except TypeError as exc:
            raise RecordingError(f"{path}: movement {i}: {exc}") from exc
    return tuple(out)


# ---------------------------------------------------------------------------------------------------------------
# Public API


def is_recording_dir(path: str | os.PathLike) -> bool:
    return (Path(path) / "meta.json").is_file()


def list_subjects(path: str | os.PathLike) -> list[str]:
    """Subjects available at ``path``: a recording dir (its subject), a dir of them, or an MDS1 .mat file."""
    p = Path(path)
    if p.is_file():
        # imported here, not at the top: keeps start-up fast
        from sim_sources.mds1 import subject_from_filename

        return [subject_from_filename(p)]
    if is_recording_dir(p):
        meta = _load_json(p / "meta.json")
        return [str(meta.get("subject", p.name)) if isinstance(meta, dict) else p.name]
    if p.is_dir():
        subs = sorted(c.name for c in p.iterdir() if c.is_dir() and is_recording_dir(c))
        mats = sorted(c.name[:-len("_ex1.mat")] for c in p.glob("*_ex1.mat"))
        return subs + [m for m in mats if m not in subs]
    raise RecordingError(f"{p}: no such file or directory")


def load_recording(path: str | os.PathLike, subject: str | None = None) -> Recording:
    """Load a recording directory, one subject of a directory of them, an MDS1 ``S<NNN>_ex1.mat`` file, or an
    XDF file (LabRecorder; :mod:`sim_sources.xdf`, ``subject`` names it, default the file's stem).

    For a directory of subjects, ``subject`` picks one (default: the first in sorted order).
    """
    p = Path(path)
    if p.is_file() and p.suffix.lower() == ".xdf":
        return load_xdf(p, subject)
    if p.is_file():
        # imported here, not at the top: keeps start-up fast
        from sim_sources.mds1 import load_mds1

        return load_mds1(p)
    if not p.exists():
        raise RecordingError(f"{p}: no such file or directory")
    if is_recording_dir(p):
        rec = _load_dir(p)
        if subject is not None and subject != rec.subject:
            raise RecordingError(f"{p}: holds subject {rec.subject!r}, not {subject!r}")
        return rec
    subjects = list_subjects(p)
    if not subjects:
        raise RecordingError(f"{p}: not a recording (no meta.json, no subject directories, no *_ex1.mat)")
    name = subjects[0] if subject is None else subject
    if name not in subjects:
        raise RecordingError(f"{p}: no subject {name!r} (have {', '.join(subjects)})")
    if (p / name).is_dir():
        return _load_dir(p / name)
    # imported here, not at the top: keeps start-up fast
    from sim_sources.mds1 import load_mds1

    return load_mds1(p / f"{name}_ex1.mat")


def _load_dir(d: Path) -> Recording:
    meta_path = d / "meta.json"
    meta = _load_json(meta_path)
    if not isinstance(meta, dict):
        raise RecordingError(f"{meta_path}: expected a JSON object")
    if meta.get("format") != FORMAT:
        raise RecordingError(f"{meta_path}: field 'format' must be {FORMAT!r}, got {meta.get('format')!r}")
    if meta.get("version") != VERSION:
        raise RecordingError(f"{meta_path}: field 'version' {meta.get('version')!r} is not supported (want 1)")
    subject = _meta_field(meta, "subject", str, meta_path)
    emg_fs = _meta_field(meta, "emg_fs", float, meta_path)
    n_ch = _meta_field(meta, "emg_channels", int, meta_path)
    if not (emg_fs > 0 and math.isfinite(emg_fs)):
        raise RecordingError(f"{meta_path}: field 'emg_fs' must be positive, got {emg_fs}")
    if n_ch < 1:
        raise RecordingError(f"{meta_path}: field 'emg_channels' must be >= 1, got {n_ch}")
    for name in ("emg.f32", "emg_t.f64"):
        if not (d / name).is_file():
            raise RecordingError(f"{d / name}: missing")
    emg = _read_rows(d / "emg.f32", np.dtype("<f4"), n_ch)
    emg_t = _read_rows(d / "emg_t.f64", np.dtype("<f8"), 1)[:, 0]
    n = min(len(emg), len(emg_t))
    repairs = []
    if len(emg) != len(emg_t):
        what = (f"emg.f32 holds {len(emg)} samples ({len(emg) / emg_fs:.1f} s), emg_t.f64 {len(emg_t)} "
                f"({len(emg_t) / emg_fs:.1f} s)")
        if abs(len(emg) - len(emg_t)) > MAX_TAIL_S * emg_fs:
            raise RecordingError(f"{d}: {what}: the files disagree by more than a crash tail; refusing to guess")
        repairs.append(f"{what}: truncated both to {n} (a crash tail)")
    emg, emg_t = emg[:n], emg_t[:n]
    if (d / "gaze.f64").is_file():
        gaze = _read_rows(d / "gaze.f64", np.dtype("<f8"), 4)
    else:
        gaze = np.zeros((0, 4))
    gaze_t = np.array(gaze[:, 0])
    gaze_valid = np.asarray(gaze[:, 3]) > 0.5
    gaze_xy = np.array(gaze[:, 1:3], np.float32)
    gaze_xy[~gaze_valid] = np.nan
    if repairs:
        meta = {**meta, "repairs": repairs}
        for text in repairs:
            warnings.warn(f"{d}: {text}", RecordingWarning, stacklevel=2)

    labels = _load_labels(d / "labels.npz", n) if (d / "labels.npz").is_file() else None
    movements = _movements_from_json(_load_json(d / "movements.json"), d / "movements.json") \
        if (d / "movements.json").is_file() else ()
    if labels is None and (d / "events.log").is_file():
        cue_labels = _labels_from_events(d, np.asarray(emg_t), meta)
        if cue_labels is not None:
            labels, movements = cue_labels.labels, cue_labels.movements
            meta = {**meta, "excluded_spans": [list(sp) for sp in cue_labels.spans],
                    "cue_labels": cue_labels.summary()}
    video = _load_video(d, meta.get("video"), meta_path)
    truth = None
    if (d / "truth.npz").is_file():
        try:
            with np.load(d / "truth.npz") as z:
                fix = np.asarray(z["fixations"], float)
        except (OSError, ValueError, KeyError) as exc:
            raise RecordingError(f"{d / 'truth.npz'}: field 'fixations' unreadable ({exc})") from exc
        if fix.ndim != 2 or fix.shape[1] != 3:
            raise RecordingError(f"{d / 'truth.npz'}: field 'fixations' must be (K, 3), got {fix.shape}")
        masks = getattr(video, "object_mask", None)
        truth = GroundTruth(movements, fix, masks)
    try:
        return Recording(subject, emg, emg_t, emg_fs, gaze_t, gaze_xy, gaze_valid, labels, video, truth,
                         movements, dict(meta))
    except RecordingError as exc:
        raise RecordingError(f"{d}: {exc}") from exc


def _labels_from_events(d: Path, emg_t: np.ndarray, meta: dict[str, Any]):
    """Cue-derived labels of a recorded session, or None when ``events.log`` holds no valid cue."""
    records = []
    for t_rx, key, payload in read_event_log(d / "events.log"):
        if not key.endswith("/protocol/cue"):
            continue
        try:
            records.append((t_rx, wire.decode_cue(payload)))
        except wire.WireError:
            continue  # the recorder keeps whatever arrived; a malformed cue is simply not a cue
    if not records:
        return None
    return labels_from_cues(records, emg_t, receive_time_to_emg(d, meta, "cues"))


def receive_time_to_emg(d: Path, meta: dict[str, Any], what: str = "events"):
    """The map of ``events.log`` receive times (recorder clock, s) onto the EMG time axis: None (identity) when
    the recorder wrote local times, else through the armband's clock bursts (EMG time = local + offset, the offset
    interpolated between bursts); RecordingError when those were not recorded."""
    if meta.get("clock", "device") == "local":
        return None
    rows = _read_rows(d / "clock_armband.f64", np.dtype("<f8"), 3) if (d / "clock_armband.f64").is_file() \
        else np.zeros((0, 3))
    if len(rows) == 0:
        raise RecordingError(f"{d}: {what} need the armband's clock bursts (clock_armband.f64) to be mapped to "
                             "its EMG times; none were recorded")
    loc, off = np.array(rows[:, 0]), np.array(rows[:, 1])

    def to_emg(x):
        x = np.asarray(x, np.float64)
        return x + np.interp(x, loc, off)
    return to_emg


def _load_labels(path: Path, n: int) -> Labels:
    try:
        z = np.load(path)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # a truncated .npz is a BadZipFile
        raise RecordingError(f"{path}: unreadable ({type(exc).__name__}: {exc})") from exc
    with z:
        arrays: dict[str, np.ndarray | None] = {}
        for name in _LABEL_FIELDS:
            if name not in z.files:
                if name in ("regrasp", "rerepetition"):
                    arrays[name] = None
                    continue
                raise RecordingError(f"{path}: missing field {name!r}")
            a = np.asarray(z[name])
            if a.ndim != 1 or not np.issubdtype(a.dtype, np.integer):
                raise RecordingError(f"{path}: field {name!r} must be a 1-D integer array, got {a.dtype} {a.shape}")
            if len(a) < n:
                raise RecordingError(f"{path}: field {name!r} has {len(a)} samples, EMG has {n}")
            arrays[name] = a[:n].astype(_LABEL_DTYPES.get(name, np.int16))
    return Labels(**arrays)  # type: ignore[arg-type]


def _load_video(d: Path, spec: Any, meta_path: Path) -> VideoSource | None:
    if spec is None:
        return None
    if not isinstance(spec, dict) or "kind" not in spec:
        raise RecordingError(f"{meta_path}: field 'video' must be null or an object with a 'kind'")
    kind = spec["kind"]
    if kind == "synthetic":
        path = d / spec.get("scene", "scene.json")
        data = _load_json(path)
        if not isinstance(data, dict):
            raise RecordingError(f"{path}: expected a JSON object")
        return SyntheticScene(SceneDescription.from_dict(data, str(path)))
    if kind == "jpeg-log":
        size = spec.get("size")
        return JpegLogVideo(d, spec.get("fps"), tuple(size) if size else None)
    if kind == "file":
        if "path" not in spec:
            raise RecordingError(f"{meta_path}: field 'video.path' missing for video kind 'file'")
        return FileVideo(d / spec["path"], float(spec.get("t0", 0.0)), spec.get("fps"))
    raise RecordingError(f"{meta_path}: field 'video.kind' {kind!r} unknown (synthetic, jpeg-log, file)")


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def save_recording(rec: Recording, directory: str | os.PathLike, jpeg_quality: int = 90) -> Path:
    """Write ``rec`` as a recording directory (format v1). Returns the directory.

    A synthetic scene is stored as its description (``scene.json``); any other video is written frame by
    frame as a JPEG log (slow for long recordings).
    """
    d = Path(directory)
    src = getattr(rec.emg, "filename", None)
    if src is not None and (d / "emg.f32").exists() and Path(src).resolve() == (d / "emg.f32").resolve():
        raise RecordingError(f"{d}: refusing to overwrite the recording this one is memory-mapped from")
    d.mkdir(parents=True, exist_ok=True)
    np.ascontiguousarray(rec.emg, dtype="<f4").tofile(d / "emg.f32")
    np.ascontiguousarray(rec.emg_t, dtype="<f8").tofile(d / "emg_t.f64")
    gaze = np.column_stack([rec.gaze_t, rec.gaze_xy.astype(np.float64), rec.gaze_valid.astype(np.float64)])
    np.ascontiguousarray(gaze, dtype="<f8").tofile(d / "gaze.f64")
    meta = {k: v for k, v in rec.meta.items() if k not in ("format", "version", "video")}
    meta.update({"format": FORMAT, "version": VERSION, "subject": rec.subject, "emg_fs": float(rec.emg_fs),
                 "emg_channels": rec.n_channels, "gaze_fs": rec.gaze_fs})
    video = rec.video
    if video is None:
        meta["video"] = None
    elif isinstance(video, SyntheticScene):
        (d / "scene.json").write_text(json.dumps(video.desc.to_dict(), default=_json_default))
        meta["video"] = {"kind": "synthetic", "scene": "scene.json", "fps": video.fps, "size": list(video.size)}
    else:
        _write_jpeg_log(video, d, jpeg_quality)
        meta["video"] = {"kind": "jpeg-log", "fps": float(video.fps), "size": list(video.size)}
    if rec.labels is not None:
        arrays = {name: np.asarray(getattr(rec.labels, name), np.int16) for name in _LABEL_FIELDS
                  if getattr(rec.labels, name) is not None}
        np.savez(d / "labels.npz", **arrays)
    movements = rec.movements or (rec.truth.movements if rec.truth is not None else ())
    if movements:
        data = [{k: json_safe(v) for k, v in asdict(m).items()} for m in movements]
        (d / "movements.json").write_text(json.dumps(data, default=_json_default))
    if rec.truth is not None:
        np.savez(d / "truth.npz", fixations=np.asarray(rec.truth.fixations, float))
    (d / "meta.json").write_text(json.dumps(meta, indent=1, default=_json_default))
    return d


def _write_jpeg_log(video: VideoSource, d: Path, quality: int) -> None:
    rows = []
    offset = 0
    with open(d / "frames.bin", "wb") as fb:
        for i, t in enumerate(video.frame_times):
            ok, buf = cv2.imencode(".jpg", cv2.cvtColor(video.frame(i), cv2.COLOR_RGB2BGR),
                                   [cv2.IMWRITE_JPEG_QUALITY, quality])
            if not ok:
                raise RecordingError(f"{d / 'frames.bin'}: cannot encode frame {i}")
            fb.write(buf.tobytes())
            rows.append((float(t), offset, len(buf)))
            offset += len(buf)
    np.asarray(rows, "<f8").reshape(-1, 3).tofile(d / "frames.idx")
