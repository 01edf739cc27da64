"""EMG model of the synthetic subject: forearm muscles, grasp patterns, electrode mixing, artefacts, powerline.

The physiological justification of every parameter is in :mod:`sim_sources.synthetic` (its docstring) and
the values in :class:`sim_sources.synthetic.Physiology`. Units: seconds, volts, degrees, Hz.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import signal

from edge.taxonomy import FUNCTIONAL, GRASPS, OBJECTS, STANDING, grasp_id
from sim_sources.synthetic_drift import Drift, fatigue_profile
from sim_sources.synthetic_plan import MovementPlan, Physiology

ENV_FS = 100.0  # rate of the muscle activation envelopes, Hz
_CHUNK = 1 << 16

# ---------------------------------------------------------------------------------------------------------------
# Physiology tables

MUSCLES: tuple[tuple[str, float, float, float, float], ...] = (
    # name, angle around the forearm (deg; 0 dorsal, 90 ulnar, 180 volar, 270 radial), position along the arm
    # (0 = upper electrode ring, 1 = lower ring), angular spread (deg), depth gain
    ("FDS", 170.0, 0.45, 40.0, 1.0),
    ("FDP", 140.0, 0.55, 55.0, 0.6),
    ("FPL", 215.0, 0.85, 40.0, 0.7),
    ("EDC", 0.0, 0.40, 38.0, 1.0),
    ("APL_EPB_EPL", 300.0, 0.85, 40.0, 0.8),
    ("EIP_EDM", 40.0, 0.85, 35.0, 0.7),
    ("FCR", 210.0, 0.15, 32.0, 1.0),
    ("FCU", 120.0, 0.25, 32.0, 1.0),
    ("ECR", 285.0, 0.10, 35.0, 1.0),
    ("ECU", 65.0, 0.30, 32.0, 1.0),
    ("PT_BR", 245.0, 0.00, 40.0, 0.9),
    ("SUP", 330.0, 0.05, 45.0, 0.6),
)
_M = {name: i for i, (name, *_rest) in enumerate(MUSCLES)}

#: activation (0..1) per muscle, in MUSCLES order: FDS FDP FPL EDC thumbExt EIP FCR FCU ECR ECU PT_BR SUP
GRASP_PATTERNS: dict[str, tuple[float, ...]] = {
    "medium_wrap":            (.80, .85, .50, .30, .20, .10, .40, .50, .50, .40, .20, .10),
    "power_sphere":           (.72, .76, .46, .38, .30, .15, .36, .45, .50, .45, .20, .12),
    "precision_disk":         (.50, .45, .50, .35, .35, .20, .30, .30, .40, .35, .15, .10),
    "tripod":                 (.50, .35, .60, .22, .25, .15, .25, .25, .35, .25, .12, .08),
    "prismatic_pinch":        (.46, .30, .56, .22, .22, .24, .22, .22, .33, .25, .12, .08),
    "lateral":                (.30, .30, .80, .25, .30, .10, .30, .25, .40, .30, .15, .10),
    "adducted_thumb":         (.60, .60, .25, .28, .50, .10, .30, .35, .40, .30, .20, .10),
    "index_finger_extension": (.55, .55, .35, .35, .20, .70, .25, .30, .40, .30, .15, .10),
    "parallel_extension":     (.30, .15, .40, .50, .30, .30, .25, .20, .45, .30, .15, .10),
    "prismatic_four_fingers": (.40, .24, .45, .45, .26, .30, .25, .20, .42, .30, .15, .10),
}
#: hand opening (pre-shaping before contact, release after the hold), scaled by the grasp's aperture
OPENING_PATTERN = (.05, .05, .05, .50, .40, .30, .05, .05, .20, .10, .05, .05)
APERTURE = {"medium_wrap": 1.0, "power_sphere": 1.0, "precision_disk": 1.0, "tripod": 0.7,
            "parallel_extension": 0.7, "prismatic_four_fingers": 0.7, "lateral": 0.5, "prismatic_pinch": 0.5,
            "adducted_thumb": 0.5, "index_finger_extension": 0.5}
#: grip force needed by each object (weight, friction, resistance)
OBJECT_FORCE = {"bottle": 1.15, "can": 1.0, "door_handle": 1.1, "cup": 0.9, "key": 0.7, "pencil_case": 0.8,
                "jacket": 0.8, "plate": 0.9, "book": 1.1, "drawer": 1.0, "ball": 0.9, "light_bulb": 0.7,
                "jam_jar": 1.1, "clothespin": 1.0, "remote_control": 0.75, "knife": 0.8, "fork": 0.75,
                "screwdriver": 0.9, "wrench": 1.0}


@dataclass(frozen=True)
class FunctionalMotion:
    """Crosstalk of a functional task: agonist/antagonist activation alternating at ``freq`` Hz during the hold."""

    agonist: dict[str, float]
    antagonist: dict[str, float]
    freq: float
    grasp_modulation: float  # depth of grasp force modulation (squeeze/press), 0..1


FUNCTIONAL_MOTIONS: dict[tuple[str, str], FunctionalMotion] = {
    ("medium_wrap", "can"): FunctionalMotion({"PT_BR": .5, "FCR": .25, "ECR": .2}, {"SUP": .2, "ECU": .15}, .25, .2),
    ("medium_wrap", "door_handle"): FunctionalMotion({"PT_BR": .5, "FCU": .2}, {"SUP": .45, "ECR": .2}, .5, .15),
    ("lateral", "key"): FunctionalMotion({"SUP": .45}, {"PT_BR": .45}, .8, .2),
    ("lateral", "jacket"): FunctionalMotion({"ECR": .3, "PT_BR": .3}, {"FCU": .3, "ECU": .2}, .4, .25),
    ("parallel_extension", "plate"): FunctionalMotion({"ECR": .4, "ECU": .35, "PT_BR": .3}, {"FCU": .2, "FCR": .2},
                                                      .25, .15),
    ("tripod", "bottle"): FunctionalMotion({"SUP": .45, "FPL": .2}, {"PT_BR": .4}, 1.2, .3),
    ("tripod", "drawer"): FunctionalMotion({"PT_BR": .45, "ECR": .3}, {"FCU": .25, "FCR": .25}, .5, .15),
    ("power_sphere", "ball"): FunctionalMotion({"ECU": .35, "FCU": .35}, {"ECR": .35, "FCR": .35}, .3, .1),
    ("precision_disk", "jam_jar"): FunctionalMotion({"SUP": .45}, {"PT_BR": .45}, 1.0, .3),
    ("precision_disk", "light_bulb"): FunctionalMotion({"SUP": .4}, {"PT_BR": .4}, 1.2, .3),
    ("prismatic_pinch", "clothespin"): FunctionalMotion({"FPL": .3, "FDS": .2}, {"EDC": .1}, 1.0, .6),
    ("index_finger_extension", "remote_control"): FunctionalMotion({"FDS": .3, "FDP": .2}, {"EDC": .15}, 1.5, .5),
    ("index_finger_extension", "knife"): FunctionalMotion({"PT_BR": .35, "ECR": .3, "FCR": .2},
                                                          {"ECU": .3, "FCU": .25}, 1.3, .2),
    ("adducted_thumb", "screwdriver"): FunctionalMotion({"SUP": .5}, {"PT_BR": .45}, 1.0, .25),
    ("prismatic_four_fingers", "fork"): FunctionalMotion({"ECU": .3, "FCU": .3}, {"ECR": .3, "FCR": .3}, .3, .1),
}



# ---------------------------------------------------------------------------------------------------------------
# EMG


@dataclass
class SubjectEMG:
    mixing: np.ndarray  # (2, C, M) seated / standing electrode gains (dimensionless)
    patterns: dict[int, np.ndarray]  # grasp id -> (M,)
    noise_floor: np.ndarray  # (C,) V RMS pre-filter white noise
    line_amp: np.ndarray  # (C,) V
    line_phase: np.ndarray  # (C,)
    line_hz: float
    line_mod: tuple[float, float]  # slow modulation freq, phase


def subject_emg(rng: np.random.Generator, phys: Physiology, fs: float, n_channels: int,
                drift: Drift | None = None) -> SubjectEMG:
    """The subject's anatomy and electrodes; ``drift`` (:mod:`sim_sources.synthetic_drift`) rotates the ring and
    changes contact / standing gains of this session without drawing from ``rng`` (the anatomy stays the same)."""
    n_m = len(MUSCLES)
    ring = rng.normal(0.0, phys.ring_rotation_sd) + (drift.shift_deg if drift is not None else 0.0)
    e_angle = np.r_[np.arange(8) * 45.0, np.arange(4) * 90.0 + 45.0][:n_channels] + ring
    e_z = np.r_[np.zeros(8), np.ones(4)][:n_channels]
    m_angle = np.array([m[1] for m in MUSCLES]) + rng.normal(0.0, phys.muscle_angle_sd, n_m)
    m_z = np.array([m[2] for m in MUSCLES])
    spread = np.array([m[3] for m in MUSCLES])
    depth = np.array([m[4] for m in MUSCLES])
    strength = rng.lognormal(0.0, phys.muscle_strength_sigma, n_m) * depth
    fat = rng.lognormal(0.0, phys.fat_sigma)
    contact = rng.lognormal(0.0, phys.contact_sigma, n_channels)
    mixing = np.empty((2, n_channels, n_m))
    for pos, shift in ((0, 0.0), (1, phys.standing_angle_shift)):
        d = (e_angle[:, None] - (m_angle[None, :] + shift) + 180.0) % 360.0 - 180.0
        g = np.exp(-0.5 * (d / spread) ** 2) * np.exp(-0.5 * ((e_z[:, None] - m_z[None, :]) / 0.35) ** 2)
        gains = contact * (1.0 if pos == 0 else rng.lognormal(0.0, phys.standing_gain_sigma, n_channels))
        mixing[pos] = g * strength[None, :] * gains[:, None] * fat
    if drift is not None and (drift.contact_sigma or drift.posture_sigma):
        contact_gain, posture_gain = drift.channel_gains(n_channels)
        mixing[0] *= contact_gain[:, None]
        mixing[1] *= (contact_gain * posture_gain)[:, None]
    patterns = {}
    for name, pat in GRASP_PATTERNS.items():
        patterns[grasp_id(name)] = np.asarray(pat) * rng.lognormal(0.0, phys.subject_pattern_sigma, n_m)
    # white noise sigma before the band-pass so that the floor after it is ~noise_floor
    band = (phys.hw_band[1] - phys.hw_band[0]) / (fs / 2.0)
    floor = phys.noise_floor * rng.lognormal(0.0, 0.2, n_channels) / math.sqrt(band)
    return SubjectEMG(
        mixing, patterns, floor,
        phys.powerline_median_v * rng.lognormal(0.0, phys.powerline_sigma, n_channels),
        rng.uniform(0, 2 * np.pi) + rng.normal(0.0, 0.3, n_channels),
        phys.powerline_hz + rng.normal(0.0, 0.01), (rng.uniform(1 / 300, 1 / 60), rng.uniform(0, 2 * np.pi)))


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _log_ou(n: int, sd: float, tau_s: float, rng: np.random.Generator) -> np.ndarray:
    """A stationary Ornstein-Uhlenbeck process (n,) at ENV_FS, standard deviation ``sd``, time constant ``tau_s``
    (exact discretisation)."""
    if sd <= 0 or n == 0:
        return np.zeros(n)
    a = math.exp(-1.0 / (ENV_FS * max(tau_s, 1e-6)))
    w = rng.standard_normal(n) * sd * math.sqrt(1.0 - a * a)
    w[0] = rng.standard_normal() * sd  # start in the stationary distribution
    return signal.lfilter([1.0], [1.0, -a], w)


def rest_activity(te: int, duration: float, phys: Physiology, rng: np.random.Generator) -> tuple[np.ndarray,
                                                                                                 np.ndarray]:
    """Resting activity as real arms show it: (gain (Te,), bursts (Te, M)) at ENV_FS.

    The resting activation is ``tonic x gain``: gain = exp(slow wander + fast flicker), two log-scale
    Ornstein-Uhlenbeck processes (``rest_wander_sd``/``_s``, ``rest_flicker_sd``/``_s``), normalised to mean 1;
    plus small involuntary bursts (Poisson, ``rest_burst_per_min``; activation tonic x lognormal gain on random
    muscle weights, sin^2 window of ``rest_burst_s``). Fitted to the rest files of three public datasets
    (ContractionIntensity 1 kHz, CIIL and the long-term 30-day set at 200 Hz; 100 ms AvgRmsEmg of the 20 Hz
    high-passed EMG): within-file CV of the 100 ms envelope 0.06-0.15 (this model: ~0.10 at 2 kHz / 12 ch),
    log-SD of 0.5 s RMS 0.015-0.09 (~0.06), median frequency 61-100 Hz (~75 Hz), rest / movement RMS 0.03-0.45
    (median ~0.1), and the onset rules' false-onset rates on real rest (docs/onsets.md, tests/test_onsets_synthetic.py).
    """
    n_m = len(MUSCLES)
    z = _log_ou(te, phys.rest_wander_sd, phys.rest_wander_s, rng) + _log_ou(te, phys.rest_flicker_sd,
                                                                            phys.rest_flicker_s, rng)
    var = phys.rest_wander_sd ** 2 + phys.rest_flicker_sd ** 2
    gain = np.exp(z - 0.5 * var)
    bursts = np.zeros((te, n_m))
    n_b = rng.poisson(phys.rest_burst_per_min * duration / 60.0) if phys.rest_burst_per_min > 0 else 0
    for _ in range(int(n_b)):
        t0 = rng.uniform(0.0, duration)
        d = rng.uniform(*phys.rest_burst_s)
        g = phys.tonic * rng.lognormal(math.log(phys.rest_burst_gain[0]), phys.rest_burst_gain[1])
        w = rng.random(n_m)
        i0, i1 = int(t0 * ENV_FS), min(int((t0 + d) * ENV_FS) + 1, te)
        if i1 <= i0:
            continue
        u = (np.arange(i0, i1) / ENV_FS - t0) / d
        bursts[i0:i1] += np.outer(np.sin(np.pi * np.clip(u, 0, 1)) ** 2, g * w / w.mean())
    return gain, bursts


def rest_artefacts(duration: float, phys: Physiology, rng: np.random.Generator, n_channels: int,
                   fs: float) -> list[tuple[int, np.ndarray]]:
    """Small electrode "pops" at any time (Poisson, ``rest_artefact_per_min``): a step of ``rest_artefact_v``
    (lognormal per channel, on ~70 % of the channels) decaying in ``rest_artefact_decay_s``, broadband after the
    hardware band-pass like a contact change (0.6 s events, the motion artefacts' length)."""
    n_a = rng.poisson(phys.rest_artefact_per_min * duration / 60.0) if phys.rest_artefact_per_min > 0 else 0
    n = max(int(math.ceil(10 * phys.rest_artefact_decay_s[1] * fs)), 1)
    tt = np.arange(n) / fs
    events = []
    for _ in range(int(n_a)):
        t0 = rng.uniform(0.0, duration)
        amp = phys.rest_artefact_v * rng.lognormal(0.0, phys.artefact_sigma, n_channels)
        amp *= rng.choice([-1.0, 1.0], n_channels) * (rng.random(n_channels) < 0.7)
        wave = np.exp(-tt / rng.uniform(*phys.rest_artefact_decay_s))
        events.append((int(round(t0 * fs)), (wave[:, None] * amp[None, :]).astype(np.float32)))
    return events


def envelopes(plans: list[MovementPlan], duration: float, subj: SubjectEMG, phys: Physiology,
              rng: np.random.Generator, block_position: np.ndarray, block_starts: np.ndarray,
              rest_rng: np.random.Generator | None = None) -> np.ndarray:
    """Muscle activation envelopes (Te, M) at ENV_FS. ``rest_rng``: draws :func:`rest_activity` (its own stream,
    so the movements' draws do not depend on it); None: a constant tonic activation."""
    n_m = len(MUSCLES)
    te = int(math.ceil(duration * ENV_FS)) + 2
    t = np.arange(te) / ENV_FS
    env = np.full((te, n_m), phys.tonic)
    if rest_rng is not None:
        gain, bursts = rest_activity(te, duration, phys, rest_rng)
        env = env * gain[:, None] + bursts
    # postural tone when standing (whole blocks)
    block_of_t = np.clip(np.searchsorted(block_starts, t, side="right") - 1, 0, len(block_starts) - 1)
    standing_t = block_position[block_of_t] == STANDING
    tone = np.zeros(n_m)
    for name in ("PT_BR", "ECR", "FCU"):
        tone[_M[name]] = phys.standing_tone
    env[standing_t] += tone
    opening = np.asarray(OPENING_PATTERN)
    for p in plans:
        gname, oname = GRASPS[p.task.grasp], OBJECTS[p.task.object]
        i0 = max(int((p.onset - 0.05) * ENV_FS), 0)
        i1 = min(int((p.offset + 1.5) * ENV_FS) + 1, te)
        tt = t[i0:i1]
        force = OBJECT_FORCE[oname] * rng.lognormal(0.0, phys.rep_force_sigma)
        pattern = subj.patterns[p.task.grasp] * rng.lognormal(0.0, phys.rep_muscle_sigma, n_m) * force
        reach = p.contact - p.onset
        # pre-shaping (hand opening) during the reach, release burst after the hold
        u = (tt - p.onset) / reach
        open_pre = np.where((u >= 0) & (u <= 1.15), np.sin(np.pi * np.clip(u / 1.15, 0, 1)) ** 2, 0.0)
        burst = p.offset - p.release
        v = (tt - p.release) / burst
        open_post = np.where((v >= 0) & (v <= 1), np.sin(np.pi * np.clip(v, 0, 1)) ** 2, 0.0)
        ap = APERTURE[gname]
        act = np.outer(open_pre * 0.6 * ap + open_post * 0.45 * ap, opening)
        # grasp: closure in the last 40 % of the reach, overshoot at contact, hold with slow fluctuation
        rise = _smoothstep((tt - (p.onset + 0.6 * reach)) / (0.4 * reach))
        over = 1.0 + rng.uniform(*phys.overshoot) * np.exp(-np.clip(tt - p.contact, 0, None) / 0.3) * (tt >= p.contact)
        fall = np.where(tt > p.release, np.exp(-(tt - p.release) / 0.12), 1.0)
        fluct = rng.standard_normal(len(tt) // 25 + 3)
        fluct = 1.0 + phys.hold_fluctuation * np.interp(np.arange(len(tt)) / 25.0, np.arange(len(fluct)), fluct)
        level = rise * over * fall * fluct
        if p.task.dynamic == FUNCTIONAL:
            fm = FUNCTIONAL_MOTIONS.get((gname, oname))
            if fm is not None:
                phase = 2 * np.pi * fm.freq * (tt - p.contact) + rng.uniform(0, 2 * np.pi)
                hold = ((tt >= p.contact) & (tt <= p.release)).astype(float)
                hold = np.convolve(hold, np.ones(15) / 15, mode="same")  # 150 ms ramps
                ag, an = np.zeros(n_m), np.zeros(n_m)
                for k, val in fm.agonist.items():
                    ag[_M[k]] = val
                for k, val in fm.antagonist.items():
                    an[_M[k]] = val
                s = np.sin(phase)
                act += hold[:, None] * (np.outer(0.5 + 0.5 * s, ag) + np.outer(0.5 - 0.5 * s, an))
                level = level * (1.0 - hold * fm.grasp_modulation * (0.5 - 0.5 * s))
        act += np.outer(level, pattern)
        if p.task.position == STANDING:
            eff = np.zeros(n_m)
            eff[_M["PT_BR"]], eff[_M["ECR"]] = phys.standing_effort, phys.standing_effort
            act += np.outer(_smoothstep((tt - p.onset) / 0.3) * fall, eff)
        # return of the arm to rest: light wrist/elbow activity for ~0.8 s
        ret = np.where((tt > p.offset) & (tt < p.offset + 0.8), np.sin(np.pi * (tt - p.offset) / 0.8) ** 2, 0.0)
        act += np.outer(ret * 0.06, np.ones(n_m))
        env[i0:i1] += act
    return env


def shwedyk_sos(fs: float, fl: float, fh: float) -> np.ndarray:
    """Digital version of H(s) = s * wh^2 / ((s + wl)(s + wh)^2): PSD f^2 fh^4 / ((f^2+fl^2)(f^2+fh^2)^2)."""
    wl, wh = 2 * np.pi * fl, 2 * np.pi * fh
    b, a = np.array([wh * wh, 0.0]), np.polymul([1.0, wl], np.polymul([1.0, wh], [1.0, wh]))
    bz, az = signal.bilinear(b, a, fs)
    return signal.tf2sos(bz, az)


def artefact_events(plans: list[MovementPlan], phys: Physiology, rng: np.random.Generator, n_channels: int,
                     fs: float) -> list[tuple[int, np.ndarray]]:
    """(start sample, (L, C) waveform) of every motion artefact, sorted by start."""
    events = []
    n = int(0.6 * fs)
    tt = np.arange(n) / fs
    for p in plans:
        scale = 1.5 if p.task.dynamic == FUNCTIONAL else 1.0
        for t0 in (p.onset + rng.uniform(0.05, 0.2), p.release + rng.uniform(0.0, 0.2)):
            amp = phys.artefact_median_v * scale * rng.lognormal(0.0, phys.artefact_sigma, n_channels)
            amp *= rng.choice([-1.0, 1.0], n_channels) * (rng.random(n_channels) < 0.7)
            f = rng.uniform(*phys.artefact_freq)
            tau = rng.uniform(0.05, 0.15)
            wave = np.exp(-tt / tau) * np.sin(2 * np.pi * f * tt + rng.uniform(0, np.pi / 2, (1,)).item())
            events.append((int(round(t0 * fs)), (wave[:, None] * amp[None, :]).astype(np.float32)))
    events.sort(key=lambda e: e[0])
    return events


def synthesize_emg(n: int, fs: float, env: np.ndarray, position_of_sample: Callable[[int, int], np.ndarray],
         subj: SubjectEMG, phys: Physiology, events: list[tuple[int, np.ndarray]], rng: np.random.Generator,
         progress: Callable[[int], None] | None, drift: Drift | None = None) -> np.ndarray:
    """(n, C) float32 volts, generated chunk by chunk with continuous filter states. ``drift.fatigue``: the
    carrier's spectrum moves down and its amplitude up over the session (:mod:`sim_sources.synthetic_drift`)."""
    n_m, n_c = subj.mixing.shape[2], subj.mixing.shape[1]
    shape_sos = shwedyk_sos(fs, phys.shwedyk_fl, phys.shwedyk_fh)
    # normalize the carrier to unit variance (from the filter's impulse response energy)
    imp = signal.sosfilt(shape_sos, np.r_[1.0, np.zeros(int(fs))])
    carrier_gain = 1.0 / math.sqrt(float(np.sum(imp ** 2)))
    tired = drift is not None and drift.fatigue > 0
    if tired:
        # the fatigued carrier: the same white noise through a band shifted down (no extra draws), unit variance
        tired_sos = shwedyk_sos(fs, phys.shwedyk_fl * drift.freq_shift, phys.shwedyk_fh * drift.freq_shift)
        imp2 = signal.sosfilt(tired_sos, np.r_[1.0, np.zeros(int(fs))])
        tired_gain = 1.0 / math.sqrt(float(np.sum(imp2 ** 2)))
        rho = float(np.sum(imp * imp2)) * carrier_gain * tired_gain  # correlation of the two unit carriers
        zi_tired = np.zeros((tired_sos.shape[0], 2, n_m))
    hw_sos = signal.butter(2, phys.hw_band, "bandpass", fs=fs, output="sos")
    zi_shape = np.zeros((shape_sos.shape[0], 2, n_m))
    zi_hw = np.zeros((hw_sos.shape[0], 2, n_c))
    out = np.empty((n, n_c), np.float32)
    starts = np.array([e[0] for e in events], np.int64)
    mix = (subj.mixing * phys.v_scale).astype(np.float32)
    w_line = 2 * np.pi * subj.line_hz
    ev_len = max((e[1].shape[0] for e in events), default=0)  # the longest event (motion artefacts: 0.6 s)
    for i0 in range(0, n, _CHUNK):
        i1 = min(i0 + _CHUNK, n)
        m = i1 - i0
        t = np.arange(i0, i1) / fs
        white = rng.standard_normal((m, n_m), dtype=np.float32)
        carrier, zi_shape = signal.sosfilt(shape_sos, white, axis=0, zi=zi_shape)
        x = t * ENV_FS
        k = np.minimum(x.astype(np.int64), len(env) - 2)
        frac = (x - k)[:, None]
        amp = env[k] * (1.0 - frac) + env[k + 1] * frac
        if tired:
            w = fatigue_profile(t, n / fs, drift)[:, None]
            second, zi_tired = signal.sosfilt(tired_sos, white, axis=0, zi=zi_tired)
            a1, a2 = np.sqrt(1.0 - w), np.sqrt(w)
            norm = np.sqrt(a1 ** 2 + a2 ** 2 + 2.0 * a1 * a2 * rho)
            mixed = (a1 * carrier * carrier_gain + a2 * second * tired_gain) / norm
            src = (mixed * amp * (1.0 + drift.amp_gain * w)).astype(np.float32)
        else:
            src = (carrier * carrier_gain * amp).astype(np.float32)
        pos = position_of_sample(i0, i1)
        y = src @ mix[0].T
        if pos.any():
            y[pos] = src[pos] @ mix[1].T
        y += rng.standard_normal((m, n_c), dtype=np.float32) * subj.noise_floor.astype(np.float32)
        lo, hi = np.searchsorted(starts, i0 - ev_len), np.searchsorted(starts, i1)
        for j in range(lo, hi):
            s0, wave = events[j]
            a, b = max(s0, i0), min(s0 + len(wave), i1)
            if a < b:
                y[a - i0:b - i0] += wave[a - s0:b - s0]
        y, zi_hw = signal.sosfilt(hw_sos, y, axis=0, zi=zi_hw)
        mod = 1.0 + 0.3 * np.sin(2 * np.pi * subj.line_mod[0] * t + subj.line_mod[1])
        mod = mod * np.where(pos, 1.5, 1.0)
        ph = w_line * t[:, None] + subj.line_phase[None, :]
        line = subj.line_amp[None, :] * (np.sin(ph) + phys.powerline_third * np.sin(3 * ph))
        out[i0:i1] = y + line * mod[:, None]
        if progress is not None:
            progress(m)
    return out
