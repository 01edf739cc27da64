"""The names of the classifier's cues: one vocabulary for model files, the grid search, the pipeline, the wire
and every report.

- :data:`EMG` ``"emg"``: the myoelectric cue (mDWT features, exp-chi2 kernel);
- :data:`CNN` ``"cnn"``: the visual cue (the CNN feature of the fixated object, RBF kernel).

Why "cnn" and not "vision": it is the paper's name (weights w_emg and w_cnn, classifiers EMG, CNN and EMG+CNN),
the name every model file already stores for its visual cue and the grid search's default, and what the pipeline
has always put into commands. Only the wire schema's documentation once called it "vision"; decoders still
accept that spelling (:data:`LEGACY_NAMES`) and return the canonical name, so older messages and recordings read
the same as new ones. (A protocol *cue* — :class:`edge.wire.ProtocolCue` — is an instruction to the subject,
not a classifier cue.)
"""

from __future__ import annotations

EMG = "emg"
CNN = "cnn"
LEGACY_NAMES = {"vision": CNN}  # old spelling -> canonical name


def canonical_cue(name: str) -> str:
    """The canonical name of a cue (``"vision"`` -> ``"cnn"``; every other name unchanged)."""
    return LEGACY_NAMES.get(name, name)
