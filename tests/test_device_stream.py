"""The pure parts of the armband drivers (edge.device_stream) and the armband driver registry entries."""

import subprocess
import sys

import numpy as np
import pytest

from edge.device_stream import EmgAssembler, Float32Frames, GridClock, SampleIndexer, parse_channels
from peers.drivers import available, describe, require
from peers.runtime.errors import UsageError


def test_parse_channels():
    assert parse_channels("1-12", 16) == list(range(12))
    assert parse_channels("1,3,5-6,3", 16) == [0, 2, 4, 5]
    for bad in ("0-3", "5-2", "17", "", "a"):
        with pytest.raises(ValueError):
            parse_channels(bad, 16)


def test_float32_frames_reassemble_samples_split_anywhere():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(50, 16)).astype("<f4")
    data = values.tobytes()
    cuts = np.sort(rng.integers(0, len(data), 30))
    frames = Float32Frames(16)
    got = [frames.feed(part.tobytes()) for part in np.split(np.frombuffer(data, np.uint8), cuts)]
    np.testing.assert_array_equal(np.concatenate(got), values)
    assert frames.pending == 0
    frames.feed(data[:100])  # one whole sample (64 bytes) and 36 bytes of the next
    assert frames.pending == 36 and frames.reset() == 36 and frames.pending == 0


def test_grid_clock_follows_least_delayed_arrivals_and_steps_slowly():
    fs = 1000.0
    grid = GridClock(fs, window_s=10.0, max_step=0.25)
    rng = np.random.default_rng(1)
    t_true0 = 100.0
    out = []
    for b in range(200):  # blocks of 10 samples arriving 0.1-3 ms after their last sample
        k = np.arange(b * 10, b * 10 + 10)
        arrival = t_true0 + k[-1] / fs + rng.uniform(1e-4, 3e-3)
        out.append(grid.stamp(k, arrival))
    t = np.concatenate(out)
    true = t_true0 + np.arange(len(t)) / fs
    assert np.all(np.diff(t) > 0)
    assert np.abs(t[-500:] - true[-500:]).max() < 3e-4  # converged to the least-delayed delivery
    steps = np.diff([o[0] for o in out]) - 10 / fs
    assert np.abs(steps).max() <= 0.25 / fs + 1e-12


@pytest.mark.parametrize("ppm", [-50.0, 50.0])
def test_grid_clock_error_with_a_crystal_off_the_nominal_rate(ppm):
    """A device 50 ppm faster or slower than its nominal rate: the error stays below window x rate error."""
    fs = 1925.926
    true_fs = fs * (1 + ppm * 1e-6)
    grid = GridClock(fs, window_s=10.0)
    rng = np.random.default_rng(2)
    errs = []
    for b in range(3000):  # 30 s of 10 ms blocks
        k = np.arange(b * 19, b * 19 + 19)
        t = grid.stamp(k, 5.0 + k[-1] / true_fs + rng.uniform(1e-4, 2e-3))
        errs.append(np.abs(t - (5.0 + k / true_fs)).max())
    assert max(errs[1000:]) < 10.0 * 50e-6 + 5e-4


def test_sample_indexer_gaps_and_backwards():
    idx = SampleIndexer(fs=100.0, gap_s=0.05)
    t = np.array([0.0, 0.01, 0.021, 0.029, 0.2, 0.19, 0.21])
    k, ok = idx.index(t)
    assert ok.tolist() == [True, True, True, True, True, False, True]
    assert k[ok].tolist() == [0, 1, 2, 3, 20, 22]  # jitter absorbed; a 171 ms step is 17 missing samples
    assert idx.gaps == 1 and idx.gap_samples == 16


def test_assembler_rejects_and_splits():
    fs = 100.0
    asm = EmgAssembler(fs, 2, max_abs_v=1.0)
    t = 10.0 + np.arange(10) / fs
    x = np.zeros((10, 2))
    x[3, 1] = np.nan
    x[6, 0] = 5.0
    chunks = asm.feed(x, t)
    assert [c.n_samples for c in chunks] == [3, 2, 3]
    assert [c.seq for c in chunks] == [0, 1, 2]
    assert chunks[1].t0 == t[4]
    assert asm.counts["rejected_nan"] == 1 and asm.counts["rejected_range"] == 1 and asm.counts["gaps"] == 0
    # backwards and repeated times are refused; a 100 ms step over them is one gap of 9 - 2 missing samples
    more = asm.feed(np.zeros((4, 2)), np.array([t[5], t[9], t[9] + 0.1, t[9] + 0.11]))
    assert asm.counts["rejected_backwards"] == 2
    assert [c.t0 for c in more] == [t[9] + 0.1] and more[0].n_samples == 2
    assert asm.counts["gaps"] == 1 and asm.counts["gap_samples"] == 7
    assert asm.feed(np.zeros((2, 3)), t[:2]) == [] and asm.counts["rejected_shape"] == 2
    # samples the caller refused break the run without counting a gap
    refused = np.array([False, True, False])
    out = asm.feed(np.zeros((3, 2)), t[9] + 0.14 + np.arange(3) / fs, refused)
    assert [c.n_samples for c in out] == [1, 1] and asm.counts["gaps"] == 1


def test_armband_drivers_listed_with_extras_and_options():
    drivers = available("armband")
    assert {"trigno", "lsl", "brainflow"} <= set(drivers)
    text = describe("armband")
    assert "pip install 'gazegrasp[lsl]'" in text and "pip install 'gazegrasp[brainflow]'" in text
    for opt in ("cmd_port", "emg_port", "channels", "unit", "serial_port", "board"):
        assert opt in text
    proc = subprocess.run([sys.executable, "-m", "peers.cli", "armband", "--driver", "list"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "trigno" in proc.stdout and "brainflow" in proc.stdout


def test_missing_library_names_the_extra():
    with pytest.raises(UsageError, match=r"gazegrasp\[lsl\]"):
        require("pylsl_not_installed_here", "lsl", "lsl")


def test_brainflow_imports_without_pkg_resources():
    """brainflow 5.24 would import pkg_resources (absent with setuptools >= 81); our import avoids it."""
    pytest.importorskip("brainflow")
    code = ("import sys, brainflow; from peers.drivers.brainflow_board import import_brainflow; "
            "bf = import_brainflow(); "  # brainflow imported before: still fine
            "bf.BoardShim.get_sampling_rate(-1); print('pkg_resources' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "False", proc.stderr


def test_driver_usage_errors_are_one_line(capsys):
    from peers.cli import main

    for args in (["--driver", "brainflow"], ["--driver", "brainflow", "--driver-opt", "board=nosuchboard"],
                 ["--driver", "lsl", "--driver-opt", "unit=furlongs"],
                 ["--driver", "lsl", "--driver-opt", "channels=3-1"],
                 ["--driver", "brainflow", "--driver-opt", "board=synthetic", "--driver-opt", "channels=1-17"],
                 ["--driver", "lsl", "--driver-opt", "name=", "--driver-opt", "type="],
                 ["--driver", "trigno", "--driver-opt", "channels=0-3"],
                 ["--driver", "trigno", "--driver-opt", "cmd_port=abc"],
                 ["--driver", "trigno", "--driver-opt", "bogus=1"]):
        assert main(["armband", *args]) == 2, args
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, (args, err)
