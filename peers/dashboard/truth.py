"""The true grasp beside the commands, when the source is a labelled replay (``gazegrasp dashboard --truth``).

Read from the replayed recording's own files by the dashboard, never sent to the control path. A command's
``source_t["emg"]`` is the armband device time of the EMG it answers; the replay maps device time to
recording time either through a replay plan (``gazegrasp demo``'s ``plan.json``: segments back to back) or as
``device = recording + clock_offset`` (``gazegrasp armband --data DIR --clock-offset S``). The label is the
recording's ground truth (synthetic recordings: true EMG activity) at that recording time; -1 outside it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from peers.runtime.errors import UsageError
from sim_sources.replay_plan import ReplayPlan


class TruthLabels:
    def __init__(self, emg_t: np.ndarray, grasp: np.ndarray, to_recording) -> None:
        self.emg_t, self.grasp, self.to_recording = np.asarray(emg_t, np.float64), np.asarray(grasp), to_recording

    @staticmethod
    def load(path: str, clock_offset_s: float = 0.0) -> TruthLabels:
        """``path``: a replay plan ``.json`` or a recording directory/file (UsageError if unreadable)."""
        # on first use only: the dashboard starts without the recording readers
        # imported here, not at the top: keeps start-up fast
        from sim_sources import load_recording
        from sim_sources.synthetic import truth_labels

        try:
            if str(path).endswith(".json"):
                plan = ReplayPlan.load(path)
                rec = load_recording(plan.recording, subject=plan.subject)

                def to_recording(d):
                    return plan.to_recording_time(np.asarray(d, np.float64) - clock_offset_s)
            else:
                rec = load_recording(Path(path))

                def to_recording(d):
                    return np.atleast_1d(np.asarray(d, np.float64) - clock_offset_s)
        except (OSError, ValueError, KeyError) as exc:
            raise UsageError(f"--truth {path}: {exc}") from None
        return TruthLabels(rec.emg_t, np.asarray(truth_labels(rec).best_grasp), to_recording)

    def at(self, device_t: float) -> int:
        """True grasp id at armband device time ``device_t`` (s); -1 outside the recording/plan."""
        r = float(self.to_recording(device_t)[0])
        if not np.isfinite(r) or r < self.emg_t[0] or r > self.emg_t[-1]:
            return -1
        i = int(np.clip(np.searchsorted(self.emg_t, r), 0, len(self.emg_t) - 1))
        return int(self.grasp[i])
