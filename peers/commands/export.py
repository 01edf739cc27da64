"""``gazegrasp export --data SESSION --out FILE.mcap`` (or ``--mcap SESSION``): a recorded session as an MCAP file
with ROS 2 message schemas (Foxglove, ``ros2 bag``). Topics, types and times: :mod:`sim_sources.mcap_log`.

Needs the ``ros2`` extra (``pip install gazegrasp[ros2]``: the ``mcap`` writer). ``--out`` must not exist yet (the
file is written next to it and renamed when complete). A path that is not a recording, or a session with a
negative time: one line, exit 1. ``--json`` prints the counts per topic.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from peers.runtime.arguments import add_data_argument, existing_path, positive_float
from peers.runtime.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_data_argument(parser, "the recording directory to export (as written by gazegrasp record)", required=False)
    parser.add_argument("--mcap", metavar="PATH", type=existing_path, default=None,
                        help="the same as --data PATH (the output format is MCAP either way)")
    parser.add_argument("--out", required=True, type=Path, metavar="FILE.mcap", help="the MCAP file to write")
    parser.add_argument("--namespace", default="/gazegrasp", help="ROS namespace of the topics (default /gazegrasp)")
    parser.add_argument("--emg-chunk", type=positive_float, default=0.01, metavar="S",
                        help="EMG seconds per message (default 0.01)")
    parser.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality of frames of a non-JPEG video")
    parser.add_argument("--no-frames", dest="frames", action="store_false",
                        help="leave the scene frames out (a synthetic video is rendered frame by frame: slow)")
    parser.add_argument("--json", action="store_true", help="print the counts as one JSON object")


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from edge.ros2.rmw import Ros2Error, check_namespace

    source = args.data or args.mcap
    if source is None:
        raise UsageError("give the session to export: --data PATH (or --mcap PATH)")
    if args.data and args.mcap and Path(args.data) != Path(args.mcap):
        raise UsageError("--data and --mcap name different sessions; give one")
    if args.out.exists():
        raise UsageError(f"{args.out} exists; choose a new --out")
    if not args.out.parent.is_dir():
        raise UsageError(f"{args.out.parent}: no such directory for --out")
    if not 1 <= args.jpeg_quality <= 100:
        raise UsageError(f"--jpeg-quality {args.jpeg_quality} outside 1..100")
    try:
        check_namespace(args.namespace)
    except Ros2Error as exc:
        raise UsageError(str(exc)) from None
    try:
        # imported here, not at the top: keeps start-up fast
        import mcap.writer  # noqa: F401
    except ModuleNotFoundError:
        raise UsageError("MCAP export needs the mcap package: pip install 'gazegrasp[ros2]'") from None
    # imported here, not at the top: keeps start-up fast
    from sim_sources.mcap_log import export_mcap

    summary = export_mcap(source, args.out, args.namespace, args.emg_chunk, args.jpeg_quality,
                          progress=sys.stderr.isatty(), frames=args.frames)
    print(json.dumps(summary) if args.json else f"export: {json.dumps(summary)}",
          file=sys.stdout if args.json else sys.stderr)
    return 0
