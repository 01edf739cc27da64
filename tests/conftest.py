"""Shared fixtures: a small synthetic recording (4 tasks x 4 repetitions, ~2.3 min) in memory and on disk, an
EMG-only model trained on it, and a loopback Zenoh router per test module.

Tasks: medium wrap / bottle (seated), tripod / bottle (seated), prismatic pinch / clothespin (standing),
power sphere / ball functional "move the ball" (standing): both positions, a functional task, and the
EMG-confusable tripod / prismatic pinch pair.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# liblsl reads this when pylsl is first imported (here and in every peer process a test spawns).
os.environ.setdefault("LSLAPICFG", str(Path(__file__).with_name("lsl_api.cfg")))

SMALL_TASKS = (0, 9, 48, 67)  # indices into edge.taxonomy.protocol_tasks()


@pytest.fixture(scope="session")
def small_recording():
    from sim_sources import generate_subject

    return generate_subject("S001", seed=1, emg_fs=2000.0, tasks=SMALL_TASKS, repetitions=4)


@pytest.fixture(scope="session")
def small_recording_dir(small_recording, tmp_path_factory):
    from sim_sources import save_recording

    return save_recording(small_recording, tmp_path_factory.mktemp("recording") / "S001")


@pytest.fixture(scope="module")
def emg_model(small_recording, tmp_path_factory):
    """An EMG-only model file (small grid) trained on repetitions 1-3 of :func:`small_recording`."""
    from peers.runtime.model_files import save_model
    from peers.runtime.training import train_recording

    model = train_recording(small_recording, "small", vision=False, repetitions=[1, 2, 3])
    return save_model(model, tmp_path_factory.mktemp("model") / "emg.npz")


@pytest.fixture(scope="module")
def router():
    """A Zenoh router on a free loopback port (``peers.runtime.loopback.Router``), one per test module."""
    from peers.runtime.loopback import Router

    with Router() as r:
        yield r
