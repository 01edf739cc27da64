"""End to end over real processes: ``gazegrasp demo`` on a tiny synthetic subject (2 tasks, held-out repetition,
real-time replay), glasses killed mid-run.

Router, fusion, actuator, armband and glasses run as separate processes on loopback (explicit tcp/127.0.0.1
endpoints, multicast scouting off); the demo's own session observes what the actuator receives.
"""

from __future__ import annotations

import json
import subprocess
import sys


def test_demo_live_commands_track_truth_and_survive_losing_the_glasses(tmp_path):
    cmd = [sys.executable, "-m", "peers.cli", "demo", "--cache", str(tmp_path), "--tasks", "0", "3",
           "--duration", "16", "--kill-glasses-at", "10", "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-4000:]
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    # commands reached the actuator side every 10 ms, none lost, the actuator moved the hand
    assert s["commands"] >= 0.8 * 16 * 100 * 0.9, s
    assert s["lost_commands"] == 0 and s["malformed"] == 0
    assert s["postures"] >= 2
    # they follow the true grasp, well above always-rest
    assert s["accuracy"] >= s["baseline_accuracy"] + 0.2, s
    assert s["accuracy_emg_only"] >= s["baseline_accuracy"] + 0.2, s
    # fixations were detected on the objects about to be grasped, and their CNN feature was used
    assert s["fixations"] >= 1 and s["fixations_on_target"] >= 0.5 * s["fixations"], s
    assert s["commands_with_cnn"] > 0, s
    # glasses killed at 10 s: commands go on (no gap beyond the bounded wait), EMG-only
    assert s["commands_after_kill"] >= 300, s
    assert s["cues_after_kill"] == ["emg"], s
    assert s["command_gap_ms_at_kill"] < 300, s  # bounded wait (50 ms) + scheduling on a loaded machine
    assert s["exit_codes"]["fusion"] == 0 and s["exit_codes"]["actuator"] == 0
    for key in ("accuracy", "accuracy_emg_only", "baseline_accuracy", "latency_ms_p50", "latency_ms_p99",
                "fixations", "commands", "rejected"):
        assert key in s
