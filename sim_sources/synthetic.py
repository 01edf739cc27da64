"""Synthetic MeganePro-like subject: 12-channel sEMG, gaze, scene video and labels, deterministic by seed.

The protocol follows the paper's Table I (:func:`edge.taxonomy.protocol_tasks`): 10 grasps x 3 objects x
{seated, standing} static tasks plus 15 functional tasks, 4 repetitions each, every repetition a 4-5 s grasp
cue followed by 3-4 s of rest (about 8 s), a 2-4 s pause between task blocks while the table is rearranged
(the layout switches midway between the last gaze on the previous target and the first on the next).
One table layout per task block: the target object plus 4-6 others (never fewer than five objects).

The difficulty comes from physiology and acquisition, stated here once and never tuned against a classifier.
All values are in :class:`Physiology` (stored in ``meta.json`` with the recording):

EMG (Delsys Trigno-like, 12 electrodes: 8 in an upper ring, 4 lower)
- Sources: 12 forearm muscles / muscle groups (FDS, FDP, FPL, EDC, thumb extensors/APL, EIP/EDM, FCR, FCU,
  ECR, ECU, pronator teres/brachioradialis, supinator), each at an angle around the forearm and a depth
  along it. Each electrode sees a muscle with a Gaussian gain in angle (spread 32-55 deg; wider and weaker
  for deep muscles) and along the arm (sigma 0.35 of the ring distance): crosstalk between neighbouring
  electrodes is inherent, as on a real forearm.
- Carrier: unit-variance Gaussian noise with the classic sEMG spectrum (Shwedyk et al. 1977 model, f_l = 60 Hz,
  f_h = 120 Hz, peak near 80 Hz), amplitude-modulated by each muscle's activation envelope; the mixture plus
  amplifier noise and motion artefacts goes through the Trigno hardware band-pass 20-450 Hz (Butterworth,
  2nd order each side). Activation 1.0 under an electrode is ``v_scale`` = 150 uV RMS: grasps give
  30-300 uV RMS per channel, peaks near 1 mV; rest is a few uV (tonic 0.01 + noise floor ~1 uV RMS).
- Grasp patterns: one activation vector per grasp over the 12 muscles, from the muscles' functional roles.
  Families share most of their pattern, so some grasps are genuinely confusable from EMG alone:
  medium wrap ~ power sphere, tripod ~ prismatic pinch, parallel extension ~ prismatic four fingers
  (pattern distance 12-15 % of the pattern norm, comparable to the repetition variability).
- Subject variation: electrode ring rotation N(0, 12 deg), muscle positions N(0, 6 deg), muscle strength and
  subcutaneous fat (log-normal sigma 0.2 per muscle, 0.25 global), electrode contact gain (log-normal 0.15),
  grasp pattern per subject (log-normal 0.1 per grasp and muscle).
- Repetition variability: per-muscle log-normal sigma 0.15, overall force log-normal 0.15, reach duration
  0.45-0.8 s, contact overshoot 10-40 %, 8 % slow (< 1 Hz) force fluctuation during the hold; object-specific
  grip force (0.7 for a key ... 1.15 for a full bottle).
- Temporal profile: reaction delay from the cue to the true EMG onset N(mu_subject, 0.07 s), mu_subject in
  [0.25, 0.35] s, clipped to [0.15, 0.7] (auditory choice reaction time); then hand opening (extensors,
  pre-shaping) during the reach, grasp closure with overshoot, hold; release delay N(0.30, 0.08) s after the
  release cue, a hand-opening burst of 0.25-0.4 s, then rest. True EMG onset = start of the pre-shaping
  activity; true offset = end of the release burst (what relabeling should recover).
- Limb position: standing shifts the muscles under the electrodes by 8 deg (forearm orientation) and changes
  each electrode's gain (log-normal 0.12), adds postural tone (0.03) and arm-stabilizing activity during the
  movement (0.06) on brachioradialis/ECR/FCU.
- Functional tasks: wrist and forearm muscles (pronation/supination, wrist flexion/extension, elbow) add
  crosstalk alternating between agonist and antagonist at the task's rhythm (0.25-1.5 Hz), and modulate the
  grasp force (squeeze, press); artefacts are 1.5x larger.
- Motion artefacts: at onset (arm starts moving) and offset, a damped 3-12 Hz oscillation per electrode of
  log-normal amplitude (median 150 uV before the hardware high-pass, a few tens of uV after it).
- Powerline: 50 Hz (subject-specific +- 0.01 Hz) with 0.15x third harmonic, 1-15 uV per electrode
  (log-normal, median 4 uV), 1.5x when standing, slowly varying by +- 30 %.

Gaze (Tobii Pro Glasses 2-like, 100 Hz, own clock offset and 0.3 ms timestamp jitter)
- Fixations and saccades: fixation durations log-normal (median 0.28 s, sigma 0.45, 0.1-1.5 s); saccade
  duration 21 ms + 2.2 ms/deg (main sequence), minimum-jerk profile. Between movements the gaze wanders:
  objects on the table 60 % (the block's target weighted twice), bare table 25 %, the cue laptop 15 %.
- Eye leads hand: the target is fixated from ``lead`` before the true EMG onset, lead = 0.5 s + Gamma(2,
  0.15 s) (mean 0.8 s, always >= 0.5 s, at most 1.8 s), and held through the reach until 0.4-1.2 s after onset (plus a
  second fixation on the target with probability 0.6); the eye returns to the target 0.2-0.6 s before the
  release. Fixation points lie inside the object (anchor points of each object's shape).
- Head motion and vestibulo-ocular reflex: a fixated world point moves in the scene image with the head,
  so the gaze in image coordinates follows the renderer's transform exactly.
- Tracker: accuracy 0.5 deg (constant subject offset + 0.2 deg slow drift), precision 0.3 deg RMS
  (paper's figures for the Tobii glasses), 1 deg = 19.2 px at 1920 x 1080 with 90 deg diagonal FOV
  (0.0100 normalized horizontally, 0.0178 vertically); blinks 15/min of 0.1-0.3 s, tracking losses 1/min of
  0.2-1 s, 1 % isolated invalid samples, out-of-frame samples invalid. Invalid samples have x = y = NaN.

Scene video: 25 Hz from a random first-capture offset in [0, 40 ms) (the camera's own clock), rendered on
demand by :mod:`sim_sources.scene` from the same layouts and head motion that place the gaze.

Labels (per EMG sample, MeganePro style): ``grasp``/``object``/``repetition`` follow the stimulus (cue) and are
0 at rest; ``position`` and ``dynamic`` are the task block's posture and kind, also during its rests.
Ground truth (evaluation only): per movement true EMG onset/offset and the first target fixation, every true
fixation (start, end, object id), per-frame object masks from the renderer.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from scipy import signal

from edge.recording import GroundTruth, Labels, Movement, Recording
from edge.taxonomy import FUNCTIONAL, GRASPS, OBJECTS, STANDING, Task, grasp_id, protocol_tasks
from sim_sources.scene import REF_SIZE, SceneDescription, SyntheticScene, place_objects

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


PX_PER_DEG = 0.5 * math.hypot(*REF_SIZE) / math.tan(math.radians(45.0)) * math.radians(1.0)  # ~19.2 px/deg
ENV_FS = 100.0  # rate of the muscle activation envelopes, Hz
_CHUNK = 1 << 16


@dataclass
class _Plan:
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


def _rng(seed: int, subject: str, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(subject.encode()), stream])


def _resolve_tasks(tasks: Sequence[Task | int] | None) -> tuple[Task, ...]:
    all_tasks = protocol_tasks()
    if tasks is None:
        return all_tasks
    out = tuple(all_tasks[t] if isinstance(t, (int, np.integer)) else t for t in tasks)
    if not out:
        raise ValueError("tasks must not be empty")
    return out


# ---------------------------------------------------------------------------------------------------------------
# Timeline


def _timeline(tasks: tuple[Task, ...], repetitions: int, proto: Protocol, phys: Physiology,
              rng: np.random.Generator) -> tuple[list[_Plan], np.ndarray, float]:
    plans: list[_Plan] = []
    t = proto.lead_in_s
    mu_react = rng.uniform(*phys.reaction_mean_s)
    for b, task in enumerate(tasks):
        for rep in range(1, repetitions + 1):
            dur = rng.uniform(*proto.grasp_s)
            p = _Plan(task, b, rep, t, t + dur)
            p.onset = t + float(np.clip(rng.normal(mu_react, phys.reaction_sd_s), *phys.reaction_clip_s))
            p.contact = p.onset + rng.uniform(*phys.reach_s)
            p.release = p.stim_end + max(rng.normal(*phys.release_delay_s), 0.1)
            p.offset = p.release + rng.uniform(*phys.release_burst_s)
            p.lead = min(phys.gaze_lead_min_s + rng.gamma(*phys.gaze_lead_gamma), phys.gaze_lead_max_s)
            plans.append(p)
            t = p.stim_end + rng.uniform(*proto.rest_s)
        t += rng.uniform(*proto.block_pause_s)
    # the table is rearranged between blocks: midway between the last gaze on the previous target (up to
    # 0.4 s after its EMG offset) and the first fixation on the next one
    block_starts = [0.0]
    for prev, nxt in zip(plans[repetitions - 1::repetitions], plans[repetitions::repetitions], strict=False):
        block_starts.append(0.5 * (prev.offset + 0.4 + nxt.onset - nxt.lead))
    return plans, np.asarray(block_starts), t


# ---------------------------------------------------------------------------------------------------------------
# EMG


@dataclass
class _SubjectEMG:
    mixing: np.ndarray  # (2, C, M) seated / standing electrode gains (dimensionless)
    patterns: dict[int, np.ndarray]  # grasp id -> (M,)
    noise_floor: np.ndarray  # (C,) V RMS pre-filter white noise
    line_amp: np.ndarray  # (C,) V
    line_phase: np.ndarray  # (C,)
    line_hz: float
    line_mod: tuple[float, float]  # slow modulation freq, phase


def _subject_emg(rng: np.random.Generator, phys: Physiology, fs: float, n_channels: int) -> _SubjectEMG:
    n_m = len(MUSCLES)
    ring = rng.normal(0.0, phys.ring_rotation_sd)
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
    patterns = {}
    for name, pat in GRASP_PATTERNS.items():
        patterns[grasp_id(name)] = np.asarray(pat) * rng.lognormal(0.0, phys.subject_pattern_sigma, n_m)
    # white noise sigma before the band-pass so that the floor after it is ~noise_floor
    band = (phys.hw_band[1] - phys.hw_band[0]) / (fs / 2.0)
    floor = phys.noise_floor * rng.lognormal(0.0, 0.2, n_channels) / math.sqrt(band)
    return _SubjectEMG(
        mixing, patterns, floor,
        phys.powerline_median_v * rng.lognormal(0.0, phys.powerline_sigma, n_channels),
        rng.uniform(0, 2 * np.pi) + rng.normal(0.0, 0.3, n_channels),
        phys.powerline_hz + rng.normal(0.0, 0.01), (rng.uniform(1 / 300, 1 / 60), rng.uniform(0, 2 * np.pi)))


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _envelopes(plans: list[_Plan], duration: float, subj: _SubjectEMG, phys: Physiology,
               rng: np.random.Generator, block_position: np.ndarray, block_starts: np.ndarray) -> np.ndarray:
    """Muscle activation envelopes (Te, M) at ENV_FS."""
    n_m = len(MUSCLES)
    te = int(math.ceil(duration * ENV_FS)) + 2
    t = np.arange(te) / ENV_FS
    env = np.full((te, n_m), phys.tonic)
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


def _shwedyk_sos(fs: float, fl: float, fh: float) -> np.ndarray:
    """Digital version of H(s) = s * wh^2 / ((s + wl)(s + wh)^2): PSD f^2 fh^4 / ((f^2+fl^2)(f^2+fh^2)^2)."""
    wl, wh = 2 * np.pi * fl, 2 * np.pi * fh
    b, a = np.array([wh * wh, 0.0]), np.polymul([1.0, wl], np.polymul([1.0, wh], [1.0, wh]))
    bz, az = signal.bilinear(b, a, fs)
    return signal.tf2sos(bz, az)


def _artefact_events(plans: list[_Plan], phys: Physiology, rng: np.random.Generator, n_channels: int,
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


def _emg(n: int, fs: float, env: np.ndarray, position_of_sample: Callable[[int, int], np.ndarray],
         subj: _SubjectEMG, phys: Physiology, events: list[tuple[int, np.ndarray]], rng: np.random.Generator,
         progress: Callable[[int], None] | None) -> np.ndarray:
    """(n, C) float32 volts, generated chunk by chunk with continuous filter states."""
    n_m, n_c = subj.mixing.shape[2], subj.mixing.shape[1]
    shape_sos = _shwedyk_sos(fs, phys.shwedyk_fl, phys.shwedyk_fh)
    # normalize the carrier to unit variance (from the filter's impulse response energy)
    imp = signal.sosfilt(shape_sos, np.r_[1.0, np.zeros(int(fs))])
    carrier_gain = 1.0 / math.sqrt(float(np.sum(imp ** 2)))
    hw_sos = signal.butter(2, phys.hw_band, "bandpass", fs=fs, output="sos")
    zi_shape = np.zeros((shape_sos.shape[0], 2, n_m))
    zi_hw = np.zeros((hw_sos.shape[0], 2, n_c))
    out = np.empty((n, n_c), np.float32)
    starts = np.array([e[0] for e in events], np.int64)
    mix = (subj.mixing * phys.v_scale).astype(np.float32)
    w_line = 2 * np.pi * subj.line_hz
    ev_len = events[0][1].shape[0] if events else 0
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


# ---------------------------------------------------------------------------------------------------------------
# Gaze


def _anchor_point(rng: np.random.Generator, desc: SceneDescription, layout_index: int, obj: int) -> np.ndarray:
    pl = desc.layouts[layout_index].placement(obj)
    anchors = pl.anchors()
    a = anchors[rng.integers(len(anchors))]
    r = pl.anchor_radius() * 0.6 * math.sqrt(rng.random())
    ang = rng.uniform(0, 2 * np.pi)
    return a + r * np.array([math.cos(ang), math.sin(ang)])


def _free_point(rng: np.random.Generator, desc: SceneDescription, layout_index: int, laptop: bool) -> np.ndarray:
    """A point on the bare table (or on the cue laptop) away from every object."""
    from sim_sources.scene import CUE_REGION, STYLES, TABLE_TOP_Y

    if laptop:
        x0, y0, x1, y1 = CUE_REGION
        return np.array([rng.uniform(x0 + 60, x1 - 60), rng.uniform(y0 + 40, y1 - 110)])
    lay = desc.layouts[layout_index]
    for _ in range(100):
        pt = np.array([rng.uniform(150, REF_SIZE[0] - 150), rng.uniform(TABLE_TOP_Y + 60, REF_SIZE[1] - 80)])
        if all(math.hypot(pt[0] - p.x, pt[1] - p.y) > STYLES[p.object].radius * p.scale + 40 for p in lay.placements):
            return pt
    return np.array([REF_SIZE[0] * 0.5, TABLE_TOP_Y + 40.0])


class _GazePlanner:
    """Builds the sequence of true fixations (start, end, world point, object); saccades fill the gaps."""

    def __init__(self, rng: np.random.Generator, desc: SceneDescription, phys: Physiology) -> None:
        self.rng, self.desc, self.phys = rng, desc, phys
        self.start: list[float] = []
        self.end: list[float] = []
        self.point: list[np.ndarray] = []
        self.obj: list[int] = []

    @staticmethod
    def saccade_s(a: np.ndarray, b: np.ndarray) -> float:
        return 0.021 + 0.0022 * float(np.hypot(*(b - a))) / PX_PER_DEG

    def _duration(self) -> float:
        return float(np.clip(self.rng.lognormal(math.log(self.phys.fixation_median_s), self.phys.fixation_sigma),
                             0.1, 1.5))

    def _wander_target(self, layout_index: int, target: int | None) -> tuple[np.ndarray, int]:
        u = self.rng.random()
        objs = list(self.desc.layouts[layout_index].objects())
        if u < 0.6:
            last = self.obj[-1] if self.obj else -1
            weights = np.array([(2.0 if o == target else 1.0) * (0.15 if o == last else 1.0) for o in objs])
            o = int(self.rng.choice(objs, p=weights / weights.sum()))
            return _anchor_point(self.rng, self.desc, layout_index, o), o
        return _free_point(self.rng, self.desc, layout_index, laptop=u > 0.85), 0

    def add(self, start: float, end: float, point: np.ndarray, obj: int) -> int:
        self.start.append(start)
        self.end.append(end)
        self.point.append(point)
        self.obj.append(obj)
        return len(self.start) - 1

    def wander_until(self, t_to: float, next_point: np.ndarray | None, layout_index: int, target: int | None) -> None:
        """Wander fixations from the end of the last fixation so that a saccade to ``next_point`` ends at t_to."""
        if not self.start:
            p, o = self._wander_target(layout_index, target)
            self.add(0.0, self._duration(), p, o)
        while True:
            prev_end, prev_p = self.end[-1], self.point[-1]
            p, o = self._wander_target(layout_index, target)
            s = prev_end + self.saccade_s(prev_p, p)
            e = s + self._duration()
            tail = self.saccade_s(p, next_point) if next_point is not None else 0.0
            if e + tail > t_to:
                if t_to - tail - s >= 0.1:
                    self.add(s, t_to - tail, p, o)
                else:  # no room for another fixation: stay on the current one
                    self.end[-1] = max(t_to - (self.saccade_s(prev_p, next_point) if next_point is not None else 0.0),
                                       self.start[-1] + 0.05)
                return
            self.add(s, e, p, o)


def _gaze(plans: list[_Plan], desc: SceneDescription, block_layout: np.ndarray, duration: float, phys: Physiology,
          rng: np.random.Generator, gaze_fs: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    planner = _GazePlanner(rng, desc, phys)
    block_ends = list(desc.layout_starts[1:]) + [duration]
    by_block: dict[int, list[_Plan]] = {}
    for p in plans:
        by_block.setdefault(p.block, []).append(p)
    for b in sorted(by_block):
        li = int(block_layout[b])
        for p in by_block[b]:
            obj = p.task.object
            fs = p.onset - p.lead
            pt = _anchor_point(rng, desc, li, obj)
            planner.wander_until(fs, pt, li, obj)
            e1 = p.onset + rng.uniform(0.4, 1.2)
            p.fixations.append(planner.add(fs, e1, pt, obj))
            last = pt
            if rng.random() < 0.6:
                pt2 = _anchor_point(rng, desc, li, obj)
                s2 = e1 + planner.saccade_s(pt, pt2)
                p.fixations.append(planner.add(s2, s2 + rng.uniform(0.3, 1.0), pt2, obj))
                last = pt2
            g0 = p.release - rng.uniform(0.2, 0.6)
            ptg = _anchor_point(rng, desc, li, obj)
            if g0 - planner.end[-1] > 0.25:
                planner.wander_until(g0, ptg, li, obj)
            else:
                g0 = planner.end[-1] + planner.saccade_s(last, ptg)
            p.fixations.append(planner.add(g0, max(p.offset + rng.uniform(0.1, 0.4), g0 + 0.15), ptg, obj))
        # wander to the end of the block, ending the last fixation at the layout switch
        planner.wander_until(block_ends[b], None, li, None)
    starts, ends = np.array(planner.start), np.array(planner.end)
    points, objs = np.array(planner.point), np.array(planner.obj)
    for p in plans:
        p.fix_start, p.fix_end = float(starts[p.fixations[0]]), float(ends[p.fixations[0]])

    n = int(duration * gaze_fs)
    t = rng.uniform(0.0, 1.0 / gaze_fs) + np.arange(n) / gaze_fs + rng.normal(0.0, 0.0003, n)
    t = np.maximum.accumulate(t)
    k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
    world = points[k].copy()
    in_sacc = (t >= ends[k]) & (k + 1 < len(starts))
    ks = k[in_sacc]
    u = np.clip((t[in_sacc] - ends[ks]) / np.maximum(starts[ks + 1] - ends[ks], 1e-6), 0.0, 1.0)
    prof = u ** 3 * (10 - 15 * u + 6 * u * u)
    world[in_sacc] = points[ks] + (points[ks + 1] - points[ks]) * prof[:, None]
    xy = desc.world_to_norm(t, world)
    # tracker error: accuracy offset + slow drift + precision noise, degrees -> normalized
    deg = np.array([PX_PER_DEG / REF_SIZE[0], PX_PER_DEG / REF_SIZE[1]])
    ang = rng.uniform(0, 2 * np.pi)
    bias = phys.accuracy_deg * np.array([math.cos(ang), math.sin(ang)])
    f_d, p_d = rng.uniform(1 / 600, 1 / 120, 2), rng.uniform(0, 2 * np.pi, 2)
    drift = phys.drift_deg * np.sin(2 * np.pi * f_d[None, :] * t[:, None] + p_d[None, :])
    noise = rng.normal(0.0, phys.precision_deg / math.sqrt(2.0), (n, 2))
    xy = xy + (bias[None, :] + drift + noise) * deg[None, :]
    valid = np.ones(n, bool)
    for rate, lo, hi in ((phys.blink_rate_hz, 0.1, 0.3), (phys.loss_rate_hz, 0.2, 1.0)):
        n_ev = rng.poisson(rate * duration)
        for s0, d in zip(rng.uniform(0, duration, n_ev), rng.uniform(lo, hi, n_ev), strict=True):
            valid[int(s0 * gaze_fs):int((s0 + d) * gaze_fs) + 1] = False
    valid &= rng.random(n) >= phys.invalid_fraction
    valid &= np.all((xy >= 0.0) & (xy <= 1.0), axis=1)
    xy = xy.astype(np.float32)
    xy[~valid] = np.nan
    fix = np.column_stack([starts, ends, objs.astype(float)])
    return t, xy, valid, fix


# ---------------------------------------------------------------------------------------------------------------
# Public API


def planned_duration(tasks: Sequence[Task | int] | None, repetitions: int = 4,
                     protocol: Protocol | None = None) -> float:
    """Expected session length, seconds (for progress bars): lead-in + mean repetition and pause lengths."""
    p = protocol or Protocol()
    n = len(_resolve_tasks(tasks))
    rep = (sum(p.grasp_s) + sum(p.rest_s)) / 2.0
    return p.lead_in_s + n * (repetitions * rep + sum(p.block_pause_s) / 2.0)


@dataclass(frozen=True)
class SessionPlan:
    """Everything of a synthetic session except the EMG: timeline, labels, gaze, scene, ground truth."""

    subject: str
    seed: int
    emg_fs: float
    tasks: tuple[Task, ...]
    repetitions: int
    duration_s: float
    emg_t: np.ndarray  # (T,) seconds
    labels: Labels
    movements: tuple[Movement, ...]
    gaze_t: np.ndarray
    gaze_xy: np.ndarray
    gaze_valid: np.ndarray
    fixations: np.ndarray  # (K, 3) start, end, object id
    scene: SyntheticScene
    block_starts: np.ndarray  # (B,) seconds, one block (table layout) per task
    plans: tuple[_Plan, ...] = field(repr=False, default=())


def plan_session(subject: str = "S001", seed: int = 0, emg_fs: float = 2000.0,
                 tasks: Sequence[Task | int] | None = None, repetitions: int = 4, *,
                 physiology: Physiology | None = None, protocol: Protocol | None = None,
                 gaze_fs: float = 100.0, video_fps: float = 25.0) -> SessionPlan:
    """The session of :func:`generate_subject` without its EMG (same seed -> same timeline, gaze and scene)."""
    if repetitions < 1:
        raise ValueError(f"repetitions must be >= 1, got {repetitions}")
    if not emg_fs > 2 * 450.0 * 1.05:
        raise ValueError(f"emg_fs must exceed twice the 450 Hz band edge, got {emg_fs}")
    phys = physiology or Physiology()
    proto = protocol or Protocol()
    task_list = _resolve_tasks(tasks)
    plans, block_starts, duration = _timeline(task_list, repetitions, proto, phys, _rng(seed, subject, 1))
    # scene: one layout per block, the target plus distractors
    srng = _rng(seed, subject, 2)
    layouts = []
    all_objects = list(range(1, len(OBJECTS)))
    for task in task_list:
        others = [o for o in all_objects if o != task.object]
        n_d = int(srng.integers(proto.distractors[0], proto.distractors[1] + 1))
        chosen = [task.object] + [int(o) for o in srng.choice(others, n_d, replace=False)]
        srng.shuffle(chosen)
        standing = task.position == STANDING
        layouts.append(place_objects(srng, chosen, 0.9 if standing else 1.0, 40.0 if standing else 0.0))
    head, light = SceneDescription.random_motion(srng)
    t0_video = float(srng.uniform(0.0, 1.0 / video_fps))  # the camera's first capture, not on the EMG grid
    desc = SceneDescription(int(seed), float(video_fps), int((duration - t0_video) * video_fps), t0_video, layouts,
                            block_starts, head, light, extra={"subject": subject})
    scene = SyntheticScene(desc)
    gaze_t, gaze_xy, gaze_valid, fixations = _gaze(plans, desc, np.arange(len(task_list)), duration, phys,
                                                   _rng(seed, subject, 3), gaze_fs)
    n = int(duration * emg_fs)
    emg_t = np.arange(n) / emg_fs
    block_of_sample = np.clip(np.searchsorted(block_starts, emg_t, side="right") - 1, 0, len(task_list) - 1)
    labels, movements = _labels(plans, emg_t, block_of_sample, task_list)
    return SessionPlan(subject, int(seed), float(emg_fs), task_list, repetitions, duration, emg_t, labels, movements,
                       gaze_t, gaze_xy, gaze_valid, fixations, scene, block_starts, tuple(plans))


def generate_subject(subject: str = "S001", seed: int = 0, emg_fs: float = 2000.0,
                     tasks: Sequence[Task | int] | None = None, repetitions: int = 4, *,
                     physiology: Physiology | None = None, protocol: Protocol | None = None,
                     gaze_fs: float = 100.0, video_fps: float = 25.0, n_channels: int = 12,
                     progress: Callable[[int], None] | None = None) -> Recording:
    """Generate one synthetic subject session.

    ``tasks``: None for the full protocol (75 tasks, ~44 min), or a subset as :class:`Task` objects or indices
    into :func:`edge.taxonomy.protocol_tasks`. ``progress(n)`` is called with the number of EMG samples done.
    Returns a :class:`Recording` with EMG (T, 12) float32 volts at ``emg_fs``, gaze at ``gaze_fs`` (its own
    clock offset), a :class:`SyntheticScene` video at ``video_fps`` (1920x1080 native), labels, movements with
    their true EMG onset/offset and first target fixation, and ground truth (fixations, masks).
    """
    if not 1 <= n_channels <= 12:
        raise ValueError(f"n_channels must be 1..12, got {n_channels}")
    phys = physiology or Physiology()
    proto = protocol or Protocol()
    plan = plan_session(subject, seed, emg_fs, tasks, repetitions, physiology=phys, protocol=proto,
                        gaze_fs=gaze_fs, video_fps=video_fps)
    plans = list(plan.plans)
    erng = _rng(seed, subject, 4)
    subj = _subject_emg(erng, phys, emg_fs, n_channels)
    block_position = np.array([t.position for t in plan.tasks])
    env = _envelopes(plans, plan.duration_s, subj, phys, erng, block_position, plan.block_starts)
    events = _artefact_events(plans, phys, erng, n_channels, emg_fs)
    standing = plan.labels.position == STANDING
    emg = _emg(len(plan.emg_t), emg_fs, env, lambda a, b: standing[a:b], subj, phys, events,
               _rng(seed, subject, 5), progress)
    truth = GroundTruth(plan.movements, plan.fixations, plan.scene.object_mask)
    meta = {"generator": "sim_sources.synthetic", "seed": int(seed), "subject": subject,
            "tasks": [[t.grasp, t.object, t.dynamic, t.position] for t in plan.tasks], "repetitions": repetitions,
            "gaze_fs": gaze_fs, "physiology": asdict(phys), "protocol": asdict(proto)}
    return Recording(subject, emg, plan.emg_t, float(emg_fs), plan.gaze_t, plan.gaze_xy, plan.gaze_valid,
                     plan.labels, plan.scene, truth, plan.movements, meta)


def _labels(plans: list[_Plan], emg_t: np.ndarray, block_of_sample: np.ndarray,
            task_list: tuple[Task, ...]) -> tuple[Labels, tuple[Movement, ...]]:
    n = len(emg_t)
    grasp = np.zeros(n, np.int16)
    rep = np.zeros(n, np.int16)
    obj = np.zeros(n, np.int16)
    position = np.array([t.position for t in task_list], np.int8)[block_of_sample]
    dynamic = np.array([t.dynamic for t in task_list], np.int8)[block_of_sample]
    movements = []
    for i, p in enumerate(plans):
        a, b = np.searchsorted(emg_t, p.stim_start), np.searchsorted(emg_t, p.stim_end)
        grasp[a:b], rep[a:b], obj[a:b] = p.task.grasp, p.repetition, p.task.object
        movements.append(Movement(i, p.task.grasp, p.task.object, p.repetition, p.task.position, p.task.dynamic,
                                  float(p.stim_start), float(p.stim_end), float(p.onset), float(p.offset),
                                  p.fix_start, p.fix_end))
    return Labels(grasp, rep, obj, position, dynamic), tuple(movements)


def true_labels(rec: Recording) -> Labels:
    """Labels whose ``regrasp``/``rerepetition`` follow the true EMG activity (evaluation only)."""
    if rec.labels is None:
        raise ValueError(f"{rec.subject}: recording has no labels")
    regrasp = np.zeros(len(rec.emg_t), np.int16)
    rerep = np.zeros(len(rec.emg_t), np.int16)
    for m in rec.movements:
        if np.isnan(m.emg_onset):
            raise ValueError(f"{rec.subject}: movement {m.index} has no true EMG onset")
        a, b = np.searchsorted(rec.emg_t, m.emg_onset), np.searchsorted(rec.emg_t, m.emg_offset)
        regrasp[a:b], rerep[a:b] = m.grasp, m.repetition
    return replace(rec.labels, regrasp=regrasp, rerepetition=rerep)


__all__ = ["FUNCTIONAL_MOTIONS", "GRASP_PATTERNS", "MUSCLES", "Physiology", "Protocol", "SessionPlan",
           "generate_subject", "plan_session", "planned_duration", "true_labels"]
