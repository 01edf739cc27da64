"""XDF sessions (LabRecorder files) as recordings: an EMG stream, a gaze stream and, when present, label markers.

``load_xdf(path)`` reads the file with pyxdf (clock offsets applied, regular streams dejittered) and builds a
:class:`edge.recording.Recording`:

- EMG: the first numeric stream of type ``EMG`` (case-insensitive). Channel units from the stream's
  ``desc/channels/channel/unit`` (``V``/``volts``, ``mV``/``millivolts``, ``uV``/``µV``/``microvolts``) are
  converted to volts; without units the values are taken as volts (``meta["emg_units"]`` says which).
  ``emg_fs`` is the nominal rate, or the median rate for an irregular stream.
- Gaze: the first stream of type ``Gaze``, interpreted by :mod:`edge.gaze_layouts` (the bridge's own,
  Pupil Capture's or Neon's layout, from the channel labels); normalized, origin top-left.
- Labels (optional): the first string stream of type ``Markers`` not written by the bridge's grasp / posture
  outlets. Each marker sets the label from its time on: a grasp name of :mod:`edge.taxonomy` or its id
  (``rest`` / ``0`` ends a movement), or ``key=value`` pairs separated by ``;`` (``grasp``, ``object``,
  ``repetition``, ``position``, ``dynamic``). Without an explicit repetition, repetitions of each grasp are
  numbered 1, 2, ... in order. Markers that do not parse are skipped and counted (``meta["markers_skipped"]``).
- All times are on the recording's clock (LabRecorder's: the recording host's LSL clock), seconds.

No video (LSL carries none): replay with ``gazegrasp glasses --data FILE.xdf --frames off``.
Errors (no EMG or gaze stream, empty streams, broken file) raise :class:`edge.recording.RecordingError`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from edge import gaze_layouts
from edge.recording import Labels, Recording, RecordingError, movements_from_labels
from edge.taxonomy import GRASPS, OBJECTS

UNIT_SCALE = {"v": 1.0, "volt": 1.0, "volts": 1.0, "mv": 1e-3, "millivolt": 1e-3, "millivolts": 1e-3,
              "uv": 1e-6, "µv": 1e-6, "μv": 1e-6, "microvolt": 1e-6, "microvolts": 1e-6}
BRIDGE_OUTPUTS = ("grasp", "posture")


def _first(d: Any, key: str, default: Any = None) -> Any:
    """pyxdf's info values are lists of one element (XML children)."""
    if not isinstance(d, dict) or key not in d:
        return default
    v = d[key]
    return v[0] if isinstance(v, list) and v else (default if isinstance(v, list) else v)


def _channels(info: dict) -> list[dict]:
    desc = _first(info, "desc")
    chans = _first(desc, "channels") if isinstance(desc, dict) else None
    out = chans.get("channel", []) if isinstance(chans, dict) else []
    return out if isinstance(out, list) else []


def _labels(info: dict) -> list[str]:
    return [str(_first(c, "label", "") or "") for c in _channels(info)]


def _units(info: dict) -> list[str]:
    return [str(_first(c, "unit", "") or "") for c in _channels(info)]


def _type(stream: dict) -> str:
    return str(_first(stream["info"], "type", "") or "").lower()


def _desc_value(info: dict, key: str) -> str:
    desc = _first(info, "desc")
    return str(_first(desc, key, "") or "") if isinstance(desc, dict) else ""


def _numeric(stream: dict) -> bool:
    return str(_first(stream["info"], "channel_format", "")) != "string"


def _emg(stream: dict, path: Path) -> tuple[np.ndarray, np.ndarray, float, str]:
    data = np.asarray(stream["time_series"], np.float64)
    t = np.asarray(stream["time_stamps"], np.float64)
    if data.ndim != 2 or len(data) < 2 or len(t) != len(data):
        raise RecordingError(f"{path}: EMG stream has no samples (shape {data.shape})")
    if not np.isfinite(t).all() or np.any(np.diff(t) < 0):
        raise RecordingError(f"{path}: EMG time stamps are not finite and non-decreasing")
    units = [u.strip().lower() for u in _units(stream["info"])]
    if units and any(units):
        unknown = sorted({u for u in units if u not in UNIT_SCALE})
        if unknown or len(units) != data.shape[1]:
            raise RecordingError(f"{path}: EMG channel units {units} not understood (use V, mV or uV)")
        data = data * np.asarray([UNIT_SCALE[u] for u in units])
        unit_note = "from the stream (" + ",".join(sorted(set(units))) + ")"
    else:
        unit_note = "assumed volts (the stream declares no unit)"
    fs = float(_first(stream["info"], "nominal_srate", 0) or 0)
    if not fs > 0:
        fs = float(1.0 / np.median(np.diff(t)))
    return data.astype(np.float32), t, fs, unit_note


def _gaze(stream: dict, path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    info = stream["info"]
    data = np.asarray(stream["time_series"], np.float64)
    t = np.asarray(stream["time_stamps"], np.float64)
    if data.ndim != 2 or len(t) != len(data):
        raise RecordingError(f"{path}: gaze stream has shape {data.shape}")
    labels = _labels(info)
    layout = gaze_layouts.detect_layout(labels, _units(info))
    try:
        cols = gaze_layouts.columns(layout, labels, data.shape[1])
    except ValueError as exc:
        raise RecordingError(f"{path}: {exc}") from None
    keep = np.isfinite(t)
    xy, valid = gaze_layouts.to_gaze(layout, data[keep], cols)
    order = np.argsort(t[keep], kind="stable")
    return t[keep][order], xy[order], valid[order], layout


def _name_id(text: str, names: tuple[str, ...]) -> int:
    s = text.strip().lower().replace(" ", "_")
    if s.lstrip("-").isdigit():
        v = int(s)
        if 0 <= v < len(names):
            return v
        raise ValueError(text)
    return names.index(s)


def parse_marker(text: str) -> dict[str, int]:
    """``"tripod"`` / ``"4"`` / ``"grasp=tripod;object=bottle;repetition=2"`` -> label fields (ValueError if not)."""
    text = text.strip()
    if "=" not in text:
        return {"grasp": _name_id(text, GRASPS)}
    out: dict[str, int] = {}
    for part in text.replace(",", ";").split(";"):
        if not part.strip():
            continue
        key, sep, value = part.partition("=")
        key = key.strip().lower()
        if not sep:
            raise ValueError(part)
        if key == "grasp":
            out["grasp"] = _name_id(value, GRASPS)
        elif key == "object":
            out["object"] = _name_id(value, OBJECTS)
        elif key in ("repetition", "position", "dynamic"):
            out[key] = int(value)
        else:
            raise ValueError(part)
    if "grasp" not in out:
        raise ValueError(text)
    return out


def _labels_from_markers(stream: dict, emg_t: np.ndarray) -> tuple[Labels, int]:
    times = np.asarray(stream["time_stamps"], np.float64)
    events, skipped = [], 0
    for t, sample in zip(times, stream["time_series"], strict=True):
        try:
            events.append((float(t), parse_marker(str(sample[0]))))
        except (ValueError, IndexError):
            skipped += 1
    events.sort(key=lambda e: e[0])
    n = len(emg_t)
    fields = {k: np.zeros(n, np.int16) for k in ("grasp", "repetition", "object")}
    fields.update({k: np.zeros(n, np.int8) for k in ("position", "dynamic")})
    counts: dict[int, int] = {}
    for i, (t, ev) in enumerate(events):
        a = int(np.searchsorted(emg_t, t, side="left"))
        b = int(np.searchsorted(emg_t, events[i + 1][0], side="left")) if i + 1 < len(events) else n
        g = ev["grasp"]
        if g != 0:
            counts[g] = counts.get(g, 0) + 1
        rep = ev.get("repetition", counts.get(g, 0) if g != 0 else 0)
        for key, value in (("grasp", g), ("repetition", rep), ("object", ev.get("object", 0)),
                           ("position", ev.get("position", 0)), ("dynamic", ev.get("dynamic", 0))):
            fields[key][a:b] = value
    labels = Labels(fields["grasp"], fields["repetition"], fields["object"], fields["position"], fields["dynamic"])
    return labels, skipped


def load_xdf(path: str | os.PathLike, subject: str | None = None) -> Recording:
    """An XDF file with an EMG and a gaze stream (and optional label markers) as a Recording."""
    try:
        # imported here, not at the top: keeps start-up fast
        import pyxdf
    except ImportError:
        raise RecordingError("reading XDF needs pyxdf: pip install 'gazegrasp[xdf]'") from None
    p = Path(path)
    try:
        streams, header = pyxdf.load_xdf(str(p))
    except Exception as exc:  # pyxdf raises many kinds for truncated or foreign files
        raise RecordingError(f"{p}: not a readable XDF file ({type(exc).__name__}: {exc})") from None
    emg_s = next((s for s in streams if _type(s) == "emg" and _numeric(s)), None)
    gaze_s = next((s for s in streams if _type(s) == "gaze" and _numeric(s)), None)
    if emg_s is None or gaze_s is None:
        have = ", ".join(f"{_first(s['info'], 'name', '?')} ({_type(s)})" for s in streams) or "none"
        raise RecordingError(f"{p}: needs an EMG and a Gaze stream; has {have}")
    emg, emg_t, fs, unit_note = _emg(emg_s, p)
    g_t, g_xy, g_valid, layout = _gaze(gaze_s, p)
    marker_s = next((s for s in streams if _type(s) == "markers" and not _numeric(s)
                     and _desc_value(s["info"], "gazegrasp_stream") not in BRIDGE_OUTPUTS), None)
    labels, skipped, movements = None, 0, ()
    if marker_s is not None and len(marker_s["time_stamps"]):
        labels, skipped = _labels_from_markers(marker_s, emg_t)
        movements = movements_from_labels(labels, emg_t, fs)
    name = subject or p.stem
    meta = {"format": "xdf", "source": str(p), "subject": name, "emg_units": unit_note, "gaze_layout": layout,
            "streams": [str(_first(s["info"], "name", "")) for s in streams], "markers_skipped": skipped,
            "emg_stream": str(_first(emg_s["info"], "name", "")),
            "gaze_stream": str(_first(gaze_s["info"], "name", ""))}
    return Recording(name, np.ascontiguousarray(emg), emg_t, fs, g_t, g_xy, g_valid, labels, None, None,
                     movements, meta)
