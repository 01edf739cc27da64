"""Argument types and checks shared by the sub-commands, so a bad argument fails before any work starts.

Each ``type=`` function raises ``argparse.ArgumentTypeError`` (argparse prints one usage line, exit 2);
:func:`check_subject` raises :class:`peers.runtime.errors.UsageError` (the console script prints one line, exit 2).
Nothing here imports torch: the device peers use it too.

One vocabulary for every command: a recording (directory, directory of subjects, MDS1 ``.mat``, XDF) is
``--data PATH`` (:func:`add_data_argument`; older spellings stay as hidden aliases that warn), and a list is
comma-separated, ``--tasks 0,9,48`` (:func:`add_list_argument`; the older space-separated form
``--tasks 0 9 48`` is still accepted).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from peers.runtime.errors import UsageError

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


def positive_int(text: str) -> int:
    """An integer >= 1 (e.g. ``--gaze-per-message``)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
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
    check_subjects(data, None if subject is None else [subject])


def check_subjects(data: str, subjects: Sequence[str] | None) -> None:
    """UsageError unless every one of ``subjects`` (if given) is in ``data``, naming those that are: a subject
    that is not in the data is the user's error, found before any work starts. A ``data`` that cannot be listed
    is left to the loader (its RecordingError names the file)."""
    if not subjects:
        return
    # imported here, not at the top: keeps start-up fast
    from sim_sources import list_subjects
    from sim_sources.storage import RecordingError

    try:
        have = list_subjects(data)
    except RecordingError:
        return
    missing = [s for s in subjects if s not in have]
    if have and missing:
        names = ", ".join(repr(s) for s in missing)
        raise UsageError(f"no subject {names} in {data} (it holds {', '.join(have)})")


# ------------------------------------------------------------------------------------------ shared vocabulary
#: the help text's note on every list option
LIST_NOTE = "comma-separated, e.g. {example}"


def _comma_list(item: Callable[[str], Any], what: str) -> Callable[[str], list]:
    def parse(text: str) -> list:
        parts = [p.strip() for p in text.split(",")]
        if not any(parts):
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {what}, got {text!r}")
        try:
            return [item(p) for p in parts if p]
        except (ValueError, argparse.ArgumentTypeError):
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {what}, got {text!r}") from None

    parse.__name__ = f"list of {what}"
    return parse


class _FlattenList(argparse.Action):
    """``--x 1,2 3`` -> ``[1, 2, 3]``: comma-separated, the older space-separated form still accepted."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, [v for part in values for v in part])


def add_list_argument(parser: argparse.ArgumentParser | Any, *flags: str, item: Callable[[str], Any] = str,
                      what: str = "names", example: str = "a,b", help: str, optional_values: bool = False,
                      **kwargs: Any) -> argparse.Action:
    """A list option in the commands' one list syntax: comma-separated (``--tasks 0,9,48``); the older
    space-separated form (``--tasks 0 9 48``) is still accepted. ``optional_values``: the flag alone gives []."""
    kwargs.setdefault("metavar", "LIST")
    return parser.add_argument(*flags, type=_comma_list(item, what), nargs="*" if optional_values else "+",
                               action=_FlattenList, help=f"{help}; {LIST_NOTE.format(example=example)}", **kwargs)


class _DeprecatedAlias(argparse.Action):
    """An old spelling of an option or a positional: stores into the new one's ``dest`` and warns once."""

    def __init__(self, option_strings, dest, new: str = "--data", **kwargs):
        self.new = new
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        if values is None:  # the positional alias absent: argparse still calls its action (nargs="?")
            return
        old = option_string or f"the positional {self.metavar or 'PATH'}"
        print(f"{parser.prog}: {old} is deprecated, use {self.new} {values}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def add_data_argument(parser: argparse.ArgumentParser | Any, help: str, *, required: bool = True,
                      positional_alias: bool = False, old_flags: Sequence[str] = (),
                      type: Callable[[str], Any] = existing_path) -> None:
    """``--data PATH``: the recording a command reads (every command names it so).

    ``positional_alias``: ``gazegrasp CMD PATH`` (the older form) still works, hidden from ``--help``; then
    ``--data`` is checked by :func:`data_path` instead of argparse. ``old_flags`` (e.g. ``--replay``): hidden
    deprecated spellings. Both warn on stderr and store into ``args.data``.
    """
    if required and positional_alias:  # argparse cannot require it (the alias may give it): say so
        help += " (required)"
    parser.add_argument("--data", metavar="PATH", type=type, default=None, required=required and not positional_alias,
                        help=help)
    for flag in old_flags:
        parser.add_argument(flag, dest="data", metavar="PATH", type=type, action=_DeprecatedAlias,
                            default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    if positional_alias:
        parser.add_argument("data", metavar="PATH", nargs="?", type=type, action=_DeprecatedAlias, default=None,
                            help=argparse.SUPPRESS)


def data_path(args: argparse.Namespace) -> Any:
    """``args.data`` (from ``--data`` or an alias); UsageError when none was given."""
    value = getattr(args, "data", None)
    if value is None:
        raise UsageError("--data PATH is required (the recording: directory, directory of subjects, .mat, .xdf)")
    return value
