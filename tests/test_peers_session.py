"""Session flags -> zenoh config, stats, and the decoding subscriber over real Zenoh."""

import argparse
import json
import time

import msgpack
import numpy as np
import pytest

from edge import wire
from peers.session import (
    StreamStats,
    add_key_arguments,
    add_zenoh_arguments,
    keys_from_args,
    subscribe_decoded,
    zenoh_config,
)
from tests.zenoh_util import Router, open_test_session, wait_for


def _parse(*argv):
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    add_key_arguments(parser)
    return parser.parse_args(list(argv))


def test_flags_build_the_config(tmp_path):
    args = _parse("-m", "client", "-e", "tcp/10.0.0.1:7447", "-e", "tcp/10.0.0.2:7447", "-l", "tcp/0.0.0.0:0",
                  "--no-multicast-scouting", "--cfg", "transport/unicast/max_links:2", "--user", "alice")
    config = zenoh_config(args)
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/0.0.0.0:0"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("transport/unicast/max_links")) == 2
    assert keys_from_args(args).emg == "gazegrasp/alice/armband/emg"
    path = tmp_path / "z.json5"
    path.write_text('{mode: "client", connect: {endpoints: ["tcp/1.2.3.4:7447"]}}')
    from_file = zenoh_config(_parse("-c", str(path)))
    assert json.loads(from_file.get_json("connect/endpoints")) == ["tcp/1.2.3.4:7447"]
    assert json.loads(from_file.get_json("mode")) == "client"  # the file's mode is kept
    assert json.loads(zenoh_config(_parse()).get_json("mode")) == "peer"


@pytest.mark.parametrize("bad", ["nocolon", "transport/unicast/max_links:[[", ":1"])
def test_bad_cfg_is_a_clear_error(bad):
    with pytest.raises(SystemExit, match="--cfg"):
        zenoh_config(_parse("--cfg", bad))


def test_stream_stats_counts_gaps_and_rates():
    stats = StreamStats(window_s=1.0)
    for seq in (0, 1, 2, 5, 6, 4):
        stats.received("emg", 100, 20, seq)
    stats.rejected("emg", "bad")
    snap = stats.snapshot()["streams"]["emg"]
    assert snap["received"] == 6 and snap["rejected"] == 1 and snap["gaps"] == 2 and snap["missing"] == 2
    assert snap["sample_hz"] == pytest.approx(120.0)
    counters, rates = stats.health_fields()
    assert counters["rejected.emg"] == 1 and rates["emg"] == pytest.approx(6.0)


def test_decoding_subscriber_counts_rejections_and_never_raises():
    stats = StreamStats()
    got, boom = [], []

    def on_message(msg, sample):
        if msg.seq == 3:
            boom.append(1)
            raise RuntimeError("handler bug")
        got.append(msg.seq)

    with Router() as router, open_test_session(router.endpoint) as pub, open_test_session(router.endpoint) as sub_s:
        sub = subscribe_decoded(sub_s, "t/emg", wire.decode_emg, on_message, stats, "emg")
        time.sleep(0.3)
        good = [wire.encode_emg(wire.EmgChunk(i, i * 0.01, 2000.0, np.ones((20, 4), np.float32))) for i in range(5)]
        bad = [b"", b"\xc1", msgpack.packb({"v": 99, "k": "emg"}), msgpack.packb([1, 2, 3]), good[0][:-3],
               wire.encode_gaze(wire.GazeSamples(0, np.zeros(1), np.zeros((1, 2)), np.ones(1, bool)))]
        for payload in good[:2] + bad + good[2:]:
            pub.put("t/emg", payload)
        wait_for(lambda: stats.snapshot()["streams"].get("emg", {}).get("received", 0) == 5, 5, what="5 good")
        wait_for(lambda: stats.snapshot()["streams"]["emg"]["rejected"] == len(bad), 5, what="rejections")
        sub.undeclare()
    snap = stats.snapshot()["streams"]["emg"]
    assert got == [0, 1, 2, 4] and boom == [1]
    assert snap["handler_errors"] == 1 and "handler bug" in snap["last_error"]
