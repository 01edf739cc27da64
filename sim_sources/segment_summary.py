"""``gazegrasp inspect --data DIR --preset NAME | --layout PATTERN ...`` (or an imported folder): summarise a real
dataset of one file per repetition x class, reading every file once (one at a time, so memory stays bounded).

Reports subjects, sessions, classes x repetitions, fs, channels, duration (total and per segment), per-channel RMS
(all segments; rest and movement apart when the rest class is known), and flags channels that look dead (RMS
below ``DEAD_RATIO`` of the median channel's within a subject's session) or noisy (above ``NOISY_RATIO`` of it).
``--json`` prints one object with the keys ``format``, ``root``, ``pattern``, ``imported``, ``kind``, ``units``, ``fs``,
``channels``, ``segments``, ``files``, ``excluded``, ``subjects`` (id -> sessions, segments, duration_s), ``classes``
(label -> name, segments, reps), ``reps_per_cell`` ([min, max] segments per subject x session x class),
``duration_s``, ``segment_s`` ([min, median, max]), ``rms``, ``rms_rest``, ``rms_move`` (per channel),
``flags`` (one object per flagged channel: subject, session, channel, kind, ratio), ``read_s``.
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict
from typing import Any

import numpy as np

from sim_sources.segments import label_sort_key

#: a channel whose RMS in a subject's session is below this fraction of that session's median channel RMS
DEAD_RATIO = 0.05
#: ... or above this multiple of it
NOISY_RATIO = 10.0


def summarize_segments(ds, subject: str | None = None, progress: bool = True, workers: int = 1) -> dict[str, Any]:
    """The summary of :func:`sim_sources.segments.open_segments`'s dataset (``subject``: only that subject's)."""
    # imported here, not at the top: keeps start-up fast
    from tqdm import tqdm

    infos = ds.infos if subject is None else ds.select(subject)
    t0 = time.perf_counter()
    c = ds.n_channels
    sq: dict[tuple[str, str], np.ndarray] = defaultdict(lambda: np.zeros(c))  # (subject, session) -> sum of squares
    n: dict[tuple[str, str], int] = defaultdict(int)
    sq_rest, n_rest, sq_move, n_move = np.zeros(c), 0, np.zeros(c), 0
    lengths: list[int] = []
    cells: dict[tuple[str, str, str], int] = defaultdict(int)
    per_subject: dict[str, dict[str, Any]] = {}
    per_class: dict[str, dict[str, Any]] = {}
    names = ds.classes()
    with tqdm(total=len(infos), unit="segment", file=sys.stderr, disable=None if progress else True,
              desc="inspect") as bar:
        for seg in ds.iter_segments(infos, workers=workers):
            i, x = seg.info, seg.emg
            s2 = np.einsum("tc,tc->c", x, x)
            key = (i.subject, i.session)
            sq[key] += s2
            n[key] += len(x)
            if ds.rest_class is not None and i.label == ds.rest_class:
                sq_rest += s2
                n_rest += len(x)
            else:
                sq_move += s2
                n_move += len(x)
            lengths.append(len(x))
            cells[(i.subject, i.session, i.label)] += 1
            subj = per_subject.setdefault(i.subject, {"sessions": set(), "segments": 0, "duration_s": 0.0})
            subj["sessions"].add(i.session)
            subj["segments"] += 1
            subj["duration_s"] += len(x) / ds.fs
            cls = per_class.setdefault(i.label, {"name": names.get(i.label, i.label), "segments": 0, "reps": set()})
            cls["segments"] += 1
            cls["reps"].add(i.rep)
            bar.update()
    flags = []
    for (subj, sess), total in sorted(sq.items(), key=lambda kv: (label_sort_key(kv[0][0]), label_sort_key(kv[0][1]))):
        rms = np.sqrt(total / max(n[(subj, sess)], 1))
        med = float(np.median(rms))
        for ch, r in enumerate(rms):
            ratio = float(r / med) if med > 0 else (0.0 if r == 0 else float("inf"))
            kind = "dead" if ratio < DEAD_RATIO else "noisy" if ratio > NOISY_RATIO else None
            if kind:
                flags.append({"subject": subj, "session": sess, "channel": ch, "kind": kind, "ratio": round(ratio, 4)})
    total_sq = sum(sq.values(), np.zeros(c))
    total_n = sum(n.values())
    lengths_s = np.asarray(lengths, float) / ds.fs
    cell_counts = list(cells.values())

    def rms_of(s: np.ndarray, k: int) -> list[float] | None:
        return [float(f"{v:.6g}") for v in np.sqrt(s / k)] if k else None

    return {
        "format": "segments",
        "root": str(ds.root),
        "pattern": ds.source_pattern,
        "imported": ds.imported,
        "kind": ds.kind,
        "units": ds.layout.units,
        "fs": ds.fs,
        "channels": c,
        "segments": len(infos),
        "files": len({i.path for i in infos}),
        "excluded": len(ds.excluded),
        "subjects": {s: {"sessions": sorted(v["sessions"], key=label_sort_key), "segments": v["segments"],
                         "duration_s": round(v["duration_s"], 3)}
                     for s, v in sorted(per_subject.items(), key=lambda kv: label_sort_key(kv[0]))},
        "classes": {lab: {"name": v["name"], "segments": v["segments"], "reps": sorted(v["reps"], key=label_sort_key)}
                    for lab, v in sorted(per_class.items(), key=lambda kv: label_sort_key(kv[0]))},
        "rest_class": ds.rest_class,
        "reps_per_cell": [min(cell_counts), max(cell_counts)] if cell_counts else [0, 0],
        "duration_s": round(float(lengths_s.sum()), 3),
        "segment_s": [round(float(q), 4) for q in np.percentile(lengths_s, [0, 50, 100])] if lengths else [],
        "rms": rms_of(total_sq, total_n),
        "rms_rest": rms_of(sq_rest, n_rest),
        "rms_move": rms_of(sq_move, n_move),
        "flags": flags,
        "read_s": round(time.perf_counter() - t0, 3),
    }


def print_summary(info: dict[str, Any]) -> None:
    """The human-readable form of :func:`summarize_segments`."""
    kind = "ENVELOPE (rectified, smoothed amplitude; not raw EMG)" if info["kind"] == "envelope" else "raw EMG"
    print(f"dataset      {info['root']}  ({'imported; source ' if info['imported'] else ''}{info['pattern']})")
    print(f"signal       {kind}, units {info['units']}, {info['channels']} channels at {info['fs']:g} Hz")
    seg_s = info["segment_s"]
    print(f"segments     {info['segments']} in {info['files']} files ({info['excluded']} files excluded); "
          f"{info['duration_s']:.1f} s in all, per segment {seg_s[0]:.3f} / {seg_s[1]:.3f} / {seg_s[2]:.3f} s "
          f"(min / median / max)")
    subjects = info["subjects"]
    sessions = sorted({s for v in subjects.values() for s in v["sessions"]}, key=label_sort_key)
    print(f"subjects     {len(subjects)}: {', '.join(subjects)}")
    print(f"sessions     {len(sessions)}: {', '.join(sessions[:12])}{' ...' if len(sessions) > 12 else ''}")
    lo, hi = info["reps_per_cell"]
    print(f"classes      {len(info['classes'])} (rest: {info['rest_class'] or '-'}); segments per subject x session "
          f"x class: {lo}" + (f"-{hi}" if hi != lo else ""))
    for lab, v in info["classes"].items():
        reps = v["reps"]
        print(f"  {lab:>4} {v['name']:<22} {v['segments']:6d} segments, reps {reps[0]}..{reps[-1]} ({len(reps)})")

    def row(name: str, values: list[float] | None) -> None:
        if values is not None:
            print(f"{name:<12} " + " ".join(f"{v:9.4g}" for v in values))

    row("RMS", info["rms"])
    row("  rest", info["rms_rest"])
    row("  movement", info["rms_move"])
    flags = info["flags"]
    print(f"channels     {'no dead or noisy channel' if not flags else f'{len(flags)} flagged:'}")
    for f in flags[:20]:
        print(f"  subject {f['subject']} session {f['session'] or '-'} channel {f['channel']}: {f['kind']} "
              f"(RMS {f['ratio']:.3g} x the session's median channel)")
    if len(flags) > 20:
        print(f"  ... and {len(flags) - 20} more (--json lists all)")
    print(f"read in      {info['read_s']:.1f} s")
