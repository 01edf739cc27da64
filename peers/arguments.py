"""Argument types and checks shared by the sub-commands, so a bad argument fails before any work starts.

Each ``type=`` function raises ``argparse.ArgumentTypeError`` (argparse prints one usage line, exit 2);
:func:`check_subject` raises :class:`peers.errors.UsageError` (the console script prints one line, exit 2).
Nothing here imports torch: the device peers use it too.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from peers.errors import UsageError

#: the CNN backbones of :mod:`edge.backbones` (kept here so argument parsing does not import torch;
#: a test checks both lists agree)
BACKBONE_NAMES = ("efficientnet-lite0", "vgg16-pool5", "vgg16-fc7")
DEFAULT_BACKBONE = "efficientnet-lite0"
GRID_NAMES = ("paper", "small")


def positive_float(text: str) -> float:
    """A finite float > 0 (e.g. ``--speed``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def grid_name(text: str) -> str:
    """``paper``, ``small`` or a readable JSON file of grid fields."""
    if text in GRID_NAMES:
        return text
    path = Path(text)
    if path.suffix != ".json":
        raise argparse.ArgumentTypeError(f"unknown grid {text!r}; choose {' or '.join(GRID_NAMES)}, or a .json file")
    try:
        fields = json.loads(path.read_text())
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read grid file {text}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"grid file {text} is not valid JSON ({exc})") from None
    if not isinstance(fields, dict):
        raise argparse.ArgumentTypeError(f"grid file {text} must hold a JSON object of grid fields")
    return text


def existing_path(text: str) -> str:
    """A path that exists (a recording directory, a directory of subjects, a file)."""
    if not Path(text).exists():
        raise argparse.ArgumentTypeError(f"{text}: no such file or directory")
    return text


def add_backbone_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backbone", choices=BACKBONE_NAMES, default=None,
                        help=f"CNN backbone of the visual cue: {', '.join(BACKBONE_NAMES)} "
                             f"(default {DEFAULT_BACKBONE})")


def add_grid_argument(parser: argparse.ArgumentParser, default: str) -> None:
    parser.add_argument("--grid", type=grid_name, default=default,
                        help=f"hyper-parameter grid: paper (the paper's IV-B grid), small (a quick one), or a JSON "
                             f"file of grid fields (default {default})")


def check_subject(data: str, subject: str | None) -> None:
    """UsageError unless ``subject`` (if given) is one of the subjects in ``data``."""
    if subject is None:
        return
    from sim_sources import list_subjects

    subjects = list_subjects(data)
    if subjects and subject not in subjects:
        raise UsageError(f"no subject {subject!r} in {data} (it holds {', '.join(subjects)})")
