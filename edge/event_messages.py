"""The one conversion from the pipeline's events (:mod:`edge.pipeline`) to wire messages (:mod:`edge.wire`).

Two layers, one vocabulary each: the pipeline's :class:`edge.pipeline.GraspDecision` and
:class:`edge.pipeline.DetectedFixation` carry everything the pipeline knows; the wire's
:class:`edge.wire.GraspCommand` and :class:`edge.wire.FixationEvent` carry what subscribers need. Every
publisher converts with :func:`grasp_message` and :func:`fixation_message`, so what a field means on the wire is
decided here only:

- grasp ``t`` = the decision's ``emitted`` time (s, the fusion's clock: when it left the pipeline, what the
  actuator ages commands by); ``name`` from :data:`edge.taxonomy.GRASPS` (the id itself for an unknown id);
  ``scores`` float32 (empty for a safe command); ``cues`` as decided (:mod:`edge.cue_names`); ``source_t`` =
  ``{"local": window end on the fusion's clock, "emg": the same on the armband's clock}``, empty for a safe
  command (it answers no samples);
- fixation: ``duration`` and ``dispersion`` clamped to >= 0 (an undefined dispersion, NaN, is sent as 0),
  ``onset_id`` >= -1; ``frame_t`` and ``emitted`` stay in the pipeline.

The messages are then checked by the encoders (:func:`edge.wire.encode`), which refuse what a decoder would.
"""

from __future__ import annotations

import numpy as np

from edge import wire
from edge.pipeline import DetectedFixation, GraspDecision
from edge.taxonomy import GRASPS


def grasp_message(decision: GraspDecision, model_id: str = "") -> wire.GraspCommand:
    """The wire command for one pipeline decision, tagged with the ``model_id`` that made it."""
    scores = np.zeros(0, np.float32) if decision.scores is None else np.asarray(decision.scores, np.float32)
    source_t = {} if decision.safe else {"local": float(decision.t), "emg": float(decision.device_t)}
    grasp = int(decision.grasp)
    name = GRASPS[grasp] if 0 <= grasp < len(GRASPS) else str(grasp)
    return wire.GraspCommand(decision.seq, float(decision.emitted), grasp, name, scores, tuple(decision.cues),
                             model_id, source_t)


def fixation_message(fixation: DetectedFixation) -> wire.FixationEvent:
    """The wire event for one detected fixation."""
    return wire.FixationEvent(fixation.id, fixation.t, max(fixation.duration, 0.0), fixation.x, fixation.y,
                              max(float(np.nan_to_num(fixation.dispersion)), 0.0), max(fixation.onset_id, -1))
