"""Drift of a synthetic subject between and within sessions: electrode shift, posture gains, fatigue.

The paper's motivation (and issue "Days, postures and moved electrodes"): EMG changes when the band is put on
again, when the arm moves to another posture and when the muscles tire. One :class:`Drift` describes one
session relative to the subject's anatomy (:func:`sim_sources.synthetic_emg.subject_emg`); with every field 0 the
session is the generator's plain output, bit for bit (tested).

- ``shift_deg``: rotation of the electrode ring around the forearm, degrees (a band put on again lands within
  about a quarter of the 45 deg electrode spacing; CIIL ElectrodeShift moves the Myo by ~1 electrode).
- ``contact_sigma``: per-channel contact gain change of the new donning, log-normal sigma (skin, gel, pressure).
- ``posture_sigma``: per-channel gain change in the standing posture only, log-normal sigma, on top of the
  generator's own standing mixing (limb position changes the muscles' geometry under the electrodes).
- ``fatigue``: within-session muscle fatigue reached at the end of the session, 0..1: amplitude grows to
  ``1 + fatigue x amp_gain`` and a share ``fatigue`` of the carrier is replaced by one whose spectrum is shifted
  down by ``freq_shift`` (the median frequency of a tiring muscle falls, its RMS rises: De Luca 1984), linearly
  in time from the session's start.

:func:`session_drifts` draws the drifts of N sessions of one subject from a seed: session 1 is the reference
(no drift, fatigue included if asked), every later session a new donning with a random shift of magnitude in
[0.5, 1] x ``shift_deg`` and random sign, its own contact and posture gains.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class Drift:
    """One session's drift (module docstring); every field 0: no drift."""

    shift_deg: float = 0.0
    contact_sigma: float = 0.0
    posture_sigma: float = 0.0
    fatigue: float = 0.0
    amp_gain: float = 0.5  # amplitude at full fatigue: 1 + fatigue x amp_gain
    freq_shift: float = 0.7  # the fatigued carrier's band edges, x the fresh one's
    seed: int = 0  # the contact and posture gains' draw

    def __post_init__(self) -> None:
        for name in ("contact_sigma", "posture_sigma", "amp_gain"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"drift {name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.fatigue <= 1.0:
            raise ValueError(f"drift fatigue must be in 0..1, got {self.fatigue}")
        if not 0.2 <= self.freq_shift <= 1.0:
            raise ValueError(f"drift freq_shift must be in 0.2..1, got {self.freq_shift}")
        if not math.isfinite(self.shift_deg):
            raise ValueError(f"drift shift_deg must be finite, got {self.shift_deg}")

    @property
    def none(self) -> bool:
        return self.shift_deg == 0 and self.contact_sigma == 0 and self.posture_sigma == 0 and self.fatigue == 0

    def channel_gains(self, n_channels: int) -> tuple[np.ndarray, np.ndarray]:
        """((C,) contact gains of every posture, (C,) extra gains of the standing posture), dimensionless."""
        rng = np.random.default_rng([int(self.seed) & 0xFFFFFFFF, 0xD21F7])
        contact = rng.lognormal(0.0, self.contact_sigma, n_channels) if self.contact_sigma else np.ones(n_channels)
        posture = rng.lognormal(0.0, self.posture_sigma, n_channels) if self.posture_sigma else np.ones(n_channels)
        return contact, posture

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


#: ``--drift`` keys -> Drift fields
DRIFT_KEYS = {"shift": "shift_deg", "contact": "contact_sigma", "posture": "posture_sigma", "fatigue": "fatigue",
              "amp_gain": "amp_gain", "freq_shift": "freq_shift"}


def parse_drift(text: str) -> Drift:
    """``"shift=15,contact=0.15,posture=0.1,fatigue=0.3"`` -> :class:`Drift` (ValueError naming a bad key)."""
    values: dict[str, float] = {}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        key, sep, value = part.partition("=")
        if not sep or key.strip() not in DRIFT_KEYS:
            raise ValueError(f"drift {part!r}: expected KEY=VALUE with KEY one of {', '.join(DRIFT_KEYS)}")
        try:
            values[DRIFT_KEYS[key.strip()]] = float(value)
        except ValueError:
            raise ValueError(f"drift {part!r}: {value!r} is not a number") from None
    return Drift(**values)


def session_drifts(spec: Drift, n_sessions: int, seed: int) -> list[Drift]:
    """The drifts of sessions 1..N of one subject (module docstring): session 1 keeps only the fatigue."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x5E55])
    out = [Drift(fatigue=spec.fatigue, amp_gain=spec.amp_gain, freq_shift=spec.freq_shift)]
    for k in range(2, n_sessions + 1):
        magnitude = rng.uniform(0.5, 1.0) * spec.shift_deg
        sign = 1.0 if rng.random() < 0.5 else -1.0
        out.append(replace(spec, shift_deg=float(sign * magnitude), seed=int(seed) * 1000 + k))
    return out


def fatigue_profile(t: np.ndarray, duration_s: float, drift: Drift) -> np.ndarray:
    """(n,) fatigue share at times ``t`` (s from the session start): ``fatigue x t / duration``, 0..fatigue."""
    if drift.fatigue == 0 or duration_s <= 0:
        return np.zeros(len(t))
    return drift.fatigue * np.clip(np.asarray(t, np.float64) / duration_s, 0.0, 1.0)
