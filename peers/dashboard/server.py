"""The dashboard's web side: a Starlette app served by uvicorn (HTTP + WebSocket).

Routes: ``/`` the page and ``/static/...`` its assets (files of this package only: Starlette's StaticFiles
refuses any path outside its directory), ``/api/auth`` (200 if the token is right, else 401; the page asks it
before connecting), ``/api/state`` (the full current message as JSON, for scripts), ``/ws`` (the live updates).
With a token set, ``/api/*`` and ``/ws`` need it (``Authorization: Bearer T``, or ``?token=T``; compared in
constant time); without it they are refused (HTTP 401, or the WebSocket handshake refused with 403). The page
and its assets hold no data and load without it, so the page can ask for the token.

Fan-out: the hub's tick thread wakes the event loop once per update; each browser has one coroutine that
sends what the browser has not had yet when it is free: the deltas it missed if the hub still keeps them (2 s),
else one *full* message (the current window, built once per update however many browsers lag). Nothing is
queued per browser. The page acknowledges every update it applied (``{"ack": seq}``); a browser more than
``max_unacked`` updates behind gets nothing more until it acknowledges (a frozen tab, whose network stack keeps
reading, does not pile up data either), and one silent for ``send_timeout_s`` is disconnected (the page
reconnects by itself and starts from a full message). uvicorn's send also waits for the socket to drain.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

STATIC = Path(__file__).with_name("static")


class Broadcaster:
    """Thread -> event loop wake-ups: ``notify(seq)`` from any thread; coroutines ``await wait(seen)``."""

    def __init__(self) -> None:
        self.loop: asyncio.AbstractEventLoop | None = None
        self.seq = 0
        self._event: asyncio.Event | None = None

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop, self._event = loop, asyncio.Event()

    def notify(self, seq: int) -> None:
        loop = self.loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop is closing
                loop.call_soon_threadsafe(self._wake, seq)

    def _wake(self, seq: int) -> None:
        self.seq = seq
        event, self._event = self._event, asyncio.Event()
        event.set()

    async def wait(self, seen: int | None, timeout: float, closed: asyncio.Event) -> int:
        """The newest seq once it differs from ``seen`` (or after ``timeout`` s, or as soon as ``closed`` is set:
        a browser that left frees its connection slot at once)."""
        if (self.seq == seen or self.seq == 0) and not closed.is_set():
            waits = [asyncio.ensure_future(self._event.wait()), asyncio.ensure_future(closed.wait())]
            _, pending = await asyncio.wait(waits, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
            for w in pending:
                w.cancel()
        return self.seq


class ClientStats:
    def __init__(self) -> None:
        self.connected = self.served = self.refused = self.timed_out = 0
        self.full_sent = self.delta_sent = 0

    def snapshot(self) -> dict[str, int]:
        return dict(vars(self))


class _Client:
    """One browser's websocket: its acknowledgements (``{"ack": seq}``) and the updates sent to it, at most
    ``max_unacked`` ahead of the last acknowledgement; a browser silent for ``send_timeout_s`` is dropped."""

    def __init__(self, ws: WebSocket, hub: Any, broadcaster: Broadcaster, stats: ClientStats, send_timeout_s: float,
                 max_unacked: int) -> None:
        self.ws, self.hub, self.broadcaster, self.stats = ws, hub, broadcaster, stats
        self.send_timeout_s, self.max_unacked = send_timeout_s, max_unacked
        self.closed, self.acked = asyncio.Event(), asyncio.Event()
        self.loop = asyncio.get_running_loop()
        self.ack = {"seq": 0, "t": self.loop.time()}
        self.cursor: int | None = None  # the seq of the last update sent

    async def read_acks(self) -> None:
        """Acknowledgements from the page; notices a closed connection."""
        with contextlib.suppress(Exception):
            while True:
                msg = await self.ws.receive()
                if msg["type"] == "websocket.disconnect":
                    break
                text = msg.get("text") or ""
                if len(text) <= 100:
                    with contextlib.suppress(ValueError, TypeError, AttributeError):
                        seq = int(json.loads(text).get("ack"))
                        if seq > self.ack["seq"]:
                            self.ack["seq"], self.ack["t"] = seq, self.loop.time()
                            self.acked.set()
        self.closed.set()

    async def wait_for_ack(self) -> bool:
        """The browser has not taken the last updates: send nothing more until it does (False: it timed out)."""
        if self.loop.time() - self.ack["t"] > self.send_timeout_s:
            self.stats.timed_out += 1
            return False
        self.acked.clear()
        waits = [asyncio.ensure_future(self.acked.wait()), asyncio.ensure_future(self.closed.wait())]
        _, pending = await asyncio.wait(waits, timeout=0.5, return_when=asyncio.FIRST_COMPLETED)
        for w in pending:
            w.cancel()
        return True

    async def send_next(self) -> bool:
        """Wait for the next update and send it (the deltas since the last one sent, else the full state);
        False when the connection is done."""
        seq = await self.broadcaster.wait(self.cursor, 1.0, self.closed)
        if self.closed.is_set():
            return False
        if seq == self.cursor or seq == 0:
            return True
        texts = self.hub.deltas_since(self.cursor, seq) if self.cursor is not None else None
        if texts is None:
            seq, text = self.hub.full_message()
            texts = [text]
            self.stats.full_sent += 1
        else:
            self.stats.delta_sent += len(texts)
        if self.cursor is None or self.ack["seq"] >= self.cursor:
            self.ack["t"] = self.loop.time()  # (the timeout runs from the first unanswered update)
        try:
            for text in texts:
                await asyncio.wait_for(self.ws.send_text(text), self.send_timeout_s)
        except asyncio.TimeoutError:
            self.stats.timed_out += 1
            return False
        self.cursor = seq
        return True

    async def serve(self) -> None:
        reading = asyncio.create_task(self.read_acks())
        try:
            while not self.closed.is_set():
                if self.cursor is not None and self.cursor - self.ack["seq"] >= self.max_unacked:
                    if not await self.wait_for_ack():
                        break
                    continue
                if not await self.send_next():
                    break
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass  # the browser went away mid-send
        finally:
            reading.cancel()
            with contextlib.suppress(Exception):
                await self.ws.close()


def build_app(hub: Any, token: str | None, send_timeout_s: float = 10.0, max_clients: int = 64,
              max_unacked: int = 20, hosts: tuple[str, ...] = ()) -> Starlette:
    """The ASGI app over a :class:`peers.dashboard.hub.Hub` (``token`` None: no authentication); a browser gets
    at most ``max_unacked`` updates (seq numbers) ahead of its last acknowledgement. Without a token only
    requests naming a loopback host (or one of ``hosts``) in their Host header are served: a web page elsewhere
    cannot read a loopback dashboard by pointing its own domain name at 127.0.0.1 (DNS rebinding)."""
    broadcaster = Broadcaster()
    hub.notify = broadcaster.notify
    stats = ClientStats()
    hub.clients = stats.snapshot

    def authorized(conn: Request | WebSocket) -> bool:
        if token is None:
            return True
        given = conn.query_params.get("token", "")
        header = conn.headers.get("authorization", "")
        if header.lower().startswith("bearer "):
            given = header[7:].strip()
        return hmac.compare_digest(given.encode(), token.encode())

    async def index(_request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    async def auth(request: Request) -> Response:
        if not authorized(request):
            stats.refused += 1
            return JSONResponse({"ok": False, "error": "token required"}, status_code=401)
        return JSONResponse({"ok": True, "base": hub.keys.base})

    async def state(request: Request) -> Response:
        if not authorized(request):
            stats.refused += 1
            return JSONResponse({"ok": False, "error": "token required"}, status_code=401)
        return Response(hub.full(), media_type="application/json")

    async def ws_endpoint(ws: WebSocket) -> None:
        if not authorized(ws):
            stats.refused += 1
            await ws.close(code=1008)  # before accept: the handshake is refused (HTTP 403)
            return
        if stats.connected >= max_clients:
            stats.refused += 1
            await ws.close(code=1013)
            return
        await ws.accept()
        stats.connected += 1
        stats.served += 1
        try:
            await _Client(ws, hub, broadcaster, stats, send_timeout_s, max_unacked).serve()
        finally:
            stats.connected -= 1

    @contextlib.asynccontextmanager
    async def lifespan(_app: Starlette):
        broadcaster.bind(asyncio.get_running_loop())
        yield

    middleware = [] if token is not None else [
        Middleware(TrustedHostMiddleware, allowed_hosts=["127.0.0.1", "localhost", "::1", "[::1]", *hosts])]
    app = Starlette(middleware=middleware,
                    routes=[Route("/", index), Route("/api/auth", auth), Route("/api/state", state),
                            WebSocketRoute("/ws", ws_endpoint),
                            Mount("/static", StaticFiles(directory=STATIC), name="static")],
                    lifespan=lifespan)
    app.state.clients = stats
    return app
