import json
import subprocess
import sys

import numpy as np

from peers.cli import main


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "peers.cli", *args], capture_output=True, text=True, timeout=120)


def test_inspect_json_on_recording_dir(small_recording, small_recording_dir, capsys):
    assert main(["inspect", "--data", str(small_recording_dir), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["subject"] == "S001" and info["emg_fs"] == 2000.0 and info["emg_channels"] == 12
    assert abs(info["duration_s"] - small_recording.duration_s) < 1e-6
    assert abs(info["gaze_fs"] - 100.0) < 1.0
    assert info["video_fps"] == 25.0 and info["video_size"] == [1920, 1080]
    assert info["movements"] == 16 and info["repetitions"] == [1, 2, 3, 4]
    counts = np.bincount(small_recording.labels.grasp)
    assert info["grasps"] == {str(i): int(c) for i, c in enumerate(counts) if c}
    assert set(info["grasps"]) == {"0", "1", "4", "5", "7"}


def test_synth_then_inspect_mds1_and_text(tmp_path, capsys):
    out = _cli("synth", "--out", str(tmp_path / "data"), "--n-subjects", "2", "--seed", "3", "--tasks", "4",
               "--repetitions", "1", "--emg-fs", "1926", "--json")
    assert out.returncode == 0, out.stderr
    made = json.loads(out.stdout)
    assert [s["subject"] for s in made["subjects"]] == ["S001", "S002"]
    assert main(["inspect", "--data", str(tmp_path / "data"), "--subject", "S002"]) == 0
    text = capsys.readouterr().out
    assert "S002" in text and "1926.000 Hz" in text and "lateral" in text and "medium_wrap" not in text

    from sim_sources import load_recording
    from sim_sources.mds1 import export_mds1

    export_mds1(load_recording(tmp_path / "data", "S001"), tmp_path / "S024_ex1.mat", columns=list(range(11)))
    assert main(["inspect", "--data", str(tmp_path / "S024_ex1.mat"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["subject"] == "S024" and info["emg_channels"] == 11 and info["format"] == "mds1"
    assert info["video_size"] is None and info["movements"] == 1 and abs(info["emg_fs"] - 1926.0) < 1e-6


def test_errors_are_reported_not_raised(tmp_path, capsys):
    assert main(["inspect", "--data", str(tmp_path / "missing")]) == 1
    assert "no such file" in capsys.readouterr().err
    assert main(["synth", "--out", str(tmp_path), "--tasks", "99"]) == 2
    assert "0..74" in capsys.readouterr().err
