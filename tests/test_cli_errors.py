"""Usage errors are one line and exit 2 before any work; unusable files are one line and exit 1."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def run(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "peers.cli", *argv], capture_output=True, text=True, timeout=60)


def one_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if not ln.startswith("usage:") and ln.strip()]
    assert len(lines) == 1, text
    assert "Traceback" not in text
    return lines[0]


@pytest.mark.parametrize("argv, needle", [
    (["demo", "--speed", "-1"], "--speed: must be a finite number > 0"),
    (["demo", "--speed", "0"], "--speed"),
    (["armband", "--replay", "/no/such/dir"], "no such file or directory"),
    (["glasses", "--driver", "replay_fixtures:glasses", "--speed", "nan"], "--speed"),
    (["train", "--data", "/no/such/dir", "--out", "m.npz"], "--data"),
    (["vision-eval", "--data", ".", "--backbone", "resnet"], "invalid choice: 'resnet'"),
    (["evaluate", "--data", ".", "--out", "o", "--grid", "huge"], "unknown grid 'huge'"),
    (["evaluate", "--data", ".", "--out", "o", "--grid", "missing.json"], "cannot read grid file"),
    (["armband", "--driver", "no-such-driver"], "unknown armband driver 'no-such-driver'"),
    (["synth", "--out", "o", "--tasks", "999"], "task indices must be in 0.."),
    (["synth", "--out", "o", "--emg-fs", "500"], "--emg-fs must exceed 945 Hz"),
    (["armband", "--driver", "list", "--driver-opt", "novalue"], None),  # list wins: nothing to check
])
def test_usage_errors_are_one_line_exit_2_before_any_work(argv, needle):
    r = run(*argv)
    if needle is None:
        assert r.returncode == 0 and "drivers" in r.stdout
        return
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert needle in one_line(r.stderr)  # the only line: no work was started first (demo logs each peer it starts)


def test_unknown_subject_and_broken_recording(small_recording_dir, tmp_path):
    r = run("train", "--data", str(small_recording_dir), "--subject", "S999", "--out", str(tmp_path / "m.npz"))
    assert r.returncode == 2 and "no subject 'S999'" in one_line(r.stderr)
    bad = tmp_path / "S001"
    bad.mkdir()
    (bad / "meta.json").write_text(json.dumps({"format": "gazegrasp-recording", "version": 7}))
    r = run("inspect", "--data", str(bad))
    assert r.returncode == 1 and "version" in one_line(r.stderr)


@pytest.mark.parametrize("argv", [["fixations"], ["show-fixation", "--time", "1", "--out", "x.png"],
                                  ["vision-eval", "--no-features"]])
def test_recording_commands_report_a_broken_recording_as_one_line_exit_1(argv, tmp_path):
    bad = tmp_path / "S001"
    bad.mkdir()
    (bad / "meta.json").write_text(json.dumps({"format": "gazegrasp-recording", "version": 7}))
    r = run(argv[0], "--data", str(bad), *argv[1:])
    assert r.returncode == 1, (r.returncode, r.stderr)
    assert one_line(r.stderr).startswith(f"gazegrasp {argv[0]}: ") and "version" in r.stderr


@pytest.mark.parametrize("command", ["fusion", "push-model"])
def test_model_commands_missing_file_exit_2_unusable_file_exit_1(command, tmp_path):
    def model_arg(path):
        return ["--model", str(path)] if command == "fusion" else [str(path)]

    missing = run(command, *model_arg(tmp_path / "none.npz"))
    assert missing.returncode == 2 and "none.npz" in one_line(missing.stderr), missing.stderr
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"PK\x03\x04 not a model")
    r = run(command, *model_arg(corrupt), "-l", "tcp/127.0.0.1:0", "--no-multicast-scouting")
    assert r.returncode == 1 and one_line(r.stderr).startswith(f"gazegrasp {command}: "), r.stderr
    assert "allow_pickle" not in r.stderr


def test_version_and_exit_code_convention():
    r = run("--version")
    assert r.returncode == 0 and r.stdout.startswith("gazegrasp ")
    r = run("--help")
    assert r.returncode == 0 and "2 usage error" in r.stdout


def test_backbone_names_match_the_registry():
    from edge.backbones import BACKBONES, DEFAULT_BACKBONE
    from peers.runtime.arguments import BACKBONE_NAMES
    from peers.runtime.arguments import DEFAULT_BACKBONE as ARG_DEFAULT

    assert set(BACKBONE_NAMES) == set(BACKBONES) and ARG_DEFAULT == DEFAULT_BACKBONE


def test_vision_eval_refuses_a_backbone_that_is_not_installed_before_any_work(small_recording_dir):
    from sim_sources.backbone_weights import available_backbones

    if "vgg16-fc7" in available_backbones():
        pytest.skip("vgg16-fc7 weights are installed here")
    r = run("vision-eval", "--data", str(small_recording_dir), "--backbone", "vgg16-fc7")
    assert r.returncode == 2 and "vgg16-fc7 is not installed" in one_line(r.stderr)


@pytest.mark.parametrize("command", [
    ["evaluate", "--subjects", "S001,S999"],
    ["train", "--subject", "S999"],
    ["armband", "--subject", "S999"],
    ["glasses", "--subject", "S999"],
    ["fixations", "--subject", "S999"],
    ["inspect", "--subject", "S999"],
])
def test_a_subject_not_in_the_data_is_a_usage_error_before_any_work(command, small_recording_dir, tmp_path):
    out = tmp_path / "out"
    argv = [command[0], "--data", str(small_recording_dir.parent), *command[1:]]
    if command[0] in ("evaluate", "train"):
        argv += ["--out", str(out / "m.npz" if command[0] == "train" else out)]
    r = run(*argv)
    assert r.returncode == 2, (r.returncode, r.stderr)
    line = one_line(r.stderr)
    assert "no subject 'S999'" in line and "S001" in line  # names what exists
    assert not out.exists()  # nothing written


def test_long_options_are_never_abbreviated():
    # with argparse's prefix matching, `evaluate --test-rep 1` silently meant --test-repetition
    r = run("evaluate", "--data", ".", "--out", "o", "--test-rep", "1")
    assert r.returncode == 2 and "unrecognized arguments: --test-rep" in one_line(r.stderr)


def test_train_tick_budget_is_checked_and_inspect_reports_the_tick_cost(emg_model):
    r = run("train", "--data", ".", "--out", "m.npz", "--tick-budget", "0")
    assert r.returncode == 2 and "expected a row count >= 1 or 'all'" in one_line(r.stderr)
    r = run("inspect", "--model", str(emg_model), "--json")
    assert r.returncode == 0, r.stderr
    cost = json.loads(r.stdout)["tick_cost"]
    assert cost["rows"]["fallback"] > 0 and cost["us_p50"] > 0 and cost["ticks_measured"] > 0
