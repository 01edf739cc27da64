"""``gazegrasp armband``: the EMG armband peer.

Publishes :class:`edge.wire.EmgChunk` (~10 ms chunks, ``--chunk-ms``) on ``P/U/armband/emg`` (BLOCK
congestion control, DATA_HIGH priority, express: no batching delay), answers clock probes on
``P/U/armband/clock`` with its device clock, holds the liveliness token ``P/U/armband/alive`` and publishes
health at 1 Hz. Source: ``--data PATH --subject ID`` or ``--driver MODULE:FACTORY`` (see
:mod:`peers.runtime.devices`, :mod:`sim_sources.replay`). A real dataset (``--preset NAME`` or ``--layout PATTERN``, one
file per repetition x class): ``--subject S --split VALUES`` replays that subject's files at the dataset's rate
and channel count, one segment per file with ``--gap-ms`` between them (:mod:`sim_sources.segment_replay`).

Example: ``gazegrasp armband -e tcp/192.168.1.10:7447 --data data/synth --subject S001``
"""

from __future__ import annotations

import argparse
import os

import zenoh

from edge import wire
from peers.runtime.arguments import add_list_argument, positive_float
from peers.runtime.devices import (
    DeviceOptions,
    add_source_arguments,
    load_driver,
    load_replay_recording,
    print_driver_list_if_asked,
    replay_params,
    run_device,
)
from peers.runtime.errors import UsageError
from sim_sources.replay import ReplayArmband


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # imported here, not at the top: keeps start-up fast
    from sim_sources.segment_replay import DEFAULT_GAP_S
    from sim_sources.segments import add_layout_arguments

    add_source_arguments(parser)
    parser.add_argument("--chunk-ms", type=float, default=10.0, help="EMG chunk length, ms (default 10)")
    add_layout_arguments(parser)
    add_list_argument(parser, "--split", "--session", dest="split", what="values", example="20P,30P", default=None,
                      help="real dataset: replay the files whose split/session field takes these values (default all)")
    parser.add_argument("--gap-ms", type=positive_float, default=DEFAULT_GAP_S * 1e3,
                        help=f"real dataset: pause between two files, ms (default {DEFAULT_GAP_S * 1e3:g})")


def segment_driver(args: argparse.Namespace, params):
    """The replay of a real dataset's files (``--preset``/``--layout``), or None for the older --data formats.
    Arguments are checked before any file is read (UsageError, exit 2)."""
    # imported here, not at the top: keeps start-up fast
    from peers.evaluation.segments import _split_field
    from sim_sources.segment_replay import SegmentReplayArmband, select_replay
    from sim_sources.segments import open_from_args

    if not args.data:
        return None
    ds = open_from_args(os.path.abspath(args.data), args)
    if ds is None:
        if args.split:
            raise UsageError("--split needs a real dataset: --preset NAME or --layout PATTERN")
        return None
    if not args.subject:
        raise UsageError(f"--subject S is required with a real dataset (it holds {', '.join(ds.subjects())})")
    selection = {}
    if args.split:
        field = _split_field(ds)
        if field is None:
            raise UsageError(f"--split: the layout {ds.layout.pattern!r} has no split/session field")
        selection[field] = [str(v) for v in args.split]
    return SegmentReplayArmband(ds, select_replay(ds, str(args.subject), selection), params, args.gap_ms / 1e3)


def make_driver(args: argparse.Namespace):
    params = replay_params(args, emg_chunk_s=args.chunk_ms / 1e3)
    if args.driver:
        return load_driver("armband", args, replay=params)
    return segment_driver(args, params) or ReplayArmband(load_replay_recording(args), params)


def main(args: argparse.Namespace) -> int:
    if print_driver_list_if_asked("armband", args):
        return 0
    driver = make_driver(args)
    state = {}

    def setup(session, keys, stats, shutdown):
        state["pub"] = pub = session.declare_publisher(keys.emg, congestion_control=zenoh.CongestionControl.BLOCK,
                                                       priority=zenoh.Priority.DATA_HIGH, express=True)
        state["stats"] = stats
        return pub, pub.undeclare

    def handle(chunk: wire.EmgChunk) -> None:
        payload = wire.encode_emg(chunk)
        state["pub"].put(payload)
        state["stats"].sent("emg", len(payload), chunk.n_samples)

    return run_device(DeviceOptions.from_args(args), "armband", driver, setup, handle)
