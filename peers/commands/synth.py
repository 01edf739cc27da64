"""``gazegrasp synth``: write synthetic MeganePro-like subjects as recording directories (format v1).

``gazegrasp synth --out DIR [--n-subjects N] [--seed S] [--emg-fs HZ] [--tasks I,J,...] [--repetitions R]``
writes ``DIR/S001``, ``DIR/S002``, ... (see :mod:`sim_sources.storage` for the format and
:mod:`sim_sources.synthetic` for the physiology). A tqdm bar on stderr follows the EMG generation.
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
    parser.add_argument("--json", action="store_true", help="print one JSON object describing what was written")


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from tqdm import tqdm

    from edge.taxonomy import protocol_tasks
    from sim_sources import generate_subject, save_recording
    from sim_sources.synthetic import planned_duration
    from sim_sources.synthetic_plan import Protocol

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
    written = []
    expected = planned_duration(tasks, args.repetitions, Protocol()) * args.emg_fs * args.n_subjects
    t0 = time.perf_counter()
    with tqdm(total=int(expected), unit="sample", unit_scale=True, desc="synth", file=sys.stderr,
              disable=None) as bar:
        for k in range(args.first, args.first + args.n_subjects):
            subject = f"S{k:03d}"
            bar.set_postfix_str(subject)
            rec = generate_subject(subject, seed=args.seed, emg_fs=args.emg_fs, tasks=tasks,
                                   repetitions=args.repetitions, progress=bar.update)
            path = save_recording(rec, args.out / subject)
            written.append({"subject": subject, "path": str(path), "duration_s": round(rec.duration_s, 3),
                            "movements": len(rec.movements)})
    elapsed = time.perf_counter() - t0
    if args.json:
        print(json.dumps({"out": str(args.out), "subjects": written, "seed": args.seed, "emg_fs": args.emg_fs,
                          "elapsed_s": round(elapsed, 3)}))
    else:
        for w in written:
            print(f"{w['subject']}: {w['duration_s']:.1f} s, {w['movements']} movements -> {w['path']}")
        print(f"{len(written)} subject(s) in {elapsed:.1f} s")
    return 0
