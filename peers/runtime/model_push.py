"""Sending a model to the running fusion peer (its queryable ``P/U/fusion/model``: live swap, no restart).

Used by ``gazegrasp push-model`` and the calibration benchmark.
"""

from __future__ import annotations

import json
import time


def push(session, keys, data: bytes, timeout: float = 10.0) -> dict:
    """Send model bytes to the fusion peer; its answer, or ``{"accepted": False, "reason": "no answer ..."}``.

    Waits (within ``timeout``) until the fusion peer's queryable is known to this session, then sends once: a
    query sent before the routes are learnt would reach nobody (and resending could swap the model twice)."""
    deadline = time.monotonic() + timeout
    querier = session.declare_querier(keys.model, timeout=timeout)
    try:
        while not querier.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)
        if not querier.matching_status.matching:
            return {"accepted": False, "reason": f"no fusion peer serves {keys.model} (waited {timeout:g} s; "
                                                 "in the secure profile only the admin certificate may push)"}
        replies = list(querier.get(payload=data))
    finally:
        querier.undeclare()
    for reply in replies:
        if reply.ok is not None:
            try:
                answer = json.loads(reply.ok.payload.to_bytes().decode())
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                return {"accepted": False, "reason": f"unreadable answer ({exc})"}
            if isinstance(answer, dict):
                return answer
        elif reply.err is not None:
            text = reply.err.payload.to_bytes().decode(errors="replace")
            return {"accepted": False, "reason": f"error reply: {text}"}
    return {"accepted": False, "reason": f"no answer from a fusion peer on {keys.model} within {timeout:g} s (in the "
                                         "secure profile only the admin certificate may push)"}
