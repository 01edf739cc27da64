"""The one conversion from pipeline events to wire messages (edge.event_messages), through the real encoders."""

import math

import numpy as np
import pytest

from edge import wire
from edge.cue_names import CNN, EMG, canonical_cue
from edge.event_messages import fixation_message, grasp_message
from edge.pipeline import DetectedFixation, GraspDecision
from edge.taxonomy import GRASPS


def _decision(**kw):
    fields = dict(seq=5, t=100.25, grasp=3, raw_grasp=4, cues=(EMG, CNN), status="ok", safe=False, fixation_id=2,
                  score=0.8, arrival=100.26, emitted=100.27, scores=np.linspace(-1, 1, len(GRASPS)),
                  device_t=3.25)
    fields.update(kw)
    return GraspDecision(**fields)


def test_grasp_decision_becomes_a_command():
    msg = grasp_message(_decision(), "model-1")
    back = wire.decode(wire.encode(msg))
    assert isinstance(back, wire.GraspCommand)
    assert (back.seq, back.t, back.grasp, back.name, back.cues, back.model_id) == \
        (5, 100.27, 3, GRASPS[3], ("emg", "cnn"), "model-1")
    assert back.source_t == {"local": 100.25, "emg": 3.25}
    np.testing.assert_array_equal(back.scores, np.linspace(-1, 1, len(GRASPS)).astype(np.float32))


def test_safe_decision_answers_no_samples():
    msg = grasp_message(_decision(cues=(), status="armband_stale", safe=True, fixation_id=None, score=math.nan,
                                  arrival=math.nan, scores=None, device_t=math.nan))
    back = wire.decode(wire.encode(msg))
    assert back.source_t == {} and back.cues == () and back.scores.size == 0 and back.model_id == ""


def test_unknown_grasp_id_is_named_by_its_number_and_out_of_range_is_refused():
    assert grasp_message(_decision(grasp=len(GRASPS))).name == str(len(GRASPS))
    with pytest.raises(wire.WireError, match="grasp.grasp"):
        wire.encode(grasp_message(_decision(grasp=300)))
    with pytest.raises(wire.WireError, match="source_t"):  # a live decision without its armband time
        wire.encode(grasp_message(_decision(device_t=math.nan)))


def test_detected_fixation_becomes_a_fixation_event():
    fix = DetectedFixation(7, 50.0, 0.3, 0.45, 1.2, 0.02, frame_t=49.98, emitted=50.31, onset_id=3)
    back = wire.decode(wire.encode(fixation_message(fix)))
    assert back == wire.FixationEvent(7, 50.0, 0.3, 0.45, 1.2, 0.02, 3)


def test_fixation_clamps_what_the_wire_cannot_carry():
    fix = DetectedFixation(7, 50.0, -1e-9, 0.45, 0.5, math.nan, frame_t=None, emitted=50.31, onset_id=-5)
    back = wire.decode(wire.encode(fixation_message(fix)))
    assert (back.duration, back.dispersion, back.onset_id) == (0.0, 0.0, -1)


def test_cue_names_are_one_vocabulary():
    assert (EMG, CNN) == ("emg", "cnn")
    assert canonical_cue("vision") == CNN and canonical_cue(EMG) == EMG and canonical_cue("other") == "other"
