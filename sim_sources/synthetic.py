"""Synthetic MeganePro-like subject: 12-channel sEMG, gaze, scene video and labels, deterministic by seed.

The protocol follows the paper's Table I (:func:`edge.taxonomy.protocol_tasks`): 10 grasps x 3 objects x
{seated, standing} static tasks plus 15 functional tasks, 4 repetitions each, every repetition a 4-5 s grasp
cue followed by 3-4 s of rest (about 8 s), a 2-4 s pause between task blocks while the table is rearranged
(the layout switches midway between the last gaze on the previous target and the first on the next).
One table layout per task block: the target object plus 4-6 others (never fewer than five objects).

The difficulty comes from physiology and acquisition, stated here once and never tuned against a classifier.
This module holds the parameters, the protocol timeline and the public API; the models are in
:mod:`sim_sources.synthetic_emg`, :mod:`sim_sources.synthetic_gaze` and :mod:`sim_sources.scene`.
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

import zlib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from edge.recording import GroundTruth, Labels, Movement, Recording
from edge.taxonomy import OBJECTS, STANDING, Task, protocol_tasks
from sim_sources import SYNTHETIC_GENERATOR
from sim_sources.scene import SceneDescription, SyntheticScene, place_objects
from sim_sources.synthetic_drift import Drift
from sim_sources.synthetic_emg import (
    FUNCTIONAL_MOTIONS,
    GRASP_PATTERNS,
    MUSCLES,
    artefact_events,
    envelopes,
    rest_artefacts,
    subject_emg,
    synthesize_emg,
)
from sim_sources.synthetic_gaze import PX_PER_DEG, synthesize_gaze
from sim_sources.synthetic_plan import MovementPlan, Physiology, Protocol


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
              rng: np.random.Generator) -> tuple[list[MovementPlan], np.ndarray, float]:
    plans: list[MovementPlan] = []
    t = proto.lead_in_s
    mu_react = rng.uniform(*phys.reaction_mean_s)
    for b, task in enumerate(tasks):
        for rep in range(1, repetitions + 1):
            dur = rng.uniform(*proto.grasp_s)
            p = MovementPlan(task, b, rep, t, t + dur)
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
    plans: tuple[MovementPlan, ...] = field(repr=False, default=())


def plan_session(subject: str = "S001", seed: int = 0, emg_fs: float = 2000.0,
                 tasks: Sequence[Task | int] | None = None, repetitions: int = 4, *,
                 physiology: Physiology | None = None, protocol: Protocol | None = None,
                 gaze_fs: float = 100.0, video_fps: float = 25.0, scene_seed: int | None = None) -> SessionPlan:
    """The session of :func:`generate_subject` without its EMG (same seed -> same timeline, gaze and scene).

    ``scene_seed``: when given, the table layouts, head motion and lighting come from it instead of ``seed``."""
    if repetitions < 1:
        raise ValueError(f"repetitions must be >= 1, got {repetitions}")
    if not emg_fs > 2 * 450.0 * 1.05:
        raise ValueError(f"emg_fs must exceed twice the 450 Hz band edge, got {emg_fs}")
    phys = physiology or Physiology()
    proto = protocol or Protocol()
    task_list = _resolve_tasks(tasks)
    plans, block_starts, duration = _timeline(task_list, repetitions, proto, phys, _rng(seed, subject, 1))
    # scene: one layout per block, the target plus distractors
    srng = _rng(seed if scene_seed is None else scene_seed, subject, 2)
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
    gaze_t, gaze_xy, gaze_valid, fixations = synthesize_gaze(plans, desc, np.arange(len(task_list)), duration, phys,
                                                   _rng(seed, subject, 3), gaze_fs)
    n = int(duration * emg_fs)
    emg_t = np.arange(n) / emg_fs
    block_of_sample = np.clip(np.searchsorted(block_starts, emg_t, side="right") - 1, 0, len(task_list) - 1)
    labels, movements = _labels(plans, emg_t, block_of_sample, task_list)
    return SessionPlan(subject, int(seed), float(emg_fs), task_list, repetitions, duration, emg_t, labels, movements,
                       gaze_t, gaze_xy, gaze_valid, fixations, scene, block_starts, tuple(plans))


# Bump whenever the generator's output for a given seed and arguments changes: caches of generated subjects (the
# demo's, the bench's) are keyed by it, so an old cache is never mistaken for the new generator's output.
GENERATOR_VERSION = 2  # 2: realistic rest (wander, flicker, bursts, artefacts)


def generate_subject(subject: str = "S001", seed: int = 0, emg_fs: float = 2000.0,
                     tasks: Sequence[Task | int] | None = None, repetitions: int = 4, *,
                     physiology: Physiology | None = None, protocol: Protocol | None = None,
                     gaze_fs: float = 100.0, video_fps: float = 25.0, n_channels: int = 12,
                     progress: Callable[[int], None] | None = None, subject_seed: int | None = None,
                     scene_seed: int | None = None, drift: Drift | None = None) -> Recording:
    """Generate one synthetic subject session.

    ``tasks``: None for the full protocol (75 tasks, ~44 min), or a subset as :class:`Task` objects or indices
    into :func:`edge.taxonomy.protocol_tasks`. ``progress(n)`` is called with the number of EMG samples done.
    Returns a :class:`Recording` with EMG (T, 12) float32 volts at ``emg_fs``, gaze at ``gaze_fs`` (its own
    clock offset), a :class:`SyntheticScene` video at ``video_fps`` (1920x1080 native), labels, movements with
    their true EMG onset/offset and first target fixation, and ground truth (fixations, masks).

    ``subject_seed``: when given, the subject's anatomy and EMG patterns (electrodes, muscles, grasp patterns)
    come from it and everything else (timeline, repetition variability, noise, gaze, scene) from ``seed``: several
    short sessions of one subject (the closed-loop subject generates one per cue). None: both from ``seed``.
    ``scene_seed``: the table layouts, head motion and lighting from it (see :func:`plan_session`).
    ``drift``: this session's electrode shift, contact / posture gains and fatigue
    (:mod:`sim_sources.synthetic_drift`); None or all zero: the plain generator, bit for bit.
    """
    if not 1 <= n_channels <= 12:
        raise ValueError(f"n_channels must be 1..12, got {n_channels}")
    phys = physiology or Physiology()
    proto = protocol or Protocol()
    plan = plan_session(subject, seed, emg_fs, tasks, repetitions, physiology=phys, protocol=proto,
                        gaze_fs=gaze_fs, video_fps=video_fps, scene_seed=scene_seed)
    plans = list(plan.plans)
    erng = _rng(seed, subject, 4)
    drift = None if drift is None or drift.none else drift
    subj = subject_emg(erng if subject_seed is None else _rng(subject_seed, subject, 4), phys, emg_fs, n_channels,
                       drift)
    block_position = np.array([t.position for t in plan.tasks])
    rrng = _rng(seed, subject, 6)  # rest activity: its own stream (the other draws are unchanged by it)
    env = envelopes(plans, plan.duration_s, subj, phys, erng, block_position, plan.block_starts, rrng)
    events = sorted(artefact_events(plans, phys, erng, n_channels, emg_fs)
                    + rest_artefacts(plan.duration_s, phys, rrng, n_channels, emg_fs), key=lambda e: e[0])
    standing = plan.labels.position == STANDING
    emg = synthesize_emg(len(plan.emg_t), emg_fs, env, lambda a, b: standing[a:b], subj, phys, events,
               _rng(seed, subject, 5), progress, drift)
    truth = GroundTruth(plan.movements, plan.fixations, plan.scene.object_mask)
    meta = {"generator": SYNTHETIC_GENERATOR, "generator_version": GENERATOR_VERSION, "seed": int(seed),
            "subject": subject,
            "tasks": [[t.grasp, t.object, t.dynamic, t.position] for t in plan.tasks], "repetitions": repetitions,
            "gaze_fs": gaze_fs, "physiology": asdict(phys), "protocol": asdict(proto)}
    if drift is not None:
        meta["drift"] = drift.to_dict()
    if subject_seed is not None:
        meta["subject_seed"] = int(subject_seed)
    return Recording(subject, emg, plan.emg_t, float(emg_fs), plan.gaze_t, plan.gaze_xy, plan.gaze_valid,
                     plan.labels, plan.scene, truth, plan.movements, meta)


def generate_rest(seconds: float, seed: int = 0, emg_fs: float = 2000.0, n_channels: int = 12, *,
                  physiology: Physiology | None = None, subject: str = "S001") -> np.ndarray:
    """(T, C) float32 volts of a synthetic subject at rest only (no movement): the generator's tonic activation
    with its rest activity and artefacts (:func:`sim_sources.synthetic_emg.rest_activity`), noise floor and
    powerline, seeded like :func:`generate_subject`."""
    phys = physiology or Physiology()
    n = int(round(seconds * emg_fs))
    subj = subject_emg(_rng(seed, subject, 4), phys, emg_fs, n_channels)
    rrng = _rng(seed, subject, 6)
    env = envelopes([], seconds, subj, phys, _rng(seed, subject, 4), np.zeros(1, np.int8), np.zeros(1), rrng)
    events = sorted(rest_artefacts(seconds, phys, rrng, n_channels, emg_fs), key=lambda e: e[0])
    return synthesize_emg(n, emg_fs, env, lambda a, b: np.zeros(b - a, bool), subj, phys, events,
                          _rng(seed, subject, 5), None)


def _labels(plans: list[MovementPlan], emg_t: np.ndarray, block_of_sample: np.ndarray,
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


__all__ = ["FUNCTIONAL_MOTIONS", "GRASP_PATTERNS", "MUSCLES", "PX_PER_DEG", "SessionPlan", "generate_rest",
           "generate_subject", "plan_session", "planned_duration", "true_labels", "truth_labels"]


def truth_labels(rec: Recording) -> Labels | None:
    """The labels to score against: :func:`true_labels` (true EMG activity) for a synthetic recording with its
    ground truth, else the recording's own labels."""
    if rec.truth is not None and rec.movements and not np.isnan(rec.movements[0].emg_onset):
        return true_labels(rec)
    return rec.labels
