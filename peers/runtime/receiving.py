"""The one subscriber path of the peers (:class:`Receiver`, :func:`subscribe_decoded`): receipt time, decoding
with an :mod:`edge.wire` decoder, origin check, rejections counted by reason, never raised in the Zenoh thread.
"""

from __future__ import annotations

import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from edge import wire
from peers.runtime.stats import StreamStats, rejection_reason

now = time.monotonic


Decoder = Callable[[bytes], Any]


class Rejected(Exception):
    """Raised by a message handler for a valid wire message it refuses (e.g. an EMG rate that changed): counted
    as a rejection under ``reason`` (a short name), not as a handler error."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(detail or reason)
        self.reason, self.detail = reason, detail or reason


@dataclass(frozen=True, slots=True)
class Received:
    """One decoded message as a handler sees it: ``t`` = this machine's monotonic time on receipt (s, taken
    before decoding), ``stream`` the name it is counted under, ``payload`` the raw bytes, ``attachment`` the
    sample's attachment bytes (None without one)."""

    key: str
    stream: str
    msg: Any
    t: float
    payload: bytes
    attachment: bytes | None = None


class Receiver:
    """Decode wire messages, count them in a :class:`StreamStats`, hand the valid ones to ``handler``.

    The one subscriber path of every peer: use it as a Zenoh callback (``session.declare_subscriber(key,
    receiver)``, or :func:`subscribe_decoded`), or call :meth:`receive` with bytes taken off a queue.

    - ``stream`` + ``decoder`` for one key, or ``route(key) -> (stream, decoder) | None`` for a wildcard
      subscription (a key routed to None is ignored, not counted).
    - Rejections, counted by reason and never raised into Zenoh's thread: a :class:`edge.wire.WireError`
      (reason from :func:`rejection_reason`), any other exception of the decoder (``undecodable``), a failed
      ``verify(received) -> reason | None`` (e.g. the command signature: ``origin.<reason>``), and a
      :class:`Rejected` raised by the handler. ``on_reject(stream, reason)`` is told of each.
    - Any other exception of the handler is a bug of this peer, not bad input: counted as a handler error
      (``handler_errors.<stream>`` in health), the first of each stream printed with its traceback.
    """

    def __init__(self, stats: StreamStats, handler: Callable[[Received], None] | None, *,
                 stream: str | None = None, decoder: Decoder | None = None,
                 route: Callable[[str], tuple[str, Decoder] | None] | None = None,
                 verify: Callable[[Received], str | None] | None = None,
                 on_reject: Callable[[str, str], None] | None = None, clock: Callable[[], float] = now) -> None:
        if route is None:
            if stream is None or decoder is None:
                raise TypeError("Receiver needs stream and decoder, or route")
            fixed = (stream, decoder)
            route = lambda _key: fixed  # noqa: E731
        self.stats, self.handler, self.route, self.verify = stats, handler, route, verify
        self.on_reject, self.clock = on_reject, clock
        self._reported: set[str] = set()

    def __call__(self, sample: zenoh.Sample) -> Received | None:
        t = self.clock()
        try:
            payload = sample.payload.to_bytes()
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        except Exception as exc:  # a sample whose bytes cannot be read: never raised into Zenoh's thread
            routed = self.route(str(sample.key_expr))
            if routed is not None:
                self._reject(routed[0], "undecodable", f"{type(exc).__name__}: {exc}")
            return None
        return self.receive(str(sample.key_expr), payload, t, attachment)

    def receive(self, key: str, payload: bytes, t: float, attachment: bytes | None = None) -> Received | None:
        """Decode, count and handle one message received at ``t`` (monotonic s); the message if it was
        accepted (the handler may still have failed on it), None if rejected or not routed."""
        routed = self.route(key)
        if routed is None:
            return None
        stream, decoder = routed
        try:
            msg = decoder(payload)
        except wire.WireError as exc:
            self._reject(stream, rejection_reason(str(exc)), str(exc))
            return None
        except Exception as exc:  # the decoder choked on input it did not foresee: still bad input
            self._reject(stream, "undecodable", f"{type(exc).__name__}: {exc}")
            return None
        rx = Received(key, stream, msg, t, payload, attachment)
        if self.verify is not None:
            try:
                why = self.verify(rx)
            except Exception as exc:  # the check itself failed: this peer's bug, and the message is not trusted
                self._handler_error(stream, exc)
                return None
            if why is not None:
                self._reject(stream, f"origin.{why}", f"origin: {why}")
                return None
        self.stats.received(stream, len(payload), _n_samples(msg), getattr(msg, "seq", None))
        if self.handler is not None:
            try:
                self.handler(rx)
            except Rejected as exc:
                self._reject(stream, exc.reason, exc.detail)
            except Exception as exc:
                self._handler_error(stream, exc)
        return rx

    def _reject(self, stream: str, reason: str, detail: str) -> None:
        self.stats.rejected(stream, detail, reason)
        if self.on_reject is not None:
            try:
                self.on_reject(stream, reason)
            except Exception as exc:
                self._handler_error(stream, exc)

    def _handler_error(self, stream: str, exc: Exception) -> None:
        self.stats.handler_error(stream, f"{type(exc).__name__}: {exc}")
        if stream not in self._reported:  # one traceback per stream; the count says the rest
            self._reported.add(stream)
            traceback.print_exception(exc, file=sys.stderr)


def subscribe_decoded(session: zenoh.Session, key: str, stats: StreamStats,
                      handler: Callable[[Received], None] | None, **options: Any) -> zenoh.Subscriber:
    """``session.declare_subscriber(key, Receiver(stats, handler, **options))`` (options: see :class:`Receiver`)."""
    return session.declare_subscriber(key, Receiver(stats, handler, **options))


def _n_samples(msg: Any) -> int:
    if isinstance(msg, wire.EmgChunk):
        return msg.n_samples
    if isinstance(msg, wire.GazeSamples):
        return len(msg.t)
    return 1
