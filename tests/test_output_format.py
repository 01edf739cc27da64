"""Output for people: formatted summary lines (no Python dicts, no 15-digit floats), and every figure made
from synthetic data says so while a real recording's figures never do."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest


def note_pixels(png) -> int:
    """Non-white pixels in the bottom-right corner, where ``mark_synthetic`` writes its note."""
    import matplotlib.image as mpimg

    img = mpimg.imread(str(png))[..., :3]
    corner = img[-16:, -110:]
    return int((corner.min(axis=2) < 0.9).sum())


def tiny_report(synthetic: bool) -> dict:
    clf = {"accuracy": 0.9, "normalized_error": [0.2, 0.1, 0.05, 0.1], "mer": {"1": 2.0, "25": 0.5},
           "delay_s": {"1": 0.2, "25": 0.4}}
    split = {"classifiers": {c: {"mer": clf["mer"], "delay_s": clf["delay_s"]} for c in ("EMG", "EMG+CNN")}}
    subject = {"classifiers": {c: dict(clf) for c in ("Baseline", "CNN", "EMG", "EMG+CNN")},
               "chosen": {"EMG+CNN": {"w_emg": 0.6}}, "normalized_error_centers": [-0.75, -0.25, 0.25, 0.75],
               "splits": [split, split]}
    return {"synthetic": synthetic, "subjects": {"S001": subject}}


@pytest.mark.parametrize("synthetic", [True, False])
def test_report_figures_say_synthetic_data_only_when_it_is(tmp_path, synthetic):
    from peers.evaluation.plots import write_figures

    written = write_figures(tiny_report(synthetic), tmp_path)
    assert {p.name for p in written} >= {"accuracy.png", "weights.png", "mer_delay.png", "mer_delay_k.png"}
    for png in written:
        assert (note_pixels(png) > 20) == synthetic, png.name


def test_show_fixation_marks_synthetic_recordings_and_legends_the_true_mask(small_recording, tmp_path):
    from peers.commands.show_fixation import render

    t = float(np.mean([row[:2] for row in np.asarray(small_recording.truth.fixations) if row[2] > 0][0]))
    info = render(small_recording, t, str(tmp_path / "synthetic.png"))
    assert info["iou"] is not None
    real = dataclasses.replace(small_recording, meta={k: v for k, v in small_recording.meta.items()
                                                      if k != "generator"})
    render(real, t, str(tmp_path / "real.png"))
    assert note_pixels(tmp_path / "synthetic.png") > 20
    assert note_pixels(tmp_path / "real.png") == 0

    import matplotlib.pyplot as plt

    seen = []
    original = plt.Figure.savefig

    def spy(fig, *a, **k):
        seen.extend(t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts())
        return original(fig, *a, **k)

    plt.Figure.savefig = spy
    try:
        render(small_recording, t, str(tmp_path / "again.png"))
    finally:
        plt.Figure.savefig = original
    assert "true object mask" in seen


def demo_summary() -> dict:
    return {"accuracy": 0.91234567891234, "accuracy_emg_only": 0.8812345678, "baseline_accuracy": 0.45123456,
            "latency_ms_p50": 12.3456789123, "latency_ms_p99": 40.987654321, "tick_to_command_ms_p50": 0.3333333,
            "tick_to_command_ms_p99": 1.2345678, "fixations": 12, "fixations_on_target": 9, "commands": 3000,
            "commands_with_cnn": 1200, "commands_safe": 3, "lost_commands": 0, "rejected": 2,
            "rejected_by": {"emg.late": 2, "gaze.stale": 0}, "malformed": 0, "handler_errors": 0,
            "dropped_before_clock_sync": {"emg": 4}, "replayed_s": 31.200000001,
            "timings_s": {"subject_s": 0.01234567, "train_s": 65.4321987654, "live_s": 33.3333333333},
            "glasses_killed_at_s": 10.00001, "commands_after_kill": 2000, "cues_after_kill": ["emg"],
            "command_gap_ms_at_kill": 20.123456789, "clean": True,
            "exit_codes": {"armband": 0, "glasses": -9, "fusion": 0}}


def test_demo_summary_is_formatted_lines(capsys):
    from peers.commands.demo import _print_summary

    _print_summary(demo_summary())
    out = capsys.readouterr().out
    assert "{" not in out and "[" not in out and "'" not in out, out
    assert not re.search(r"\d\.\d{4,}", out), out
    assert "91.2 %" in out and "train 65.4 s" in out and "emg.late 2" in out and "glasses -9" in out
    assert "gaze.stale" not in out  # zero counts are not listed
