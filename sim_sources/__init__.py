"""Data providers: recording readers/writers, the synthetic generator, replay drivers.

- :func:`load_recording` / :func:`list_subjects` / :func:`save_recording`: recording directory format v1
  (see :mod:`sim_sources.storage`) and MeganePro MDS1 ``S<NNN>_ex1.mat`` files (:mod:`sim_sources.mds1`);
- :func:`generate_subject`: synthetic MeganePro-like subject (:mod:`sim_sources.synthetic`);
- :class:`SyntheticScene`: the on-demand scene renderer with exact object masks (:mod:`sim_sources.scene`).
"""

from collections.abc import Mapping
from importlib import import_module
from typing import Any

#: ``meta["generator"]`` of the recordings :func:`generate_subject` makes (saved with them in meta.json)
SYNTHETIC_GENERATOR = "sim_sources.synthetic"


def is_synthetic(meta: Mapping[str, Any]) -> bool:
    """Whether a recording's ``meta`` says the synthetic generator made it (real recordings never do)."""
    return str(meta.get("generator", "")) == SYNTHETIC_GENERATOR


# Exports are imported lazily (PEP 562): device peers import sim_sources.replay without paying for scipy.
_EXPORTS = {"SceneDescription": "sim_sources.scene", "SyntheticScene": "sim_sources.scene",
            "JpegLogVideo": "sim_sources.storage", "list_subjects": "sim_sources.storage",
            "load_recording": "sim_sources.storage", "save_recording": "sim_sources.storage",
            "Physiology": "sim_sources.synthetic_plan", "Protocol": "sim_sources.synthetic_plan",
            "generate_subject": "sim_sources.synthetic", "true_labels": "sim_sources.synthetic"}

__all__ = ["SYNTHETIC_GENERATOR", "JpegLogVideo", "Physiology", "Protocol", "SceneDescription", "SyntheticScene",
           "generate_subject", "is_synthetic", "list_subjects", "load_recording", "save_recording", "true_labels"]


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'sim_sources' has no attribute {name!r}")
    value = getattr(import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
