"""``gazegrasp synth``: write synthetic MeganePro-like subjects as recording directories (format v1).

``gazegrasp synth --out DIR [--n-subjects N] [--seed S] [--emg-fs HZ] [--tasks I,J,...] [--repetitions R]``
writes ``DIR/S001``, ``DIR/S002``, ... (see :mod:`sim_sources.storage` for the format and
:mod:`sim_sources.synthetic` for the physiology). A tqdm bar on stderr follows the EMG generation.

``--sessions N [--drift SPEC] [--segments DIR2]``: N sessions per subject (``DIR/S001_s1`` ...; same anatomy,
each session's electrode shift, contact / posture gains and fatigue drawn from SPEC:
:mod:`sim_sources.synthetic_drift`, :mod:`sim_sources.synthetic_sessions`), and their EMG as a segment dataset
for ``gazegrasp evaluate --data DIR2 --train s1 --test s2,...``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from peers.runtime.arguments import add_list_argument
from peers.runtime.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output directory (subjects go in DIR/S001, ...)")
    parser.add_argument("--n-subjects", type=int, default=1, help="how many subjects to generate (default 1)")
    parser.add_argument("--first", type=int, default=1, help="number of the first subject (default 1 -> S001)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--emg-fs", type=float, default=2000.0, help="EMG sample rate, Hz (2000 paper, 1926 MDS1)")
    add_list_argument(parser, "--tasks", item=int, what="task indices", example="0,9,48", default=None,
                      help="task indices into the protocol (0..74; default: all 75)")
    parser.add_argument("--repetitions", type=int, default=4, help="repetitions per task (default 4)")
    parser.add_argument("--sessions", type=int, default=1,
                        help="sessions per subject (default 1; more: DIR/S001_s1, DIR/S001_s2, ...)")
    parser.add_argument("--drift", default=None, metavar="SPEC",
                        help="drift between / within sessions, e.g. shift=20,contact=0.15,posture=0.1,fatigue=0.3 "
                             "(electrode ring rotation deg, log-normal gain sigmas, fatigue 0..1)")
    parser.add_argument("--segments", type=Path, default=None, metavar="DIR",
                        help="also write the sessions' EMG as a segment dataset (gazegrasp evaluate --train s1 "
                             "--test s2,...)")
    parser.add_argument("--json", action="store_true", help="print one JSON object describing what was written")


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from tqdm import tqdm

    from edge.taxonomy import protocol_tasks
    from sim_sources import generate_subject, load_recording, save_recording
    from sim_sources.segments import save_segments
    from sim_sources.synthetic import planned_duration
    from sim_sources.synthetic_drift import Drift, parse_drift, session_drifts
    from sim_sources.synthetic_plan import Protocol
    from sim_sources.synthetic_sessions import REST_CLASS, recording_segments, segment_classes, session_name

    n_tasks = len(protocol_tasks())
    tasks = args.tasks
    if tasks is not None:
        bad = [t for t in tasks if not 0 <= t < n_tasks]
        if bad or not tasks:
            raise UsageError(f"task indices must be in 0..{n_tasks - 1}, got {bad or args.tasks!r}")
    if args.n_subjects < 1 or args.repetitions < 1:
        raise UsageError("--n-subjects and --repetitions must be >= 1")
    if not args.emg_fs > 945.0:
        raise UsageError(f"--emg-fs must exceed 945 Hz (450 Hz band edge), got {args.emg_fs}")
    if args.sessions < 1:
        raise UsageError(f"--sessions must be >= 1, got {args.sessions}")
    try:
        drift = parse_drift(args.drift) if args.drift else Drift()
    except ValueError as exc:
        raise UsageError(f"--drift {args.drift}: {exc}") from None
    if args.segments is not None and args.segments.exists() and (not args.segments.is_dir()
                                                                 or any(args.segments.iterdir())):
        raise UsageError(f"--segments {args.segments}: exists and is not an empty folder (nothing written)")
    written, segments = [], []
    n_rec = args.n_subjects * args.sessions
    expected = planned_duration(tasks, args.repetitions, Protocol()) * args.emg_fs * n_rec
    t0 = time.perf_counter()
    with tqdm(total=int(expected), unit="sample", unit_scale=True, desc="synth", file=sys.stderr,
              disable=None) as bar:
        for k in range(args.first, args.first + args.n_subjects):
            subject = f"S{k:03d}"
            drifts = session_drifts(drift, args.sessions, args.seed * 7919 + k) if args.sessions > 1 else [drift]
            for s_i, d in enumerate(drifts, start=1):
                name = subject if args.sessions == 1 else session_name(subject, s_i)
                bar.set_postfix_str(name)
                # sessions of one subject: the same anatomy (subject_seed), a new day otherwise
                rec = generate_subject(subject, seed=args.seed if args.sessions == 1 else args.seed * 1000 + s_i,
                                       emg_fs=args.emg_fs, tasks=tasks, repetitions=args.repetitions,
                                       progress=bar.update, drift=d,
                                       subject_seed=None if args.sessions == 1 else args.seed)
                path = save_recording(rec, args.out / name)
                written.append({"subject": name, "path": str(path), "duration_s": round(rec.duration_s, 3),
                                "movements": len(rec.movements), "drift": d.to_dict()})
                segments.append((path, subject, f"s{s_i}", rec.n_channels))
    n_segments = 0
    if args.segments is not None:
        def pairs():  # one recording in memory at a time
            nonlocal n_segments
            for path, subject, session, _ in segments:
                for pair in recording_segments(load_recording(path), subject, session):
                    n_segments += 1
                    yield pair

        save_segments(args.segments, pairs(), fs=args.emg_fs, n_channels=segments[0][3], units="volts",
                      kind="raw", classes=segment_classes(), rest_class=REST_CLASS,
                      source={"pattern": "gazegrasp synth --sessions", "units": "volts", "scale": 1.0},
                      origin="synthetic")
    elapsed = time.perf_counter() - t0
    if args.json:
        print(json.dumps({"out": str(args.out), "subjects": written, "seed": args.seed, "emg_fs": args.emg_fs,
                          "segments": None if args.segments is None else {"path": str(args.segments),
                                                                          "count": n_segments},
                          "elapsed_s": round(elapsed, 3)}))
    else:
        for w in written:
            print(f"{w['subject']}: {w['duration_s']:.1f} s, {w['movements']} movements -> {w['path']}")
        print(f"{len(written)} subject(s) in {elapsed:.1f} s")
    return 0
