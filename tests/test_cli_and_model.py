import subprocess
import sys

import numpy as np
import pytest

from edge.recording import Labels, Recording, RecordingError, frame_index_at
from edge.taxonomy import GRASPS, OBJECTS, protocol_tasks
from peers.cli import COMMANDS, main


def test_protocol_table_matches_paper():
    tasks = protocol_tasks()
    static = [t for t in tasks if t.dynamic == 0]
    functional = [t for t in tasks if t.dynamic == 1]
    assert len(static) == 60 and len(functional) == 15
    assert {t.grasp for t in tasks} == set(range(1, len(GRASPS)))
    assert len(OBJECTS) == 20 and OBJECTS[0] == "none"
    for grasp in range(1, 11):
        objects = {t.object for t in static if t.grasp == grasp}
        assert len(objects) == 3


def test_recording_rejects_inconsistent_shapes():
    emg = np.zeros((10, 12), np.float32)
    t = np.arange(10) / 2000.0
    gaze_t = np.arange(3) / 100.0
    with pytest.raises(RecordingError, match="emg_t"):
        Recording("S1", emg, t[:5], 2000.0, gaze_t, np.zeros((3, 2), np.float32), np.ones(3, bool))
    with pytest.raises(RecordingError, match="gaze"):
        Recording("S1", emg, t, 2000.0, gaze_t, np.zeros((2, 2), np.float32), np.ones(3, bool))
    z = np.zeros(9, np.int16)
    with pytest.raises(RecordingError, match="labels"):
        Recording("S1", emg, t, 2000.0, gaze_t, np.zeros((3, 2), np.float32), np.ones(3, bool),
                  labels=Labels(z, z, z, z, z))


def test_frame_index_is_causal():
    times = np.array([0.0, 0.04, 0.08])
    assert frame_index_at(times, 0.039) == 0
    assert frame_index_at(times, 0.04) == 1
    assert frame_index_at(times, 10.0) == 2
    assert frame_index_at(times, -1.0) == 0


def test_cli_lists_commands_and_rejects_unknown(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out
    assert main(["no-such-command"]) == 2


def test_console_script_runs_as_a_process():
    proc = subprocess.run([sys.executable, "-m", "peers.cli", "--help"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and "demo" in proc.stdout
