"""Errors the ``gazegrasp`` console script turns into one line on stderr and an exit code.

Exit codes, the same for every command: 0 success, 1 runtime failure (the work was tried and failed),
2 usage error (bad arguments or a missing optional dependency: nothing was started), 130 interrupted.
"""

from __future__ import annotations


class UsageError(Exception):
    """The command cannot run as asked (bad argument, unknown name, missing extra): exit 2, one line."""


class RuntimeFailure(Exception):
    """The command was tried and failed for a reason the message states (no router, refused TLS): exit 1."""
