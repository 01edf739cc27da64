"""The onset detector's settings (:class:`OnsetParams`), shared by :mod:`edge.onsets` (the detector and its
offline twin) and :mod:`edge.onset_rules` (the rest-referenced rules): in a module of their own so neither
imports the other for them. The rules themselves are documented in :mod:`edge.onsets`.
"""

from __future__ import annotations

from dataclasses import dataclass

#: the rules compared with a rest reference (:mod:`edge.onset_rules`)
REFERENCED_RULES = ("rest", "hodges", "tkeo")
RULES = ("rest", "paper", "gated", "hodges", "tkeo")


@dataclass(frozen=True)
class OnsetParams:
    """Onset detection settings (the paper's, plus the relative-width gate): windows in seconds, ``eta`` in
    standard deviations, ``step_s`` the tick at which AvgRmsEmg and the Bollinger score are evaluated."""

    rms_s: float = 0.3
    boll_s: float = 0.3
    eta: float = 2.0
    step_s: float = 0.01
    min_relative_std: float = 0.05  # relative-width gate of rule "gated": see the module docstring
    rule: str = "rest"  # one of RULES (docs/onsets.md); "paper" is the paper's rule exactly
    # referenced rules (edge.onset_rules): conditioning and envelope
    highpass_hz: float = 20.0  # causal high-pass before the envelope (0: none)
    env_s: float = 0.1  # rule "rest": AvgRmsEmg window, s
    lowpass_hz: float = 50.0  # "hodges"/"tkeo": low-pass of the rectified signal, Hz
    window_s: float = 0.025  # "hodges"/"tkeo": the mean over this window is compared with the threshold, s
    h: float = 3.0  # threshold = rest mean + h x rest SD ("rest": also at least on_ratio x rest mean)
    on_ratio: float = 2.0  # "rest": onset threshold >= this x rest level
    off_ratio: float = 1.5  # "rest": release below this x rest level (hysteresis)
    min_on_s: float = 0.03  # "rest": above the onset threshold this long before the onset is declared, s
    min_off_s: float = 0.2  # "rest": below the release threshold this long before the onset ends, s
    floor_s: float = 10.0  # "rest": the rest level is at least the envelope's minimum over this window, s (0: off)
    max_low_s: float = 2.0  # "rest": an onset also ends after this long below the onset threshold, s (0: never)
    trigger_s: float = 0.5  # "rest": the onset is active (fixation search) at most this long from its start, s
    track_s: float = 60.0  # "rest": time constant of the slow rest-level tracking, s (0: no tracking)
    init_s: float = 1.5  # without a calibration reference: the stream's first init_s is taken as rest, s
    settle_s: float = 0.3  # referenced rules: no onset (nor learning) this long after a (re)start, s

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"unknown onset rule {self.rule!r}; choose one of {', '.join(RULES)}")
        if self.rule == "rest" and not 1.0 <= self.off_ratio <= self.on_ratio:
            raise ValueError(f"need 1 <= off_ratio <= on_ratio, got {self.off_ratio}, {self.on_ratio}")
        if not self.trigger_s >= 0:
            raise ValueError(f"trigger_s must be >= 0 (0: the whole contraction), got {self.trigger_s}")

    @property
    def referenced(self) -> bool:
        """True for the rules that compare with a rest reference (edge.onset_rules)."""
        return self.rule in REFERENCED_RULES

    @property
    def gate(self) -> float:
        """The relative-width gate in force (0 for the paper's rule)."""
        return self.min_relative_std if self.rule == "gated" else 0.0

    def rms_len(self, fs: float) -> int:
        return max(int(round(self.rms_s * fs)), 1)

    def boll_len(self) -> int:
        return max(int(round(self.boll_s / self.step_s)), 2)
