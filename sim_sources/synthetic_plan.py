"""The plan types of a synthetic session: difficulty (:class:`Physiology`), protocol timing (:class:`Protocol`) and
one planned movement (:class:`MovementPlan`).

Their own module so that the EMG and gaze synthesizers (:mod:`sim_sources.synthetic_emg`,
:mod:`sim_sources.synthetic_gaze`) and the session generator (:mod:`sim_sources.synthetic`) share them without
importing each other; the parameters' justification is in :mod:`sim_sources.synthetic`'s docstring.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from edge.taxonomy import Task


@dataclass(frozen=True)
class Physiology:
    """Difficulty parameters (see the module docstring for their justification). Units: s, V, deg, Hz."""

    v_scale: float = 150e-6  # V RMS for activation 1.0 directly under an electrode
    tonic: float = 0.01  # resting activation
    noise_floor: float = 1.0e-6  # V RMS after the hardware filter (median over electrodes)
    shwedyk_fl: float = 60.0
    shwedyk_fh: float = 120.0
    hw_band: tuple[float, float] = (20.0, 450.0)
    ring_rotation_sd: float = 12.0
    muscle_angle_sd: float = 6.0
    muscle_strength_sigma: float = 0.2
    fat_sigma: float = 0.25
    contact_sigma: float = 0.15
    subject_pattern_sigma: float = 0.1
    rep_muscle_sigma: float = 0.15
    rep_force_sigma: float = 0.15
    reach_s: tuple[float, float] = (0.45, 0.8)
    overshoot: tuple[float, float] = (0.1, 0.4)
    hold_fluctuation: float = 0.08
    reaction_mean_s: tuple[float, float] = (0.25, 0.35)  # range of the subject's mean reaction delay
    reaction_sd_s: float = 0.07
    reaction_clip_s: tuple[float, float] = (0.15, 0.7)
    release_delay_s: tuple[float, float] = (0.30, 0.08)  # mean, sd
    release_burst_s: tuple[float, float] = (0.25, 0.4)
    standing_angle_shift: float = 8.0
    standing_gain_sigma: float = 0.12
    standing_tone: float = 0.03
    standing_effort: float = 0.06
    artefact_median_v: float = 150e-6  # before the hardware high-pass
    artefact_sigma: float = 0.6
    artefact_freq: tuple[float, float] = (3.0, 12.0)
    # rest as real arms show it (sim_sources.synthetic_emg.rest_activity; measured on three public sets there)
    rest_wander_sd: float = 0.1  # log-SD of the slow wander of the resting activation
    rest_wander_s: float = 3.0  # its time constant, s
    rest_flicker_sd: float = 0.06  # log-SD of the fast fluctuation of the resting activation
    rest_flicker_s: float = 0.05  # its time constant, s
    rest_burst_per_min: float = 3.0  # small involuntary bursts
    rest_burst_gain: tuple[float, float] = (1.3, 0.6)  # burst activation / tonic: lognormal median, sigma
    rest_burst_s: tuple[float, float] = (0.1, 0.5)  # burst duration range, s
    rest_artefact_per_min: float = 200.0  # electrode "pops" (sharp, decaying in ~1 ms: broadband)
    rest_artefact_v: float = 12e-6  # their median amplitude before the hardware band-pass, V
    rest_artefact_decay_s: tuple[float, float] = (0.0005, 0.002)  # their decay time constant range, s
    powerline_hz: float = 50.0
    powerline_median_v: float = 4e-6
    powerline_sigma: float = 0.6
    powerline_third: float = 0.15
    # gaze
    gaze_lead_min_s: float = 0.5
    gaze_lead_gamma: tuple[float, float] = (2.0, 0.15)  # shape, scale (s)
    gaze_lead_max_s: float = 1.8
    fixation_median_s: float = 0.28
    fixation_sigma: float = 0.45
    accuracy_deg: float = 0.5
    drift_deg: float = 0.2
    precision_deg: float = 0.3
    blink_rate_hz: float = 0.25
    loss_rate_hz: float = 1.0 / 60.0
    invalid_fraction: float = 0.01


@dataclass(frozen=True)
class Protocol:
    """Timing of the acquisition protocol, seconds."""

    grasp_s: tuple[float, float] = (4.0, 5.0)
    rest_s: tuple[float, float] = (3.0, 4.0)
    block_pause_s: tuple[float, float] = (2.0, 4.0)
    lead_in_s: float = 2.0
    distractors: tuple[int, int] = (4, 6)  # other objects on the table per block (inclusive)


@dataclass
class MovementPlan:
    task: Task
    block: int
    repetition: int
    stim_start: float
    stim_end: float
    onset: float = 0.0
    offset: float = 0.0
    contact: float = 0.0
    release: float = 0.0
    lead: float = 0.0
    fixations: list[int] = field(default_factory=list)  # indices of the planned fixations on the target
    fix_start: float = float("nan")  # first target fixation
    fix_end: float = float("nan")
