"""Model files on disk: the shell around :mod:`edge.model_io`'s bytes format (which does no I/O).

- ``save_model(model, path) -> Path``: atomic write (temp file + rename; the ``.npz`` suffix is not added);
- ``load_model(path) -> GraspModel``: read and validate (:class:`edge.model_io.ModelError` naming the file for
  a missing, unreadable or invalid one).
"""

from __future__ import annotations

import os
from pathlib import Path

from edge.model_io import GraspModel, ModelError, load_model_bytes, model_bytes
from sim_sources.atomic_files import atomic_write_bytes


def save_model(model: GraspModel, path: str | os.PathLike) -> Path:
    """Write ``model`` to ``path`` atomically; ``model.info["model_id"]`` is set to the file's content hash."""
    data = model_bytes(model)
    return atomic_write_bytes(path, data)


def load_model(path: str | os.PathLike) -> GraspModel:
    """Read and validate a model written by :func:`save_model`."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ModelError(f"{path}: no such model file") from None
    except OSError as exc:
        raise ModelError(f"{path}: cannot read ({exc.strerror})") from None
    return load_model_bytes(data, str(path))
