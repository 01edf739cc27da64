"""Writing a file atomically: readers see the old file or the whole new one, never a partial write.

The data goes to a temporary file in the target's directory, is flushed to disk (``fsync``) and renamed over the
target (``os.replace``, atomic on POSIX); on an error the temporary file is removed and the target is untouched.
Used by every writer of files that are read back later (model files, evaluation jobs, feature caches, backbone
weights, a recording's ``meta.json``).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary path beside ``path`` for the block to write; renamed over ``path`` when the block ends without
    an error. ``suffix`` ends the temporary name (``.tmp.npz``: ``np.savez`` appends ``.npz`` otherwise)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name, suffix=suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (module doc); the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)
