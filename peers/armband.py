"""``gazegrasp armband``: the EMG armband peer.

Publishes :class:`edge.wire.EmgChunk` (~10 ms chunks, ``--chunk-ms``) on ``P/U/armband/emg`` (BLOCK
congestion control, DATA_HIGH priority, express: no batching delay), answers clock probes on
``P/U/armband/clock`` with its device clock, holds the liveliness token ``P/U/armband/alive`` and publishes
health at 1 Hz. Source: ``--data PATH --subject ID`` or ``--driver MODULE:FACTORY`` (see
:mod:`peers.runtime.devices`, :mod:`sim_sources.replay`).

Example: ``gazegrasp armband -e tcp/192.168.1.10:7447 --data data/synth --subject S001``
"""

from __future__ import annotations

import argparse

import zenoh

from edge import wire
from peers.runtime.devices import (
    DeviceOptions,
    add_source_arguments,
    load_driver,
    load_replay_recording,
    print_driver_list_if_asked,
    replay_params,
    run_device,
)
from sim_sources.replay import ReplayArmband


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser)
    parser.add_argument("--chunk-ms", type=float, default=10.0, help="EMG chunk length, ms (default 10)")


def make_driver(args: argparse.Namespace):
    params = replay_params(args, emg_chunk_s=args.chunk_ms / 1e3)
    if args.driver:
        return load_driver("armband", args, replay=params)
    return ReplayArmband(load_replay_recording(args), params)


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
