import json

import numpy as np
import pytest

from edge.fixation_quality import score_fixations
from edge.fixations import Fixation
from peers.cli import main as cli_main


def _fix(i: int, t: float, x: float, y: float) -> Fixation:
    return Fixation(i, t, t, 0.0, x, y, 0.001, 1, 0.01, 1.0)


def test_score_with_masks_and_true_fixations(small_recording):
    rec = small_recording
    moves = rec.truth.movements
    fixes = []
    for k, m in enumerate(moves):
        t = m.fixation_start + 0.1  # inside the first true fixation on the target, before onset + 0.5 s
        g = int(np.searchsorted(rec.gaze_t, t))
        while not rec.gaze_valid[g]:
            g += 1
        fixes.append(_fix(2 * k + 1, float(rec.gaze_t[g]), *map(float, rec.gaze_xy[g])))
        fixes.append(_fix(2 * k + 2, m.emg_onset + 0.2, 0.001, 0.001))  # a corner: on no object
    q = score_fixations(rec, fixes)
    assert q["target_method"] == "mask" and q["movements"] == len(moves)
    assert q["hit_rate"] >= 0.9
    assert q["false"] >= len(moves)  # every corner fixation is false
    assert q["false_per_min"] == pytest.approx(q["false"] / (rec.duration_s / 60))
    assert -1800 < q["timing_error_ms_median"] < -500  # the eye leads the hand by >= 0.5 s
    # without video the true fixations decide
    from dataclasses import replace
    q2 = score_fixations(replace(rec, video=None), fixes)
    assert q2["target_method"] == "true-fixation" and q2["hit_rate"] == 1.0
    # a fixation after onset + 0.5 s does not count
    late = [_fix(i + 1, m.emg_onset + 0.6, fixes[2 * i].x, fixes[2 * i].y) for i, m in enumerate(moves)]
    assert score_fixations(replace(rec, video=None), late)["hit_rate"] < 0.2


def test_fixations_command_json_and_plot(small_recording_dir, tmp_path, capsys):
    png = tmp_path / "fix.png"
    assert cli_main(["fixations", "--data", str(small_recording_dir), "--json", "--offline", "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["subject"] == "S001" and out["fixations"]
    f = out["fixations"][0]
    assert {"id", "t", "start", "duration", "x", "y", "dispersion", "onset_id"} <= set(f)
    q = out["quality"]
    for key in ("movements", "hit_rate", "false_per_min", "timing_error_ms_median", "relabel_error_ms_median",
                "relabel_error_ms_p90"):
        assert key in q
    assert q["movements"] == 16 and q["hit_rate"] >= 0.75
    assert 0 < q["relabel_error_ms_median"] < 300
    assert png.stat().st_size > 10_000


def test_fixations_command_errors(tmp_path, capsys):
    assert cli_main(["fixations", "--data", str(tmp_path / "missing")]) == 2
    assert "fixations" in capsys.readouterr().err
