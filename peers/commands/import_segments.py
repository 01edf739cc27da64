"""``gazegrasp import SRC --out DIR (--preset NAME | --layout PATTERN --fs HZ ...) [--subject S] [--workers N]
[--json]``: copy a
real dataset of one file per repetition x class into gazegrasp's segment format (one ``.npy`` per segment, float64
in the dataset's units, and ``segments.json``: fields, fs, units, kind, classes). Atomic: written into a temporary
folder beside DIR and renamed at the end, so an error (exit 1, one line naming the file) leaves nothing in DIR.
Every command that takes ``--data`` and reads segments opens DIR without layout options afterwards.

``--json`` prints ``out``, ``segments``, ``subjects``, ``classes``, ``fs``, ``channels``, ``kind``, ``bytes``,
``seconds``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from peers.runtime.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.arguments import positive_int
    from sim_sources.segments import add_layout_arguments

    parser.add_argument("src", type=Path, metavar="SRC", help="the dataset's folder (e.g. a clone of its repository)")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to create (must not exist "
                        "or be empty)")
    parser.add_argument("--subject", default=None, help="import only this subject (comma-separated for several)")
    parser.add_argument("--workers", type=positive_int, default=1, metavar="N",
                        help="processes parsing the source files (default 1)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_layout_arguments(parser)


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from tqdm import tqdm

    from sim_sources.segments import import_segments, label_sort_key, layout_from_args, open_segments

    layout = layout_from_args(args)
    if layout is None:
        raise UsageError("give --preset NAME or --layout PATTERN --fs HZ (how SRC's files are named)")
    if not args.src.is_dir():
        raise UsageError(f"SRC {args.src}: not a directory")
    out = args.out
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"--out {out}: exists and is not an empty folder (nothing written)")
    if out.resolve().is_relative_to(args.src.resolve()):
        raise UsageError(f"--out {out}: inside SRC (the import would scan its own output)")
    ds = open_segments(args.src, layout)
    infos = ds.infos
    if args.subject is not None:
        wanted = [s.strip() for s in args.subject.split(",") if s.strip()]
        unknown = [s for s in wanted if s not in ds.subjects()]
        if unknown:
            raise UsageError(f"--subject {unknown[0]}: not in SRC (subjects: {', '.join(ds.subjects())})")
        infos = tuple(ds.select(wanted))
    t0 = time.perf_counter()
    nbytes = 0
    with tqdm(total=len(infos), unit="segment", file=sys.stderr, desc="import", disable=None) as bar:
        def progress(seg) -> None:
            nonlocal nbytes
            nbytes += seg.emg.nbytes
            bar.update()

        import_segments(ds, out, infos, progress=progress, workers=args.workers)
    seconds = time.perf_counter() - t0
    result = {"out": str(out), "segments": len(infos),
              "subjects": sorted({i.subject for i in infos}, key=label_sort_key), "classes": ds.classes(),
              "fs": ds.fs, "channels": ds.n_channels, "kind": ds.kind, "bytes": nbytes, "seconds": round(seconds, 3)}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"imported {len(infos)} segments of {len(result['subjects'])} subject(s) ({ds.n_channels} channels at "
              f"{ds.fs:g} Hz, {ds.kind}) into {out} in {seconds:.1f} s")
    return 0
