"""Reading and importing a real dataset of one file per repetition x class (sim_sources.segments).

    python3 benchmarks/bench_segments.py --data DIR --preset NAME [--layout ... --fs HZ] [--subjects N]
                                         [--workers N] [--compare-workers M] [--no-import] [--json]

1. **scan**: ``open_segments`` (file names only; the per-sample label variant also reads its label variable);
2. **read**: every segment once through ``iter_segments`` (one file in memory at a time), as inspect and
   evaluate read them;
3. **import**: ``import_segments`` into a temporary folder (read + ``.npy`` writes + the index, atomic rename);
4. **read back**: the imported folder read again (``open_imported`` + ``iter_segments``), the same-run reference:
   how much of the read time is text parsing.

``--compare-workers M``: the read stage again with ``--workers`` and M processes alternately (A B A B), so that the
ratio of the two is measured under the same load (the machine is shared).

Prints files/s and MB/s (of the source files on disk) per stage, and the peak RSS of the process (``ru_maxrss``),
which bounds the memory of the whole run (streamed: it should stay near one file's size above the interpreter's;
with ``--workers N`` the workers' own RSS is not in it: each holds one file at a time).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def main() -> int:
    # imported here, not at the top: keeps start-up fast
    from sim_sources.segments import add_layout_arguments, import_segments, layout_from_args, open_segments

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="the dataset's folder")
    p.add_argument("--subjects", type=int, default=None, help="only the first N subjects")
    p.add_argument("--no-import", action="store_true", help="skip the import and read-back stages")
    p.add_argument("--compare-workers", type=int, default=None, metavar="N",
                   help="also read with N worker processes, alternating with --workers twice (ABAB: same-run ratio)")
    p.add_argument("--workers", type=int, default=1, help="processes parsing the files (read and import stages)")
    p.add_argument("--json", action="store_true")
    add_layout_arguments(p)
    args = p.parse_args()
    layout = layout_from_args(args)
    if layout is None:
        p.error("give --preset or --layout")
    rss0 = _rss_mb()
    t = time.perf_counter()
    ds = open_segments(args.data, layout)
    scan_s = time.perf_counter() - t
    infos = ds.infos if args.subjects is None else tuple(ds.select(ds.subjects()[:args.subjects]))
    files = sorted({i.path for i in infos})
    mb = sum(f.stat().st_size for f in files) / 1e6
    out: dict = {"data": str(args.data), "pattern": layout.pattern, "segments": len(infos), "files": len(files),
                 "source_mb": round(mb, 1), "subjects": len({i.subject for i in infos}),
                 "scan_s": round(scan_s, 3), "rss_start_mb": round(rss0, 1)}

    def stage(name: str, run) -> None:
        t = time.perf_counter()
        samples = run()
        s = time.perf_counter() - t
        out[name] = {"seconds": round(s, 3), "files_per_s": round(len(files) / s, 1), "mb_per_s": round(mb / s, 1),
                     "samples": samples, "peak_rss_mb": round(_rss_mb(), 1)}

    out["workers"] = args.workers
    stage("read", lambda: sum(len(seg.emg) for seg in ds.iter_segments(infos, workers=args.workers)))
    if not args.no_import:
        with tempfile.TemporaryDirectory(prefix="bench_segments.") as tmp:
            dest = Path(tmp) / "imported"
            stage("import", lambda: (import_segments(ds, dest, infos, workers=args.workers), len(infos))[1])
            back = open_segments(dest)
            stage("read_back", lambda: sum(len(seg.emg) for seg in back.iter_segments()))
            out["read_back"]["ratio_read_over_read_back"] = round(out["read"]["seconds"] /
                                                                  out["read_back"]["seconds"], 2)
    if args.compare_workers is not None:
        times: dict[int, list[float]] = {args.workers: [], args.compare_workers: []}
        for w in (args.workers, args.compare_workers, args.workers, args.compare_workers):
            t = time.perf_counter()
            for _ in ds.iter_segments(infos, workers=w):
                pass
            times[w].append(round(time.perf_counter() - t, 2))
        a, b = sum(times[args.workers]), sum(times[args.compare_workers])
        out["compare"] = {"workers_a": args.workers, "workers_b": args.compare_workers, "a_s": times[args.workers],
                          "b_s": times[args.compare_workers], "ratio_a_over_b": round(a / b, 2)}
    out["peak_rss_mb"] = round(_rss_mb(), 1)
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{out['segments']} segments in {out['files']} files ({out['source_mb']} MB on disk, {out['subjects']} "
          f"subjects); scan {out['scan_s']:.2f} s")
    for name in ("read", "import", "read_back"):
        if name in out:
            r = out[name]
            print(f"{name:<10} {r['seconds']:8.1f} s  {r['files_per_s']:8.1f} files/s  {r['mb_per_s']:7.1f} MB/s  "
                  f"peak RSS {r['peak_rss_mb']:.0f} MB")
    if "compare" in out:
        c = out["compare"]
        print(f"read, ABAB: {c['workers_a']} worker(s) {c['a_s']} s, {c['workers_b']} worker(s) {c['b_s']} s; "
              f"ratio {c['ratio_a_over_b']}x")
    if "read_back" in out:
        print(f"read / read back (text parsing vs .npy): {out['read_back']['ratio_read_over_read_back']}x")
    print(f"peak RSS {out['peak_rss_mb']:.0f} MB (at start {out['rss_start_mb']:.0f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
