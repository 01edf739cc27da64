"""The glasses drivers on the command line: listed with their options and extras; a missing library or a bad
option is one line on stderr and exit 2."""

import importlib.util
import subprocess
import sys

import pytest

from peers.runtime.loopback import PEER_ENV


def _run(*args):
    return subprocess.run([sys.executable, "-m", "peers.cli", "glasses", *args], capture_output=True, text=True,
                          env=PEER_ENV, timeout=60)


def test_driver_list_shows_the_glasses_drivers():
    out = _run("--driver", "list")
    assert out.returncode == 0, out.stderr
    for name, extra in (("tobii-g2", None), ("pupil-core", "pupil"), ("neon", "neon"), ("lsl", "lsl")):
        line = next(li for li in out.stdout.splitlines() if li.strip().startswith(name + " "))
        assert (f"gazegrasp[{extra}]" in line) if extra else ("needs" not in line)
    assert "min_confidence" in out.stdout and "layout" in out.stdout


def test_driver_usage_errors_are_one_line():
    bad = _run("--driver", "pupil-core", "--driver-opt", "port=fifty", "--frames", "off")
    assert bad.returncode == 2 and "port='fifty'" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    layout = _run("--driver", "lsl", "--driver-opt", "layout=tobii", "--frames", "off")
    assert layout.returncode == 2 and "layout" in layout.stderr
    if importlib.util.find_spec("pupil_labs") is not None:
        pytest.skip("pupil-labs-realtime-api is installed")
    neon = _run("--driver", "neon")
    assert neon.returncode == 2 and "gazegrasp[neon]" in neon.stderr
    assert len(neon.stderr.strip().splitlines()) == 1, neon.stderr
