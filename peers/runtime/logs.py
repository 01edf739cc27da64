"""Diagnostic messages of the ``gazegrasp`` commands through the standard :mod:`logging` module.

Every module of the shell logs to ``logging.getLogger(__name__)``; the console script configures one handler
on stderr that writes the bare message (the lines people and tests already read: the router's ready line, a
peer's "no router reached" warning). Command output meant for stdout (``--json``, ``train``, ``inspect``) and the
console script's one-line usage errors are not log messages.

The level: ``gazegrasp --log-level LEVEL COMMAND ...`` or ``gazegrasp COMMAND --log-level LEVEL ...``, else
``$GAZEGRASP_LOG_LEVEL``, else INFO. An explicit ``--log-level`` is exported in ``$GAZEGRASP_LOG_LEVEL`` so the
peers a command starts (``demo``, ``bench``) log at the same level. It applies to the project's own loggers
(``peers``, ``edge``, ``sim_sources``); other libraries' loggers stay at WARNING or above, so DEBUG does not
bury the project's lines under theirs.
"""

from __future__ import annotations

import logging
import os
import sys

ENV = "GAZEGRASP_LOG_LEVEL"
LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
DEFAULT = "INFO"
#: the project's top-level packages, whose loggers follow --log-level
PROJECT_LOGGERS = ("peers", "edge", "sim_sources")


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at emit time (pytest's capsys swaps it between tests)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property  # type: ignore[override]
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


_handler: logging.Handler | None = None


def parse_level(text: str) -> str:
    """``debug``/``INFO``/... -> the canonical level name; ``ValueError`` naming the choices otherwise."""
    name = str(text).strip().upper()
    if name not in LEVELS:
        raise ValueError(f"log level {text!r} is not one of {', '.join(LEVELS)}")
    return name


def configure(level: str | None = None) -> str:
    """Route the project's log records to stderr, bare messages, at ``level`` (default: ``$GAZEGRASP_LOG_LEVEL``,
    else INFO; an unknown name in the environment falls back to INFO). Idempotent: one handler, however many
    times it is called. Returns the level name in effect."""
    global _handler
    if level is None:
        try:
            level = parse_level(os.environ.get(ENV, DEFAULT))
        except ValueError:
            level = DEFAULT
    name = parse_level(level)
    value = logging.getLevelName(name)
    root = logging.getLogger()
    if _handler is None:
        _handler = _StderrHandler()
        _handler.setFormatter(logging.Formatter("%(message)s"))
        root.addHandler(_handler)
    root.setLevel(max(value, logging.WARNING))
    for logger in PROJECT_LOGGERS:
        logging.getLogger(logger).setLevel(value)
    return name
