"""Soak (marker ``soak``): an accelerated replay through the secure profile loses no EMG and does not grow.

    python3 -m pytest -m soak tests/test_faults_soak.py -s     # 0.1 h at 30x twice: 1x messages; with fusion (~1-2 min)
    python3 benchmarks/soak.py --hours 8 --speed 30 --record --json   # the day-long session, with figures
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SOAK = Path(__file__).resolve().parents[1] / "benchmarks" / "soak.py"


def _soak_module():
    spec = importlib.util.spec_from_file_location("gazegrasp_soak", SOAK)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.soak
def test_accelerated_soak_secure_profile_loses_no_emg():
    soak = _soak_module()
    args = soak.argparse.Namespace(hours=0.1, speed=30.0, chunk_ms=10.0, bins=4, memory_interval=1.0, record=True,
                                   plain=False, keep=False, json=True, fusion=False, device_rate=False)
    _check(soak.run(args))


@pytest.mark.soak
def test_accelerated_soak_with_fusion_loses_no_emg_and_fusion_takes_every_sample():
    """With the dashboard-less fusion peer at 30x (device message rates: 300 ms EMG chunks, 30 gaze samples per
    message): nothing lost anywhere, the fusion peer accepted every EMG sample and published a command per 10 ms
    tick."""
    soak = _soak_module()
    args = soak.argparse.Namespace(hours=0.1, speed=30.0, chunk_ms=10.0, bins=3, memory_interval=1.0, record=True,
                                   plain=False, keep=False, json=True, fusion=True, device_rate=True)
    result = _check(soak.run(args))
    emg, fusion = result["streams"]["emg"], result["counters"]["fusion"]
    assert emg["fusion_accepted_samples"] == emg["recording_samples"], fusion
    assert emg["fusion_dropped_unsynced"] == {} and emg["fusion_rejected"] == {}, fusion
    # one command per 10 ms tick once the first mDWT window is full (safe commands come on top of them)
    assert fusion["commands"] - fusion["counters"]["safe_commands"] >= emg["recording_samples"] // 20 - 50, fusion
    assert set(result["cpu"]) >= {"fusion", "armband", "glasses", "recorder", "monitor"}
    bins = result["streams"]["fusion_tick_to_command"]["bins"]
    assert bins and all(b["p99_ms"] >= b["p50_ms"] > 0 for b in bins)
    # the fusion peer keeps up with the EMG, so gaze finds its EMG: the peer that fell behind rejected 98 % of it
    # as unaligned (the bound leaves room for a loaded machine's late gaze messages)
    alignment = result["streams"]["fusion_gaze_alignment"]
    gaze_total = result["streams"]["gaze"]["recording_samples"]
    assert alignment and sum(b["gaze_rejected"] for b in alignment) < 0.2 * gaze_total, alignment


def _check(result: dict) -> dict:
    emg, gaze = result["streams"]["emg"], result["streams"]["gaze"]
    assert result["emg_equal"] and result["emg_lost"] == 0
    assert result["counters"]["recorder"].get("overflow", 0) == 0  # back-pressure, never a dropped message
    assert emg["received_samples"] == emg["recording_samples"] == emg["recorded_samples"]
    assert emg["seq_gaps"] == 0 and result["rejected_here"] == 0
    assert gaze["received_samples"] == gaze["recording_samples"]
    # no process grows without bound: well under 100 MB per recording hour after warm-up (the subscriber here
    # keeps every arrival row and is excluded), or, in a run of minutes, less than the recorder's bounded queue
    # filling up under back-pressure (2000 messages, ~10 MB with their Python objects)
    for name, m in result["memory"].items():
        if name != "soak_observer":
            assert m["growth_mb_per_recording_hour"] < 100 or m["growth_mb"] < 16, (name, m)
    return result
