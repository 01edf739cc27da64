"""Real "one file per repetition x class" sEMG datasets (LibEMG's layout and most public sets): read in place.

A :class:`Layout` names the fields of the file names with a pattern, e.g.
``"S{subject}/S{subject}_{split}_C{class}_R{rep}.csv"``:

- ``{name}`` matches one path component's worth of text (no ``/``), as little as possible; ``{name:path}`` may
  span folders (``test/trial_0``); a field repeated in one pattern must take the same value in a path;
- the fields with a meaning are ``subject``, ``session``, ``day``, ``split``, ``posture``, ``rep`` and ``class``;
  any other name is kept in :attr:`SegmentInfo.fields`; ``*`` matches anything inside a component (ignored),
  ``**`` anything across folders;
- files ``.csv``/``.txt`` (delimiter and header line detected), ``.npy``, ``.npz`` and ``.mat`` (variable named by
  ``Layout.variable``), each holding a ``(T, C)`` array, samples in rows.

Two variants of the layout: one file per segment (``{class}`` and ``{rep}`` in the pattern), or files holding
several segments with a per-sample label (``Layout.label_variable``: a ``.mat``/``.npz`` variable or a CSV column
by header name or 0-based index): each maximal run of one label is a segment, its ``rep`` the run's ordinal among
that label's runs in the file (1-based), and :attr:`SegmentInfo.start`/``stop`` bound it.

Files are segments, never glued: every :class:`Segment` is one file (or one run of one file). A file that cannot
be read, has another channel count or rate, or holds non-finite values raises :class:`RecordingError` naming it.
``units``: ``"volts"`` (as stored, times ``scale``), ``"counts"`` (ADC integers times ``scale`` = volts; scale 1
keeps counts), ``"envelope"`` (a rectified, smoothed amplitude, not raw EMG: :attr:`SegmentDataset.kind` is
``"envelope"`` so that an evaluation can refuse features of raw EMG on it).

:func:`import_segments` writes a dataset into a directory of one ``.npy`` per segment plus ``segments.json`` (the
index: fields, fs, units, classes), atomically; :func:`open_segments` (or :func:`open_imported`) reads it back.
"""

from __future__ import annotations

import argparse
import dataclasses
import fnmatch
import itertools
import json
import multiprocessing
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from edge.recording import RecordingError
from peers.runtime.errors import UsageError

#: fields with a meaning; the first present of SESSION_FIELDS makes SegmentInfo.session (all present, joined by "-")
SESSION_FIELDS = ("session", "day", "split", "posture")
KNOWN_FIELDS = ("subject", *SESSION_FIELDS, "rep", "class")
UNITS = ("volts", "counts", "envelope")
SUFFIXES = (".csv", ".txt", ".npy", ".npz", ".mat")
INDEX_NAME = "segments.json"
INDEX_FORMAT = "gazegrasp-segments"
DEFAULT_SUBJECT = "1"  # a dataset of one person names nobody in its paths


@dataclass(frozen=True)
class Layout:
    """How a dataset's files are named and what they hold (see the module docstring)."""

    pattern: str
    fs: float  # Hz
    units: str = "volts"
    scale: float = 1.0
    classes: Mapping[str, str] | None = None  # class field value -> name
    rest_class: str | None = None
    variable: str | None = None  # .mat/.npz variable of the (T, C) array
    delimiter: str | None = None  # None: detected
    n_channels: int | None = None  # None: from the first file; every file must agree
    label_variable: str | None = None  # per-sample labels: .mat/.npz variable, or CSV column (header name or index)
    classes_file: str | None = None  # class names from metadata (glob under the root; CIIL metadata.json or a map)
    exclude: tuple[str, ...] = ()  # globs of relative paths left out (e.g. MVC files), counted
    fs_variable: str | None = None  # .mat/.npz variable holding each file's rate (checked against fs)

    def __post_init__(self) -> None:
        if self.units not in UNITS:
            raise UsageError(f"--units {self.units!r}: one of {', '.join(UNITS)}")
        if not (np.isfinite(self.fs) and self.fs > 0):
            raise UsageError(f"--fs {self.fs}: a rate > 0 Hz is needed")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise UsageError(f"--scale {self.scale}: a factor > 0 is needed")
        _compile(self.pattern, per_sample=self.label_variable is not None)  # checks the pattern's syntax

    @property
    def kind(self) -> str:
        return "envelope" if self.units == "envelope" else "raw"


@dataclass(frozen=True)
class SegmentInfo:
    path: Path  # absolute
    relpath: str  # relative to the dataset root
    subject: str
    session: str  # the session/day/split/posture value(s) ("" when absent)
    rep: str
    label: str  # the class field value as in the file name
    fields: Mapping[str, str] = field(default_factory=dict)
    start: int = 0  # first sample inside the file; stop exclusive (None: the end)
    stop: int | None = None

    @property
    def name(self) -> str:
        """The relative path, with the sample range when the file holds several segments."""
        return self.relpath if self.start == 0 and self.stop is None else f"{self.relpath}[{self.start}:{self.stop}]"


@dataclass(frozen=True)
class Segment:
    info: SegmentInfo
    emg: np.ndarray  # (T, C) float64, volts (or envelope units)
    fs: float

    @property
    def duration_s(self) -> float:
        return len(self.emg) / self.fs


# ---------------------------------------------------------------------------------------------------- patterns

_TOKEN = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)(?::(path))?\}|\*\*|\*")


@dataclass(frozen=True)
class _Compiled:
    regex: re.Pattern
    names: tuple[str, ...]  # distinct field names, in order of appearance
    name_tokens: tuple[tuple[str, str], ...]  # the last component's (literal, field) pieces, for diagnosis
    depth: int  # path components
    suffix: str


def _compile(pattern: str, per_sample: bool = False) -> _Compiled:
    if not pattern or pattern.startswith("/") or "\\" in pattern:
        raise UsageError(f"--layout {pattern!r}: a relative path pattern with '/' between folders is needed")
    suffix = Path(pattern).suffix.lower()
    if suffix not in SUFFIXES:
        raise UsageError(f"--layout {pattern!r}: the file name must end in one of {', '.join(SUFFIXES)}")
    parts, names, pos = [], [], 0
    for m in _TOKEN.finditer(pattern):
        literal = pattern[pos:m.start()]
        if "{" in literal or "}" in literal:
            raise UsageError(f"--layout {pattern!r}: bad field near {literal!r} (fields look like {{subject}})")
        parts.append(re.escape(literal))
        if m.group(0) == "**":
            parts.append(r".*?")
        elif m.group(0) == "*":
            parts.append(r"[^/]*?")
        else:
            name = m.group(1)
            if name in names:
                parts.append(f"(?P={name})")
            else:
                names.append(name)
                parts.append(f"(?P<{name}>.+?)" if m.group(2) else f"(?P<{name}>[^/]+?)")
        pos = m.end()
    tail = pattern[pos:]
    if "{" in tail or "}" in tail:
        raise UsageError(f"--layout {pattern!r}: bad field near {tail!r} (fields look like {{subject}})")
    parts.append(re.escape(tail))
    if per_sample:
        clash = [n for n in ("class", "rep") if n in names]
        if clash:
            raise UsageError(f"--layout {pattern!r}: {{{clash[0]}}} comes from the per-sample labels "
                             f"(--label-variable); leave it out of the pattern")
    else:
        missing = [n for n in ("class", "rep") if n not in names]
        if missing:
            raise UsageError(f"--layout {pattern!r}: no {{{missing[0]}}} field (or give --label-variable for files "
                             f"with per-sample labels)")
    last = pattern.rsplit("/", 1)[-1]
    name_tokens, pos = [], 0
    for m in _TOKEN.finditer(last):
        name_tokens.append((last[pos:m.start()], m.group(1) or m.group(0)))
        pos = m.end()
    name_tokens.append((last[pos:], ""))
    return _Compiled(re.compile("".join(parts)), tuple(names), tuple(name_tokens), pattern.count("/") + 1, suffix)


def _missing_field(comp: _Compiled, filename: str) -> str:
    """The first field of the pattern's file name that ``filename`` does not have (for the error message)."""
    regex = ""
    for literal, name in comp.name_tokens:
        regex += re.escape(literal)
        if not re.match(regex, filename):
            return f"{{{name}}}" if name and name not in ("*", "**") else f"{literal!r}"
        if name:
            regex += r"[^/]+?" if name not in ("*", "**") else r".*?"
            if not re.match(regex, filename):
                return f"{{{name}}}"
    return "the end of the pattern"


def _fmt_value(v: Any) -> str:
    """A label value as text: 1.0 -> "1" (labels stored as floats in .mat files)."""
    f = float(v)
    return str(int(f)) if f.is_integer() else repr(f)


# ---------------------------------------------------------------------------------------------------- file reading

def _sniff_csv(path: Path, delimiter: str | None) -> tuple[str | None, int, list[str] | None, int]:
    """(delimiter, lines to skip, header names or None, width of a trailing-delimiter line or 0) from the first
    lines of a text file."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(65536)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        text = head.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise RecordingError(f"{path}: not a text file (bytes that are not UTF-8 in its first 64 kB)") from None
    lines = [ln for ln in text.splitlines()[:-1 if len(head) == 65536 else None] if ln.strip()][:3]
    if not lines:
        raise RecordingError(f"{path}: empty file (no samples)")
    if delimiter is None:  # the first of these in the first line; else whitespace (a bad row is loadtxt's to name)
        delimiter = next((c for c in (",", ";", "\t") if c in lines[0]), None)
    first = [t.strip() for t in (lines[0].split(delimiter) if delimiter else lines[0].split())]
    try:
        [float(t) for t in (first[:-1] if delimiter and len(first) > 1 and first[-1] == "" else first)]
        skip, header = 0, None
    except ValueError:
        skip, header = 1, [t.strip('"') for t in first]
    data_line = lines[skip].rstrip() if len(lines) > skip else ""
    # some exporters end every line with the delimiter: an empty last column, dropped once checked empty
    trailing = len(data_line.split(delimiter)) if delimiter and data_line.endswith(delimiter) else 0
    return delimiter, skip, header, trailing


def _blank_is_nan(text: str) -> float:
    return float(text) if text.strip() else float("nan")


def _read_csv(path: Path, delimiter: str | None) -> tuple[np.ndarray, list[str] | None]:
    delim, skip, header, trailing = _sniff_csv(path, delimiter)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": reported below as no samples
            data = np.loadtxt(path, delimiter=delim, skiprows=skip, dtype=np.float64, ndmin=2, encoding="utf-8-sig",
                              converters={trailing - 1: _blank_is_nan} if trailing else None)
    except (ValueError, UnicodeDecodeError) as exc:  # numpy names the row and column: say it as a file line
        raise RecordingError(f"{path}: corrupted line ({_loadtxt_message(exc, skip)})") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if trailing and data.size:
        extra = np.flatnonzero(np.isfinite(data[:, -1]))
        if extra.size:
            raise RecordingError(f"{path}: corrupted line (line {int(extra[0]) + 1 + skip}: a value after the "
                                 f"delimiter that ends the other lines)")
        data = data[:, :-1]
        header = header[:-1] if header is not None and len(header) > data.shape[1] else header
    if data.size == 0:
        raise RecordingError(f"{path}: no samples" + (" (a header line only)" if header is not None else ""))
    if header is not None and len(header) != data.shape[1]:
        raise RecordingError(f"{path}: header names {len(header)} columns, the rows hold {data.shape[1]}")
    return data, header


def _loadtxt_message(exc: Exception, skip: int) -> str:
    """numpy.loadtxt's message with its row turned into the file's line number (1-based)."""
    msg = (str(exc).splitlines() or [type(exc).__name__])[0]
    m = re.search(r"could not convert string (.*) to float64 at row (\d+), column (\d+)", msg)
    if m:  # loadtxt counts these rows from 0
        return f"line {int(m.group(2)) + 1 + skip}, column {m.group(3)}: {m.group(1)} is not a number"
    m = re.search(r"number of columns changed from (\d+) to (\d+) at row (\d+)", msg)
    if m:  # ... and these from 1
        return f"line {int(m.group(3)) + skip}: {m.group(2)} columns, the lines before have {m.group(1)}"
    return msg


def _mat_variables(path: Path, names: Sequence[str]) -> dict[str, np.ndarray]:
    # imported here, not at the top: keeps start-up fast
    import scipy.io

    try:
        data = scipy.io.loadmat(path, variable_names=list(names))
    except NotImplementedError:
        raise RecordingError(f"{path}: a MATLAB v7.3 (HDF5) file: save it with -v7 or convert it to .npy") from None
    except Exception as exc:  # scipy raises ValueError/TypeError/OSError on damaged files
        raise RecordingError(f"{path}: not a readable .mat file ({exc})") from None
    return data


def _check_mat_names(path: Path, names: Sequence[str], layout: Layout) -> None:
    """RecordingError naming the first of ``names`` the .mat file lacks (its headers only are read)."""
    # imported here, not at the top: keeps start-up fast
    import scipy.io

    try:
        present = {v[0] for v in scipy.io.whosmat(path)}
    except NotImplementedError:
        raise RecordingError(f"{path}: a MATLAB v7.3 (HDF5) file: save it with -v7 or convert it to .npy") from None
    except Exception as exc:
        raise RecordingError(f"{path}: not a readable .mat file ({exc})") from None
    for n in names:
        if n not in present:
            flag = "--label-variable" if n == layout.label_variable else "--variable"
            raise RecordingError(f"{path}: no variable {n!r} ({flag}; it has {', '.join(sorted(present))})")


def _npz_variables(path: Path, names: Sequence[str]) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {n: np.asarray(z[n]) for n in names if n in z.files}
    except Exception as exc:
        raise RecordingError(f"{path}: not a readable .npz file ({exc})") from None


def _variables(path: Path, names: Sequence[str], layout: Layout) -> dict[str, np.ndarray]:
    suffix = path.suffix.lower()
    got = _mat_variables(path, names) if suffix == ".mat" else _npz_variables(path, names)
    for n in names:
        if n not in got:
            flag = "--label-variable" if n == layout.label_variable else (
                "--fs-variable" if n == layout.fs_variable else "--variable")
            raise RecordingError(f"{path}: no variable {n!r} ({flag})")
    return got


def _read_file(path: Path, layout: Layout, want_labels: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """(raw (T, C) array as stored, per-sample labels (T,) or None); RecordingError naming the file."""
    suffix = path.suffix.lower()
    labels = None
    if not path.is_file():
        raise RecordingError(f"{path}: missing (not a file)")
    if suffix in (".csv", ".txt"):
        data, header = _read_csv(path, layout.delimiter)
        if layout.label_variable is not None:
            col = _label_column(path, layout.label_variable, header, data.shape[1])
            labels = data[:, col] if want_labels else None
            data = np.delete(data, col, axis=1)
        return data, labels
    if suffix == ".npy":
        try:
            data = np.load(path, mmap_mode="r", allow_pickle=False)
        except Exception as exc:
            raise RecordingError(f"{path}: not a readable .npy file ({exc})") from None
        return data, None
    if layout.variable is None:
        raise UsageError(f"{path.suffix} files need --variable NAME (the variable holding the (T, C) array)")
    names = [layout.variable] + [n for n in (layout.label_variable, layout.fs_variable) if n]
    got = _variables(path, names, layout)
    if layout.fs_variable is not None:
        rate = np.asarray(got[layout.fs_variable], dtype=np.float64).ravel()
        if rate.size != 1 or abs(float(rate[0]) - layout.fs) > 1e-6 * layout.fs:
            raise RecordingError(f"{path}: rate {rate.ravel()[:1].tolist()} Hz ({layout.fs_variable}) but the "
                                 f"dataset's is {layout.fs:g} Hz (mixed rates)")
    if layout.label_variable is not None and want_labels:
        labels = np.asarray(got[layout.label_variable]).ravel()
    return got[layout.variable], labels


def _read_labels(path: Path, layout: Layout) -> np.ndarray:
    """The per-sample labels of a file of several segments (only that variable of a .mat/.npz is loaded)."""
    assert layout.label_variable is not None
    if path.suffix.lower() in (".mat", ".npz"):
        if not path.is_file():
            raise RecordingError(f"{path}: missing (not a file)")
        if path.suffix.lower() == ".mat" and layout.variable is not None:  # the data variable too, before any work
            _check_mat_names(path, [layout.variable, layout.label_variable], layout)
        return np.asarray(_variables(path, [layout.label_variable], layout)[layout.label_variable]).ravel()
    if path.suffix.lower() == ".npy":
        raise UsageError(".npy files hold one array: per-sample labels (--label-variable) need .csv, .mat or .npz")
    labels = _read_file(path, layout)[1]
    assert labels is not None
    return labels


def _label_column(path: Path, name: str, header: list[str] | None, width: int) -> int:
    if header is not None and name in header:
        return header.index(name)
    if name.lstrip("-").isdigit() and -width <= int(name) < width:
        return int(name) % width
    raise RecordingError(f"{path}: no label column {name!r} (--label-variable; columns: "
                         f"{', '.join(header) if header else f'{width} unnamed'})")


def _as_emg(raw: np.ndarray, path: Path, layout: Layout, n_channels: int | None) -> np.ndarray:
    """The stored array checked and converted to (T, C) float64 in the layout's units."""
    arr = np.asarray(raw)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise RecordingError(f"{path}: a {arr.ndim}-D array {arr.shape}; a (samples, channels) array is needed")
    if not (np.issubdtype(arr.dtype, np.number) and not np.issubdtype(arr.dtype, np.complexfloating)):
        raise RecordingError(f"{path}: {arr.dtype} values; numbers are needed")
    if n_channels is not None and arr.shape[1] != n_channels:
        hint = " (transposed? samples must be rows)" if arr.shape[0] == n_channels else ""
        raise RecordingError(f"{path}: {arr.shape[1]} channels, the dataset has {n_channels} (mixed channel counts)"
                             f"{hint}")
    if len(arr) == 0:
        raise RecordingError(f"{path}: no samples")
    out = np.array(arr, dtype=np.float64)  # a copy: never a view of a memory map
    bad = ~np.isfinite(out)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise RecordingError(f"{path}: {int(bad.sum())} non-finite values (first at sample {int(row)}, "
                             f"channel {int(col)})")
    if layout.scale != 1.0:
        out *= layout.scale
    return out


def _label_runs(labels: np.ndarray, path: Path) -> list[tuple[str, int, int]]:
    """(label, start, stop) of each maximal run of one per-sample label value."""
    lab = np.asarray(labels).ravel()
    if lab.size == 0:
        raise RecordingError(f"{path}: no samples")
    if not np.issubdtype(lab.dtype, np.number):
        values = np.unique(lab, return_inverse=True)
        names, codes = [str(v) for v in values[0]], values[1]
    else:
        if not np.all(np.isfinite(lab)):
            raise RecordingError(f"{path}: non-finite per-sample labels")
        u, codes = np.unique(lab, return_inverse=True)
        names = [_fmt_value(v) for v in u]
    cut = np.flatnonzero(np.diff(codes) != 0) + 1
    starts, stops = np.r_[0, cut], np.r_[cut, len(codes)]
    return [(names[codes[a]], int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


# ---------------------------------------------------------------------------------------------------- classes

def parse_classes(text: str) -> dict[str, str]:
    """``"0=rest,7=power_grip"`` -> {"0": "rest", "7": "power_grip"}; UsageError on a malformed item."""
    out: dict[str, str] = {}
    for item in text.split(","):
        key, sep, name = item.partition("=")
        if not sep or not key.strip() or not name.strip():
            raise UsageError(f"--classes {text!r}: items look like VALUE=NAME, e.g. 0=rest,7=power_grip")
        if key.strip() in out:
            raise UsageError(f"--classes {text!r}: class {key.strip()!r} named twice")
        out[key.strip()] = name.strip()
    return out


def read_class_file(path: Path) -> dict[str, str]:
    """Class names from a metadata file: LibEMG/CIIL ``metadata.json`` (entries with ``class_idx`` and
    ``class_name``), a JSON object ``{"0": "rest", ...}``, a JSON list of names (index = class value), or a text
    file of ``VALUE=NAME`` lines."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{path}: cannot read the class names ({exc})") from None
    if path.suffix.lower() != ".json":
        return parse_classes(",".join(ln.strip() for ln in text.splitlines() if ln.strip()))
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RecordingError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    out: dict[str, str] = {}
    if isinstance(data, list) and all(isinstance(n, str) for n in data):
        return {str(i): n for i, n in enumerate(data)}
    if isinstance(data, dict):
        entries = [v for v in data.values() if isinstance(v, dict) and "class_idx" in v and "class_name" in v]
        if entries:
            for v in entries:
                key, name = _fmt_value(v["class_idx"]), str(v["class_name"])
                if out.setdefault(key, name) != name:
                    raise RecordingError(f"{path}: class {key} is named both {out[key]!r} and {name!r}")
            return out
        if data and all(isinstance(v, str) for v in data.values()):
            return {str(k): v for k, v in data.items()}
    raise RecordingError(f"{path}: no class names found (class_idx/class_name entries, a map or a list)")


def _classes_from_files(root: Path, spec: str) -> dict[str, str]:
    p = Path(spec)
    files = [p] if p.is_absolute() else sorted(root.glob(spec))
    files = [f for f in files if f.is_file()]
    if not files:
        raise UsageError(f"--classes {spec}: no such metadata file under {root}")
    out: dict[str, str] = {}
    for f in files:
        for key, name in read_class_file(f).items():
            if out.setdefault(key, name) != name:
                raise RecordingError(f"{f}: class {key} is named {name!r}, another metadata file says {out[key]!r}")
    return out


def label_sort_key(label: str) -> tuple:
    try:
        return (0, float(label), label)
    except ValueError:
        return (1, 0.0, label)


# ---------------------------------------------------------------------------------------------------- the dataset

class SegmentDataset:
    """The segments of one dataset (names scanned; each file read only by :meth:`read`)."""

    def __init__(self, root: Path, layout: Layout, infos: Sequence[SegmentInfo], class_names: Mapping[str, str],
                 n_channels: int, excluded: Sequence[str] = (), source_pattern: str | None = None,
                 origin: str = "real") -> None:
        self.root, self.layout, self.infos = root, layout, tuple(infos)
        #: "real" (recordings of people) or "synthetic" (written by gazegrasp synth --segments): labels reports
        self.origin = origin
        #: the pattern the files were found with (for an imported folder: the source dataset's)
        self.source_pattern = layout.pattern if source_pattern is None else source_pattern
        self.imported = source_pattern is not None
        self.fs, self.n_channels, self.kind = float(layout.fs), int(n_channels), layout.kind
        self.excluded = tuple(excluded)  # relative paths left out by Layout.exclude
        self._class_names = dict(class_names)

    def __len__(self) -> int:
        return len(self.infos)

    def __repr__(self) -> str:
        return (f"SegmentDataset({str(self.root)!r}, {len(self.infos)} segments, {len(self.subjects())} subjects, "
                f"{self.n_channels} ch at {self.fs:g} Hz, {self.kind})")

    def subjects(self) -> list[str]:
        return sorted({i.subject for i in self.infos}, key=label_sort_key)

    def sessions(self, subject: str | None = None, field: str = "session") -> list[str]:
        """The values of a field (``"session"``: :attr:`SegmentInfo.session`) among one subject's segments."""
        infos = self.infos if subject is None else [i for i in self.infos if i.subject == str(subject)]
        return sorted({_field(i, field) for i in infos}, key=label_sort_key)

    def classes(self) -> dict[str, str]:
        """label -> name, labels in numeric order when numbers (the label itself when no name was given)."""
        labels = sorted({i.label for i in self.infos}, key=label_sort_key)
        return {lab: self._class_names.get(lab, lab) for lab in labels}

    @property
    def rest_class(self) -> str | None:
        return self.layout.rest_class

    def select(self, subject: str | Sequence[str] | None = None, **field_values: Any) -> list[SegmentInfo]:
        """The segments whose fields take the given value(s), e.g. ``select("1", split=["Ramp"])``; ``label=``
        or ``**{"class": ...}`` select classes, ``session=`` the session value. UsageError on an unknown field."""
        wanted: dict[str, set[str]] = {}
        if subject is not None:
            wanted["subject"] = _as_set(subject)
        for key, value in field_values.items():
            if value is None:
                continue
            key = "class" if key == "label" else key
            if key not in ("subject", "session", "rep", "class") and key not in self._field_names():
                raise UsageError(f"no field {key!r} in the layout {self.layout.pattern!r}")
            wanted[key] = _as_set(value)
        return [i for i in self.infos if all(_field(i, k) in v for k, v in wanted.items())]

    def _field_names(self) -> set[str]:
        return {k for i in self.infos[:1] for k in i.fields}

    def read(self, info: SegmentInfo) -> Segment:
        """One segment: (T, C) float64 in the layout's units; RecordingError naming the file on any problem."""
        return _read_group(self.layout, self.n_channels, [info])[0]

    def iter_segments(self, infos: Iterable[SegmentInfo] | None = None, workers: int = 1) -> Iterator[Segment]:
        """Segments in order, streamed: one file in memory at a time (a file of several segments is read once for
        the run of them that follows each other). ``workers > 1``: files parsed in that many processes, in chunks of
        up to CHUNK_FILES files or CHUNK_BYTES bytes, at most ``2 x workers`` chunks ahead of the consumer (memory
        bounded); the same segments in the same order."""
        groups = _file_groups(self.infos if infos is None else infos)
        if workers <= 1:
            for group in groups:
                yield from _read_group(self.layout, self.n_channels, group)
            return
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            chunks = _chunks(groups)
            pending = [pool.submit(_read_groups, self.layout, self.n_channels, c)
                       for c in itertools.islice(chunks, 2 * workers)]
            while pending:
                segs = pending.pop(0).result()  # a worker's RecordingError is raised here, named
                nxt = next(chunks, None)
                if nxt is not None:
                    pending.append(pool.submit(_read_groups, self.layout, self.n_channels, nxt))
                yield from segs

    def missing_classes(self, train: Iterable[SegmentInfo], test: Iterable[SegmentInfo]) -> dict[str, SegmentInfo]:
        """The classes of ``test`` that ``train`` never shows: label -> the first test segment of it."""
        seen = {i.label for i in train}
        out: dict[str, SegmentInfo] = {}
        for i in test:
            if i.label not in seen:
                out.setdefault(i.label, i)
        return out

    def require_classes(self, train: Iterable[SegmentInfo], test: Iterable[SegmentInfo]) -> None:
        """RecordingError naming a test class (and a file of it) absent from the training segments."""
        missing = self.missing_classes(list(train), test)
        if missing:
            label, info = next(iter(missing.items()))
            names = self.classes()
            raise RecordingError(f"{info.relpath}: class {label} ({names.get(label, label)}) is in the test split "
                                 f"but not in training" + (f" (and {len(missing) - 1} more)" if len(missing) > 1
                                                           else ""))


def _file_groups(infos: Iterable[SegmentInfo]) -> Iterator[list[SegmentInfo]]:
    """Consecutive segments of one file together (each file is then read once)."""
    group: list[SegmentInfo] = []
    for info in infos:
        if group and info.path != group[0].path:
            yield group
            group = []
        group.append(info)
    if group:
        yield group


#: files handed to a worker process at once: enough work per round trip to hide its latency on a loaded host
CHUNK_FILES, CHUNK_BYTES = 32, 8_000_000


def _chunks(groups: Iterable[list[SegmentInfo]]) -> Iterator[list[list[SegmentInfo]]]:
    chunk: list[list[SegmentInfo]] = []
    size = 0
    for g in groups:
        chunk.append(g)
        try:
            size += g[0].path.stat().st_size
        except OSError:  # missing: the worker names it
            pass
        if len(chunk) >= CHUNK_FILES or size >= CHUNK_BYTES:
            yield chunk
            chunk, size = [], 0
    if chunk:
        yield chunk


def _read_groups(layout: Layout, n_channels: int | None, groups: Sequence[Sequence[SegmentInfo]]) -> list[Segment]:
    return [seg for g in groups for seg in _read_group(layout, n_channels, g)]


def _read_group(layout: Layout, n_channels: int | None, infos: Sequence[SegmentInfo]) -> list[Segment]:
    """The segments of one file (module level: the worker processes of ``iter_segments`` run it)."""
    path = infos[0].path
    raw = _read_file(path, layout, want_labels=False)[0]
    out = []
    for info in infos:
        if info.stop is not None and info.stop > len(raw):
            raise RecordingError(f"{path}: {len(raw)} samples, the segment ends at {info.stop}")
        out.append(Segment(info, _as_emg(raw[info.start:info.stop], path, layout, n_channels), float(layout.fs)))
    return out


def _field(info: SegmentInfo, name: str) -> str:
    if name == "subject":
        return info.subject
    if name == "session":
        return info.session
    if name == "rep":
        return info.rep
    if name in ("class", "label"):
        return info.label
    return info.fields.get(name, "")


def _as_set(value: Any) -> set[str]:
    if isinstance(value, (str, int, float)):
        return {str(value)}
    return {str(v) for v in value}


def _info(path: Path, relpath: str, fields: dict[str, str], label: str, rep: str, start: int = 0,
          stop: int | None = None) -> SegmentInfo:
    session = "-".join(fields[f] for f in SESSION_FIELDS if f in fields)
    return SegmentInfo(path=path, relpath=relpath, subject=fields.get("subject", DEFAULT_SUBJECT), session=session,
                       rep=rep, label=label, fields=dict(fields), start=start, stop=stop)


def _peek_channels(path: Path, layout: Layout) -> int:
    raw, _ = _read_file(path, layout, want_labels=False)
    arr = np.asarray(raw)
    return 1 if arr.ndim == 1 else int(arr.shape[1]) if arr.ndim == 2 else 0


def open_segments(root: str | os.PathLike, layout: Layout | None = None) -> SegmentDataset:
    """Scan ``root`` for the files of ``layout`` (names only, except the per-sample labels of the label variant).

    ``layout=None``: ``root`` is a directory written by :func:`import_segments`. UsageError when the pattern
    matches nothing or an argument names something absent (the rest class, a class without a name); RecordingError
    naming the file for a file name that lacks a field, two files claiming the same segment, unreadable labels.
    """
    root = Path(root)
    if layout is None:
        return open_imported(root)
    if not root.is_dir():
        raise UsageError(f"--data {root}: not a directory")
    comp = _compile(layout.pattern, per_sample=layout.label_variable is not None)
    matched: list[tuple[str, dict[str, str]]] = []
    excluded: list[str] = []
    near: list[str] = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        rel_dir = os.path.relpath(dirpath, root).replace(os.sep, "/")
        rel_dir = "" if rel_dir == "." else rel_dir + "/"
        for fn in sorted(filenames):
            rel = rel_dir + fn
            if not fn.lower().endswith(comp.suffix):
                continue
            m = comp.regex.fullmatch(rel)
            if m is None:
                if rel.count("/") + 1 == comp.depth and _dir_matches(layout.pattern, rel) and \
                        not any(fnmatch.fnmatchcase(rel, g) for g in layout.exclude):
                    near.append(rel)
                continue
            if any(fnmatch.fnmatchcase(rel, g) for g in layout.exclude):
                excluded.append(rel)
                continue
            matched.append((rel, {k: v for k, v in m.groupdict().items()}))
    if not matched:
        raise UsageError(f"--layout {layout.pattern!r} matches no file under {root}"
                         + (f" ({len(excluded)} excluded by {list(layout.exclude)})" if excluded else ""))
    if near:  # beside the dataset's files, in their folders, a name the pattern does not fit: not silently skipped
        name_pattern = layout.pattern.rsplit("/", 1)[-1]
        lacks = _missing_field(comp, near[0].rsplit("/", 1)[-1])
        raise RecordingError(f"{root / near[0]}: the file name lacks {lacks} of {name_pattern!r}"
                             + (f" ({len(near) - 1} more such files)" if len(near) > 1 else "")
                             + "; --exclude GLOB leaves such files out")
    infos: list[SegmentInfo] = []
    if layout.label_variable is None:
        for rel, fields in matched:
            infos.append(_info((root / rel).resolve(), rel, fields, fields["class"], fields["rep"]))
    else:
        for rel, fields in matched:
            path = (root / rel).resolve()
            labels = _read_labels(path, layout)
            counts: dict[str, int] = {}
            for label, a, b in _label_runs(labels, path):
                counts[label] = counts.get(label, 0) + 1
                infos.append(_info(path, rel, {**fields, "class": label, "rep": str(counts[label])}, label,
                                   str(counts[label]), a, b))
    _check_unique(infos, root)
    class_names = dict(layout.classes or {})
    if layout.classes_file is not None:
        for key, name in _classes_from_files(root, layout.classes_file).items():
            class_names.setdefault(key, name)
    labels = {i.label for i in infos}
    if layout.classes or layout.classes_file:
        unnamed = sorted(labels - set(class_names), key=label_sort_key)
        if unnamed:
            first = next(i for i in infos if i.label == unnamed[0])
            raise RecordingError(f"{first.path}: class {unnamed[0]!r} has no name (named: "
                                 f"{', '.join(sorted(class_names, key=label_sort_key))}; --classes VALUE=NAME,...)")
    if layout.rest_class is not None and layout.rest_class not in labels:
        raise UsageError(f"--rest-class {layout.rest_class!r}: no segment of that class (classes: "
                         f"{', '.join(sorted(labels, key=label_sort_key))})")
    n_channels = layout.n_channels or _peek_channels(infos[0].path, layout)
    return SegmentDataset(root.resolve(), layout, infos, class_names, n_channels, excluded)


def _dir_matches(pattern: str, rel: str) -> bool:
    """Whether ``rel``'s folders match the pattern's folders (then its file name belongs to the dataset)."""
    if "/" not in pattern:
        return True
    pdir = pattern.rsplit("/", 1)[0]
    comp_dir = _TOKEN.sub(lambda m: "\0", pdir)
    regex = "".join(r"[^/]+?" if c == "\0" else re.escape(c) for c in comp_dir) if "\0" in comp_dir else \
        re.escape(pdir)
    return re.fullmatch(regex, rel.rsplit("/", 1)[0]) is not None


def _check_unique(infos: Sequence[SegmentInfo], root: Path) -> None:
    seen: dict[tuple, SegmentInfo] = {}
    for i in infos:
        key = (i.subject, i.session, tuple(sorted((k, v) for k, v in i.fields.items())), i.start)
        other = seen.setdefault(key, i)
        if other is not i:
            raise RecordingError(f"{i.path}: claims the same segment as {other.relpath} (subject {i.subject}, "
                                 f"session {i.session or '-'}, rep {i.rep}, class {i.label}); make the pattern "
                                 f"tell them apart (a field instead of '*') or --exclude one")


# ---------------------------------------------------------------------------------------------------- presets

#: LibEMG ContractionIntensity (Info.txt): C1..C7
_CI_CLASSES = {"1": "no_motion", "2": "wrist_flexion", "3": "wrist_extension", "4": "wrist_pronation",
               "5": "wrist_supination", "6": "chuck_grip", "7": "hand_open"}
#: UniBo-INAIL: label 1 fills the pauses between gestures (rest), then the README's order
_UNIBO_CLASSES = {"1": "rest", "2": "power_grip", "3": "two_finger_pinch", "4": "three_finger_pinch",
                  "5": "pointing_index", "6": "open_hand"}
#: Long-term 30-day set: its README names M1 (rest) and M2 (wrist flexion) only
_LT_CLASSES = {"1": "rest", "2": "wrist_flexion", **{str(m): f"M{m}" for m in range(3, 23)}}

#: root = the repository's top folder (a clone). ContractionIntensity's MVC files (2 reps) are segments of split
#: "MVC" (LibEMG tests on 20P..80P and MVC after training on Ramp); ``--exclude '*_MVC_*'`` leaves them out.
PRESETS: dict[str, Layout] = {
    "contraction-intensity": Layout("S{subject}/S{subject}_{split}_C{class}_R{rep}.csv", fs=1000.0, units="volts",
                                    classes=_CI_CLASSES, rest_class="1", n_channels=8),
    "ciil-electrode-shift": Layout("ElectrodeShift/subject{subject}/{split}/R_{rep}_C_{class}.csv", fs=200.0,
                                   units="counts", rest_class="2", n_channels=8,
                                   classes_file="ElectrodeShift/*/*/metadata.json"),
    "ciil-minimal": Layout("MinimalTrainingData/subject{subject}/{split:path}/R_{rep}_C_{class}.csv", fs=200.0,
                           units="counts", rest_class="2", n_channels=8,
                           classes_file="MinimalTrainingData/*/test/*/metadata.json"),
    "long-term-30day": Layout("data/sub{subject}/day{day}/D{day}M{class}T{rep}.csv", fs=200.0, units="volts",
                              classes=_LT_CLASSES, rest_class="1", n_channels=8),
    "unibo-inail": Layout("data/user_{subject}_day_{day}_posture_{posture}.mat", fs=500.0, units="envelope",
                          variable="emg", label_variable="relabel", classes=_UNIBO_CLASSES, rest_class="1",
                          n_channels=4),
    "one-subject-myo": Layout("trial_{session}/R_{rep}_C_{class}.csv", fs=200.0, units="counts", rest_class="2",
                              n_channels=8, classes_file="trial_*/metadata.json"),
}


# ---------------------------------------------------------------------------------------------------- arguments

def add_layout_arguments(parser: argparse.ArgumentParser | Any) -> None:
    """The options that describe a dataset of one file per repetition x class (see :func:`layout_from_args`)."""
    g = parser.add_argument_group("real datasets (one file per repetition x class)") \
        if hasattr(parser, "add_argument_group") else parser
    g.add_argument("--layout", default=None, metavar="PATTERN",
                   help="file name pattern under the dataset folder, e.g. "
                        "'S{subject}/S{subject}_{split}_C{class}_R{rep}.csv' (fields subject, session, day, split, "
                        "posture, rep, class; '*' ignored)")
    g.add_argument("--preset", default=None, choices=sorted(PRESETS), help="a known dataset's layout")
    g.add_argument("--fs", type=float, default=None, metavar="HZ", help="sampling rate (required with --layout)")
    g.add_argument("--units", default=None, choices=UNITS, help="what the files hold (default volts)")
    g.add_argument("--scale", type=float, default=None, help="factor to volts (counts) or to apply (default 1)")
    g.add_argument("--classes", default=None, metavar="MAP|FILE",
                   help="class names: 0=rest,7=power_grip,... or a metadata file (.json: LibEMG metadata.json, "
                        "a map or a list; a glob under --data)")
    g.add_argument("--rest-class", default=None, metavar="VALUE", help="the class field value of rest")
    g.add_argument("--variable", default=None, metavar="NAME", help=".mat/.npz variable of the (T, C) array")
    g.add_argument("--label-variable", default=None, metavar="NAME",
                   help="per-sample labels (.mat/.npz variable or CSV column): each run of one label is a segment")
    g.add_argument("--fs-variable", default=None, metavar="NAME",
                   help=".mat/.npz variable holding each file's rate (checked against --fs: mixed rates refused)")
    g.add_argument("--delimiter", default=None, help="CSV delimiter (default: detected; 'tab', 'space')")
    g.add_argument("--channels", type=int, default=None, metavar="N", help="expected channel count (default: "
                   "the first file's)")
    g.add_argument("--exclude", action="append", default=None, metavar="GLOB",
                   help="leave out files whose relative path matches (repeatable; replaces a preset's)")


def layout_from_args(ns: argparse.Namespace) -> Layout | None:
    """The :class:`Layout` of ``--preset``/``--layout`` and the options that override it; None when neither was
    given (the command reads its older data formats). UsageError on a bad combination."""
    pattern, preset = getattr(ns, "layout", None), getattr(ns, "preset", None)
    overrides = {k: getattr(ns, a, None) for k, a in (("fs", "fs"), ("units", "units"), ("scale", "scale"),
                                                     ("rest_class", "rest_class"), ("variable", "variable"),
                                                     ("label_variable", "label_variable"),
                                                     ("fs_variable", "fs_variable"),
                                                     ("delimiter", "delimiter"), ("n_channels", "channels"))}
    classes = getattr(ns, "classes", None)
    exclude = getattr(ns, "exclude", None)
    if pattern is None and preset is None:
        given = [f"--{k.replace('_', '-')}" for k, v in overrides.items() if v is not None]
        if classes is not None or given:
            raise UsageError(f"{(given or ['--classes'])[0]} describes a real dataset: give --layout or --preset too")
        return None
    if preset is not None and preset not in PRESETS:
        raise UsageError(f"--preset {preset!r}: one of {', '.join(sorted(PRESETS))}")
    if preset is None and overrides["fs"] is None:
        raise UsageError("--layout needs --fs HZ (the sampling rate)")
    if overrides["delimiter"] is not None:
        overrides["delimiter"] = {"tab": "\t", "\\t": "\t", "space": None}.get(overrides["delimiter"],
                                                                               overrides["delimiter"])
    values = {k: v for k, v in overrides.items() if v is not None}
    if classes is not None:
        if classes.lower().endswith((".json", ".txt")) or os.path.isfile(classes):
            values["classes_file"] = os.path.abspath(classes) if os.path.isfile(classes) else classes
            values["classes"] = None
        else:
            values["classes"] = parse_classes(classes)
            values["classes_file"] = None
    if exclude:
        values["exclude"] = tuple(exclude)
    if preset is not None:
        base = PRESETS[preset]
        if pattern is not None:
            values["pattern"] = pattern
        return dataclasses.replace(base, **values)
    return Layout(pattern=pattern, **values)


def open_from_args(data: str | os.PathLike, ns: argparse.Namespace) -> SegmentDataset | None:
    """What a command's ``--data`` names when it may be a real dataset: the layout of ``--preset``/``--layout``,
    or an imported folder; None when it is neither (the command reads its older formats)."""
    layout = layout_from_args(ns)
    if layout is None and not is_imported(data):
        return None
    return open_segments(data, layout)


# ---------------------------------------------------------------------------------------------------- import

def _index_entry(info: SegmentInfo, file: str, n: int) -> dict[str, Any]:
    return {"file": file, "source": info.name, "subject": info.subject, "session": info.session, "rep": info.rep,
            "class": info.label, "fields": dict(info.fields), "samples": n}


def import_segments(ds: SegmentDataset, out: str | os.PathLike, infos: Iterable[SegmentInfo] | None = None,
                    progress: Any = None, workers: int = 1) -> Path:
    """Write ``ds`` (or the ``infos`` of it) into ``out``: ``segments/NNNNNN.npy`` ((T, C) float64, in the
    dataset's units, ``scale`` applied) and ``segments.json``. Atomic: written into a temporary folder beside
    ``out`` and renamed; on any error nothing is left. ``out`` must not exist or be an empty folder. ``workers``:
    processes parsing the source files (:meth:`SegmentDataset.iter_segments`)."""
    units = "envelope" if ds.kind == "envelope" else ("volts" if ds.layout.units == "volts" or
                                                      ds.layout.scale != 1.0 else "counts")

    def pairs() -> Iterator[tuple[SegmentInfo, np.ndarray]]:
        for seg in ds.iter_segments(ds.infos if infos is None else infos, workers=workers):
            yield seg.info, seg.emg
            if progress is not None:  # resumed: the segment is written
                progress(seg)

    return save_segments(out, pairs(), fs=ds.fs, n_channels=ds.n_channels, units=units, kind=ds.kind,
                         classes=ds.classes(), rest_class=ds.rest_class,
                         source={"pattern": ds.layout.pattern, "units": ds.layout.units, "scale": ds.layout.scale})


def save_segments(out: str | os.PathLike, segments: Iterable[tuple[SegmentInfo, np.ndarray]], *, fs: float,
                  n_channels: int, units: str, kind: str, classes: Mapping[str, str], rest_class: str | None,
                  source: Mapping[str, Any], origin: str = "real") -> Path:
    """Write ``(info, (T, C) array)`` pairs as an imported segment dataset (:func:`import_segments`'s format,
    read back by :func:`open_imported`), atomically (nothing is left on any error). ``origin``: "real" or
    "synthetic" (what every report of the dataset is labelled)."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"--out {out}: exists and is not an empty folder (nothing written)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        (tmp / "segments").mkdir()
        entries = []
        for k, (info, emg) in enumerate(segments):
            file = f"segments/{k:06d}.npy"
            np.save(tmp / file, emg)
            entries.append(_index_entry(info, file, len(emg)))
        index = {"format": INDEX_FORMAT, "version": 1, "fs": fs, "n_channels": n_channels, "units": units,
                 "kind": kind, "classes": dict(classes), "rest_class": rest_class, "source": dict(source),
                 "origin": origin, "segments": entries}
        with open(tmp / INDEX_NAME, "w", encoding="utf-8") as fh:
            json.dump(index, fh, indent=1)
            fh.flush()
            os.fsync(fh.fileno())
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def is_imported(path: str | os.PathLike) -> bool:
    return (Path(path) / INDEX_NAME).is_file()


def open_imported(root: str | os.PathLike) -> SegmentDataset:
    """A folder written by :func:`import_segments`; RecordingError naming the index on any inconsistency."""
    root = Path(root)
    index_path = root / INDEX_NAME
    if not index_path.is_file():
        raise UsageError(f"--data {root}: no {INDEX_NAME} (not an imported dataset; give --layout or --preset)")
    try:
        index = json.loads(index_path.read_text(encoding="utf-8"))
        if index.get("format") != INDEX_FORMAT:
            raise RecordingError(f"{index_path}: format {index.get('format')!r}, not {INDEX_FORMAT!r}")
        units = str(index["units"])
        layout = Layout("segments/{n}_{class}_{rep}.npy", fs=float(index["fs"]),
                        units="envelope" if index.get("kind") == "envelope" else units,
                        rest_class=index.get("rest_class"), n_channels=int(index["n_channels"]))
        infos = []
        for e in index["segments"]:
            fields = {str(k): str(v) for k, v in e["fields"].items()}
            infos.append(SegmentInfo(path=(root / e["file"]).resolve(), relpath=str(e["file"]),
                                     subject=str(e["subject"]), session=str(e["session"]), rep=str(e["rep"]),
                                     label=str(e["class"]), fields=fields))
        classes = {str(k): str(v) for k, v in index.get("classes", {}).items()}
    except RecordingError:
        raise
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise RecordingError(f"{index_path}: not a readable segment index ({type(exc).__name__}: {exc})") from None
    if not infos:
        raise RecordingError(f"{index_path}: no segments")
    return SegmentDataset(root.resolve(), layout, infos, classes, layout.n_channels or 0,
                          source_pattern=str(index.get("source", {}).get("pattern", "?")),
                          origin="synthetic" if index.get("origin") == "synthetic" else "real")
