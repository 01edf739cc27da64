"""Session flags -> ZenohOptions -> zenoh config, stats, and the decoding subscriber over real Zenoh."""

import argparse
import dataclasses
import json
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest

from edge import wire
from peers.runtime.errors import UsageError
from peers.runtime.loopback import Router, matched_publisher, open_test_session, wait_for
from peers.runtime.receiving import Receiver, Rejected, subscribe_decoded
from peers.runtime.session import ZenohOptions, add_key_arguments, add_zenoh_arguments, keys_from_args
from peers.runtime.stats import StreamStats, rejection_reason


def _parse(*argv, default_mode="peer"):
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser, default_mode=default_mode)
    add_key_arguments(parser)
    return parser.parse_args(list(argv))


def _get(config, key):
    return json.loads(config.get_json(key))


def test_options_round_trip_what_the_user_typed(tmp_path):
    args = _parse("-m", "client", "-e", "tcp/10.0.0.1:7447", "-e", "tcp/10.0.0.2:7447", "-l", "tcp/0.0.0.0:0",
                  "--no-multicast-scouting", "--cfg", "transport/unicast/max_links:2", "--user", "alice")
    options = ZenohOptions.from_args(args)
    assert options == ZenohOptions(mode="client", connect=("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"),
                                   listen=("tcp/0.0.0.0:0",), multicast_scouting=False,
                                   cfg=(("transport/unicast/max_links", "2"),))
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.mode = "peer"
    config = options.to_config()
    assert _get(config, "mode") == "client"
    assert _get(config, "connect/endpoints") == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert _get(config, "listen/endpoints") == ["tcp/0.0.0.0:0"]
    assert _get(config, "scouting/multicast/enabled") is False
    assert _get(config, "transport/unicast/max_links") == 2
    assert keys_from_args(args).emg == "gazegrasp/alice/armband/emg"

    # -c: the file's settings are kept where no flag is typed; typed flags win over it
    path = tmp_path / "z.json5"
    path.write_text('{mode: "client", connect: {endpoints: ["tcp/1.2.3.4:7447"]}, '
                    'listen: {endpoints: ["tcp/127.0.0.1:0"]}, scouting: {multicast: {enabled: false}}}')
    from_file = ZenohOptions.from_args(_parse("-c", str(path)))
    assert from_file.config == str(path) and from_file.mode is None and from_file.multicast_scouting
    config = from_file.to_config()
    assert _get(config, "connect/endpoints") == ["tcp/1.2.3.4:7447"]
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _get(config, "mode") == "client"  # the file's mode is kept
    assert _get(config, "scouting/multicast/enabled") is False  # no flag given: the file's value stays
    config = ZenohOptions.from_args(_parse("-c", str(path), "-m", "peer", "-e", "tcp/5.6.7.8:7447",
                                           "--cfg", "connect/timeout_ms:500")).to_config()
    assert _get(config, "mode") == "peer" and _get(config, "connect/endpoints") == ["tcp/5.6.7.8:7447"]
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:0"] and _get(config, "connect/timeout_ms") == 500

    # no flags: the command's default mode, scouting left on
    assert _get(ZenohOptions.from_args(_parse()).to_config(), "mode") == "peer"
    router = ZenohOptions.from_args(_parse(default_mode="router"))
    assert router.effective_mode == "router" and _get(router.to_config(), "mode") == "router"
    assert _get(router.to_config(), "scouting/multicast/enabled") is not False  # zenoh default: unset

    loop = ZenohOptions.loopback("tcp/127.0.0.1:7000")
    config = loop.to_config()
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:7000"]
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _get(config, "scouting/multicast/enabled") is False
    assert ZenohOptions.loopback("tcp/127.0.0.1:7000", "client").listen == ()


@pytest.mark.parametrize("bad", ["nocolon", "transport/unicast/max_links:[[", ":1"])
def test_bad_cfg_is_a_clear_error(bad):
    with pytest.raises(UsageError, match="--cfg"):
        ZenohOptions.from_args(_parse("--cfg", bad)).to_config()


def test_rejection_reasons_are_read_from_wire_errors():
    good = wire.encode_emg(wire.EmgChunk(0, 0.0, 2000.0, np.ones((4, 2), np.float32)))
    cases = {b"\xc1": "malformed", msgpack.packb([1]): "malformed", msgpack.packb({"v": 99, "k": "emg"}): "version",
             wire.encode_health(wire.Health("x", 0.0, 0.0, "ok", {}, {}, "")): "kind",
             msgpack.packb({**msgpack.unpackb(good), "fs": -1.0}): "invalid"}
    for payload, reason in cases.items():
        with pytest.raises(wire.WireError) as err:
            wire.decode_emg(payload)
        assert rejection_reason(str(err.value)) == reason, err.value
    with pytest.raises(wire.WireError) as err:
        wire.decode_emg(b"x" * (64 << 20))
    assert rejection_reason(str(err.value)) == "oversize"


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


def test_handler_bug_is_a_handler_error_and_bad_input_a_rejection_by_reason():
    """Real loopback Zenoh: malformed messages are rejections (by reason), a handler that raises is a handler
    error (never a rejection), a handler's ``Rejected`` is a rejection, a failed origin check too."""
    stats = StreamStats()
    got, times = [], []

    def on_message(rx):
        times.append(rx.t)
        if rx.msg.seq == 3:
            raise RuntimeError("handler bug")
        if rx.msg.seq == 4:
            raise Rejected("fs_changed")
        got.append(rx.msg.seq)

    def verify(rx):
        return None if rx.attachment == b"ok" else "unsigned"

    with Router() as router, open_test_session(router.endpoint) as pub, open_test_session(router.endpoint) as sub_s:
        sub = subscribe_decoded(sub_s, "t/emg", stats, on_message, stream="emg", decoder=wire.decode_emg)
        signed = sub_s.declare_subscriber("t/signed", Receiver(stats, None, stream="grasp",
                                                               decoder=wire.decode_emg, verify=verify))
        emg_pub, signed_pub = matched_publisher(pub, "t/emg"), matched_publisher(pub, "t/signed")
        good = [wire.encode_emg(wire.EmgChunk(i, i * 0.01, 2000.0, np.ones((20, 4), np.float32))) for i in range(6)]
        bad = {"malformed": [b"", b"\xc1", msgpack.packb([1, 2, 3]), good[0][:-3]],
               "version": [msgpack.packb({"v": 99, "k": "emg"})],
               "kind": [wire.encode_gaze(wire.GazeSamples(0, np.zeros(1), np.zeros((1, 2)), np.ones(1, bool)))],
               "invalid": [msgpack.packb({**msgpack.unpackb(good[0]), "fs": -1.0})]}
        t0 = time.monotonic()
        for payload in good[:2] + [p for ps in bad.values() for p in ps] + good[2:]:
            emg_pub.put(payload)
        signed_pub.put(good[0], attachment=b"ok")
        signed_pub.put(good[1])
        n_bad = sum(len(v) for v in bad.values())
        wait_for(lambda: stats.snapshot()["streams"].get("emg", {}).get("received", 0) == 6, 5, what="6 good")
        wait_for(lambda: stats.snapshot()["streams"]["emg"]["rejected"] == n_bad + 1, 5, what="rejections")
        wait_for(lambda: stats.snapshot()["streams"].get("grasp", {}).get("rejected", 0) == 1, 5, what="unsigned")
        sub.undeclare()
        signed.undeclare()
    snap = stats.snapshot()["streams"]
    emg = snap["emg"]
    assert got == [0, 1, 2, 5]
    assert emg["handler_errors"] == 1  # the bug, not counted as a rejected message
    assert emg["rejected_by"] == {**{reason: len(v) for reason, v in bad.items()}, "fs_changed": 1}
    assert emg["rejected"] == n_bad + 1
    assert snap["grasp"]["received"] == 1 and snap["grasp"]["rejected_by"] == {"origin.unsigned": 1}
    assert all(t0 <= t <= time.monotonic() for t in times) and times == sorted(times)  # stamped on receipt
    counters, _ = stats.health_fields()
    assert counters["handler_errors.emg"] == 1 and counters["rejected.emg"] == n_bad + 1
    assert counters["rejected_by.emg.malformed"] == 4 and counters["rejected_by.grasp.origin.unsigned"] == 1
    assert stats.totals() == {"rejected": n_bad + 2, "handler_errors": 1}


@pytest.mark.parametrize("argv, needle", [
    (["monitor", "--cfg", "nocolon"], "--cfg expects KEY:VALUE"),
    (["actuator", "--driver", "nocolon"], "MODULE:FACTORY"),
])
def test_options_are_checked_at_the_boundary(argv, needle):
    r = subprocess.run([sys.executable, "-m", "peers.cli", *argv], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert needle in r.stderr.strip().splitlines()[-1]


def test_fusion_options_from_its_flags():
    from peers.fusion import FusionOptions
    from peers.fusion import add_arguments as fusion_arguments

    parser = argparse.ArgumentParser()
    fusion_arguments(parser)
    options = FusionOptions.from_args(parser.parse_args(
        ["--model", "m.npz", "--user", "bob", "--max-wait-ms", "30", "--stale-ms", "400", "--vote-k", "5",
         "--no-clock-sync", "--frames", "stream", "--model-watch", "--latency-log", "lat.npy"]))
    assert options.keys.grasp == "gazegrasp/bob/fusion/grasp" and options.model_path == "m.npz"
    assert options.pipeline.max_wait_s == pytest.approx(0.03) and options.pipeline.stale_after_s == pytest.approx(0.4)
    assert options.pipeline.vote.k == 5 and options.frames == "stream" and options.model_watch
    assert not options.clock_sync and options.vision and options.latency_log and options.sign_key is None
    with pytest.raises(UsageError, match="--vote-k"):
        FusionOptions.from_args(parser.parse_args(["--model", "m.npz", "--vote-k", "0"]))
