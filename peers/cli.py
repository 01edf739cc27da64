"""The ``gazegrasp`` console script: one entry point, one sub-command per module.

Each sub-command lives in its own module exposing ``add_arguments(parser)`` and ``main(args) -> int``.
Modules are imported only when their command runs, so a device peer never pays for torch or the
vision stack at start-up. ``--log-level LEVEL`` (before the command, or among its options) sets the level of
the diagnostic messages on stderr (:mod:`peers.runtime.logs`).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from peers.runtime import logs
from peers.runtime.errors import RuntimeFailure, UsageError

LOG = logging.getLogger("peers.cli")  # not __name__: it is "__main__" under python -m peers.cli

#: command name -> (module, one-line help). Order is the order shown by ``gazegrasp --help``.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("peers.commands.demo", "run the whole system on loopback with a synthetic subject (the main job)"),
    "synth": ("peers.commands.synth", "generate synthetic MeganePro-like recordings"),
    "inspect": ("peers.commands.inspect", "summarize a recording (synthetic directory or MDS1 .mat)"),
    "import": ("peers.commands.import_segments", "import a real dataset (one file per repetition x class)"),
    "fixations": ("peers.commands.fixations", "run the online fixation detector over a recording"),
    "onsets": ("peers.commands.onsets", "grasp-onset times and false-onset / detection rates on any data"),
    "show-fixation": ("peers.commands.show_fixation", "draw frame, gaze, segmentation and patch to a PNG"),
    "vision-eval": ("peers.commands.vision_eval", "measure segmentation IoU and CNN feature quality"),
    "train": ("peers.commands.train", "train a multi-cue KRLS model for one subject"),
    "evaluate": ("peers.commands.evaluate", "run the paper's evaluation protocol and write a report"),
    "router": ("peers.router", "run a Zenoh router (no zenohd needed)"),
    "armband": ("peers.armband", "EMG armband peer (replay or device driver)"),
    "glasses": ("peers.glasses", "gaze glasses peer: gaze, scene frames, frame queries"),
    "fusion": ("peers.fusion", "fusion peer: the paper's pipeline online, publishes grasp commands"),
    "actuator": ("peers.actuator", "prosthesis actuator peer: follows grasp commands, fails safe"),
    "record": ("peers.recorder", "record every stream of a user to disk, crash-safe"),
    "monitor": ("peers.monitor", "live terminal view of peers, rates, clocks and rejections"),
    "certs": ("peers.commands.certs", "create a CA and per-device certificates and access rules"),
    "bench": ("peers.commands.bench", "measure end-to-end performance figures"),
    "protocol": ("peers.protocol", "run an acquisition protocol: cue the subject, publish the cues"),
    "push-model": ("peers.commands.push_model", "send a model file to the running fusion peer (live swap)"),
    "recalibrate": ("peers.commands.recalibrate", "update a model with a new session's first repetitions"),
    "lsl-bridge": ("peers.lsl_bridge", "republish a user's streams as LSL outlets (LabRecorder, XDF)"),
    "dashboard": ("peers.dashboard", "live web dashboard: peers, EMG and onsets, scene and fixation, grasps"),
    "export": ("peers.commands.export", "write a recorded session as MCAP with ROS 2 schemas (Foxglove, ros2 bag)"),
    "ros2": ("peers.ros2", "grasp commands and hand as ROS 2 topics over Zenoh (rmw_zenoh's wire format)"),
}


def _usage() -> str:
    width = max(len(name) for name in COMMANDS)
    lines = ["usage: gazegrasp [--log-level LEVEL] COMMAND [options]", "", "commands:"]
    lines += [f"  {name.ljust(width)}  {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "Run 'gazegrasp COMMAND --help' for a command's options; 'gazegrasp --version' for the version.",
              f"--log-level {'|'.join(logs.LEVELS)}: diagnostic messages on stderr (default ${logs.ENV} or "
              f"{logs.DEFAULT}).",
              "Exit codes: 0 success, 1 runtime failure, 2 usage error, 130 interrupted."]
    return "\n".join(lines)


def version() -> str:
    # imported here, not at the top: keeps start-up fast
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("gazegrasp")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "unknown (not installed)"


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error (the usage block of a big command buries the message): exit 2.

    Prefix matching is off: with it, ``evaluate --test X`` silently meant ``--test-repetition X``.
    """

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _is_data_error(exc: BaseException) -> bool:
    """A RecordingError or ModelError (checked without importing their modules: one holds torch)."""
    kinds = [getattr(sys.modules.get(mod), cls, None) for mod, cls in
             (("edge.recording", "RecordingError"), ("edge.model_io", "ModelError"))]
    return any(k is not None and isinstance(exc, k) for k in kinds)


def _log_level_type(text: str) -> str:
    try:
        return logs.parse_level(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _global_log_level(argv: list[str]) -> tuple[str | None, list[str]]:
    """``--log-level LEVEL`` / ``--log-level=LEVEL`` before the command name: (level, the rest)."""
    if argv and argv[0] == "--log-level":
        if len(argv) < 2:
            raise ValueError("--log-level needs a level")
        return logs.parse_level(argv[1]), argv[2:]
    if argv and argv[0].startswith("--log-level="):
        return logs.parse_level(argv[0].partition("=")[2]), argv[1:]
    return None, argv


def _set_log_level(level: str | None) -> None:
    """Configure logging; an explicit level is exported so the peers this command starts use it too."""
    if level is not None:
        os.environ[logs.ENV] = level
    logs.configure(level)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        level, argv = _global_log_level(argv)
    except ValueError as exc:
        print(f"gazegrasp: error: {exc} (see gazegrasp --help)", file=sys.stderr)
        return 2
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] in ("-V", "--version"):
        print(f"gazegrasp {version()}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"gazegrasp: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module_name, help_ = COMMANDS[name]
    _set_log_level(level)

    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and (exc.name == module_name or module_name.startswith(exc.name + ".")):
            print(f"gazegrasp: command {name!r} is not available in this installation", file=sys.stderr)
            return 2
        raise
    parser = OneLineParser(prog=f"gazegrasp {name}", description=help_)
    module.add_arguments(parser)
    parser.add_argument("--log-level", type=_log_level_type, default=None, metavar="LEVEL",
                        help=f"diagnostic messages on stderr from LEVEL up: {', '.join(logs.LEVELS)} "
                             f"(default ${logs.ENV} or {logs.DEFAULT})")
    try:
        args = parser.parse_args(rest)
    except SystemExit as exc:  # --help (0) or a usage error (2): already printed
        return int(exc.code or 0)
    if args.log_level is not None:
        _set_log_level(args.log_level)
    LOG.debug("gazegrasp %s %s: pid %d, log level %s", version(), name, os.getpid(),
              logging.getLevelName(logging.getLogger("peers").getEffectiveLevel()))
    try:
        return int(module.main(args) or 0)
    except UsageError as exc:
        print(f"gazegrasp {name}: {exc}", file=sys.stderr)
        return 2
    except RuntimeFailure as exc:
        print(f"gazegrasp {name}: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        if not _is_data_error(exc):
            raise
        print(f"gazegrasp {name}: {exc}", file=sys.stderr)  # a file that cannot be used: one line
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
