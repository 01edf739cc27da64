"""Data providers: recording readers/writers, the synthetic generator, replay drivers.

- :func:`load_recording` / :func:`list_subjects` / :func:`save_recording`: recording directory format v1
  (see :mod:`sim_sources.storage`) and MeganePro MDS1 ``S<NNN>_ex1.mat`` files (:mod:`sim_sources.mds1`);
- :func:`generate_subject`: synthetic MeganePro-like subject (:mod:`sim_sources.synthetic`);
- :class:`SyntheticScene`: the on-demand scene renderer with exact object masks (:mod:`sim_sources.scene`).
"""

from sim_sources.scene import SceneDescription, SyntheticScene
from sim_sources.storage import JpegLogVideo, list_subjects, load_recording, save_recording
from sim_sources.synthetic import Physiology, Protocol, generate_subject, true_labels

__all__ = ["JpegLogVideo", "Physiology", "Protocol", "SceneDescription", "SyntheticScene", "generate_subject",
           "list_subjects", "load_recording", "save_recording", "true_labels"]
