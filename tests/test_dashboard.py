"""The dashboard peer under bad input: tokens, path traversal, bad flags, pages opened before the peers start and
after they leave, many browsers, browsers that disconnect, reconnect or stall; its memory stays bounded.

Real processes (a router, the dashboard), a real Zenoh session in the test standing in for the devices, real
HTTP/WebSocket clients and a real headless Chromium (see tests/dashboard_util.py).
"""

from __future__ import annotations

import base64
import http.client
import json
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from edge import wire
from edge.keys import Keys
from edge.onsets import OnsetDetector
from edge.powerline import PowerlineFilter
from edge.segment_report import segment_result
from edge.segmentation import Segmentation
from edge.trace_decimation import MinMaxDecimator, minmax_offline
from peers.runtime.loopback import PEER_ENV, Router, open_test_session, wait_for
from tests.dashboard_util import CHROMIUM, CHROMIUM_ARGS, Dashboard, needs_chromium

KEYS = Keys()


# ------------------------------------------------------------------------------------------------ pure parts
def test_minmax_decimation_any_chunking_equals_offline_and_resets_on_gaps():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((4003, 3))
    want = minmax_offline(10.0, 2000.0, x, 20)
    for sizes in ([4003], [1] * 50 + [3953], list(rng.integers(1, 60, 200))):
        d, got, i = MinMaxDecimator(2000.0, 3, 100.0), [], 0
        for n in sizes:
            n = min(int(n), len(x) - i)
            if n <= 0:
                break
            got.append(d.push(10.0 + i / 2000.0, x[i:i + n]))
            i += n
        for k in range(3):
            np.testing.assert_allclose(np.concatenate([g[k] for g in got]), want[k][:sum(len(g[0]) for g in got)])
    d = MinMaxDecimator(2000.0, 3, 100.0)
    d.push(0.0, x[:30])  # 1 point + 10 pending samples
    t, lo, hi = d.push(5.0, x[:40])  # a gap: the pending samples are dropped, buckets restart at t0 = 5
    assert d.resets == 1 and len(t) == 2 and t[0] == pytest.approx(5.0 + 9.5 / 2000.0)
    np.testing.assert_array_equal(lo[0], x[:20].min(axis=0))
    with pytest.raises(ValueError):
        d.push(5.02, x[:5, :2])


def test_segment_report_normalized_and_bounded():
    angles = np.linspace(0, 2 * np.pi, 180, endpoint=False)
    contour = np.stack([320 + 50 * np.cos(angles), 240 + 30 * np.sin(angles)], 1).astype(np.float32)
    seg = Segmentation(np.zeros((480, 640), bool), contour, (270, 210, 371, 271), (320.0, 240.0), 0.5)
    msg = segment_result(7, 1.0, 0.99, seg, (480, 640), max_points=60)
    assert msg.contour.shape == (60, 2) and msg.width == 640 and msg.height == 480
    np.testing.assert_allclose(msg.contour[0], [370 / 640, 240 / 480], rtol=1e-6)
    x0, y0, x1, y1 = msg.box  # the square patch around the bbox, 10 % margin: side 101 * 1.2
    assert (x1 - x0) * 640 == pytest.approx(121) and (y1 - y0) * 480 == pytest.approx(121)
    assert wire.decode_segment(wire.encode_segment(msg)).fixation_id == 7
    with pytest.raises(ValueError):
        segment_result(7, 1.0, 0.99, seg, (480, 640), max_points=2)


# ------------------------------------------------------------------------------------------------ a fake rig
class FakeRig:
    """The test session as armband/fusion/actuator/protocol: liveliness tokens and messages on their keys.

    The stream thread publishes through its own session (``stream_session``): puts on one session from two
    threads at once can fail with "Already borrowed" in zenoh-python."""

    def __init__(self, session, stream_session=None) -> None:
        self.s = session
        self.streamer = stream_session or session
        self.tokens = {}
        self.seq = 0
        self.stop = threading.Event()
        self.thread = None

    def arrive(self, *devices: str) -> None:
        for d in devices:
            self.tokens[d] = self.s.liveliness().declare_token(KEYS.alive(d))

    def leave(self) -> None:
        for t in self.tokens.values():
            t.undeclare()
        self.tokens.clear()

    def stream(self, seconds: float = 600.0) -> None:  # until close(): a loaded machine takes minutes to get there
        def run() -> None:
            rng = np.random.default_rng(0)
            t0, k, end = time.monotonic(), 0, time.monotonic() + seconds
            while not self.stop.is_set() and time.monotonic() < end:
                amp = 2e-4 if (k // 150) % 2 else 2e-5  # bursts: onsets
                chunk = (amp * rng.standard_normal((20, 12))).astype(np.float32)
                self.streamer.put(KEYS.emg, wire.encode_emg(wire.EmgChunk(k, 1000.0 + k * 0.01, 2000.0, chunk)))
                self.seq += 1
                g = 3 if (k // 150) % 2 else 0
                scores = np.linspace(0, 1, 4, dtype=np.float32)
                self.streamer.put(KEYS.grasp, wire.encode_grasp(wire.GraspCommand(
                    self.seq, time.monotonic(), g, "power_sphere" if g else "rest", scores, ("emg",), "test-model",
                    {"emg": 1000.0 + k * 0.01})))
                k += 1
                self.stop.wait(max(0.0, t0 + k * 0.01 - time.monotonic()))

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        if self.thread:
            self.thread.join(2.0)


def _get(url: str, path: str, headers: dict | None = None) -> tuple[int, bytes]:
    host, port = url.split("//")[1].rstrip("/").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=5)
    conn.request("GET", path, headers=headers or {})  # the path goes out as written (no client normalization)
    r = conn.getresponse()
    body = r.read()
    conn.close()
    return r.status, body


class WsReader:
    """A WebSocket client on a thread taking every update (a browser at the protocol level)."""

    def __init__(self, url: str) -> None:
        from websockets.sync.client import connect

        self._cm = connect(url, open_timeout=10)
        self.ws = self._cm.__enter__()
        self.count, self.error = 0, None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        from websockets.exceptions import ConnectionClosedOK

        try:
            while True:
                seq = json.loads(self.ws.recv())["seq"]
                self.ws.send(json.dumps({"ack": seq}))
                self.count += 1
        except ConnectionClosedOK:
            pass
        except Exception as exc:
            self.error = exc

    def close(self) -> None:
        self._cm.__exit__(None, None, None)
        self.thread.join(5.0)


def _state(dash) -> dict:
    return json.loads(_get(dash.url, "/api/state")[1])["state"]


def _rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS"))


# ------------------------------------------------------------------------------------------------ tests
def test_usage_errors_are_one_line_exit_2(capsys):
    from peers.cli import main

    for argv, text in ((["--http", "0.0.0.0:0"], "needs --token"), (["--http", "nonsense"], "HOST:PORT"),
                       (["--token", "short"], "at least 8"), (["--update-hz", "0"], "bad dashboard params"),
                       (["--send-timeout", "0"], "--send-timeout"), (["--truth", "/nonexistent/plan.json"], "--truth")):
        assert main(["dashboard", "--no-multicast-scouting", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert text in err and len(err.strip().splitlines()) == 1, (argv, err)
    p = subprocess.run([sys.executable, "-m", "peers.cli", "dashboard", "--http", "10.1.2.3:8080"],
                       capture_output=True, text=True, timeout=60, env=PEER_ENV)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "needs --token" in p.stderr


def test_token_required_and_only_own_files_served():
    with Dashboard(None, "--token", "s3cret-token", "--no-clocks") as dash:
        assert _get(dash.url, "/")[0] == 200  # the page itself holds no data: it asks for the token
        assert _get(dash.url, "/static/app.js")[0] == 200
        assert _get(dash.url, "/api/state")[0] == 401
        assert _get(dash.url, "/api/state?token=wrong-token")[0] == 401
        assert _get(dash.url, "/api/state", {"Authorization": "Bearer wrong-token"})[0] == 401
        status, body = _get(dash.url, "/api/state", {"Authorization": "Bearer s3cret-token"})
        assert status == 200 and json.loads(body)["type"] == "full"
        assert _get(dash.url, "/api/auth?token=s3cret-token")[0] == 200
        from websockets.exceptions import InvalidStatus
        from websockets.sync.client import connect

        ws_url = dash.url.replace("http", "ws") + "ws"
        for url in (ws_url, ws_url + "?token=wrong-token"):
            with pytest.raises(InvalidStatus) as refused:
                connect(url, open_timeout=5).close()
            assert refused.value.response.status_code == 403
        with connect(ws_url + "?token=s3cret-token", open_timeout=5) as ws:
            assert json.loads(ws.recv(timeout=5))["type"] == "full"
        for path in ("/static/../__init__.py", "/static/%2e%2e/hub.py", "/static/..%2fhub.py",
                     "/static/%2e%2e%2f%2e%2e%2fpyproject.toml", "/../pyproject.toml", "/static//etc/passwd",
                     "/static/..\\hub.py", "/static/../../../../etc/passwd"):
            status, body = _get(dash.url, path)
            assert status in (400, 404), (path, status)
            assert b"import" not in body and b"root:" not in body, path
        code, summary = dash.stop()
    assert code == 0 and summary["clients"]["refused"] >= 5
    with Dashboard(None, "--no-clocks") as dash:  # no token: loopback names only (no DNS rebinding)
        assert _get(dash.url, "/api/state")[0] == 200
        assert _get(dash.url, "/api/state", {"Host": "localhost:1234"})[0] == 200
        assert _get(dash.url, "/api/state", {"Host": "evil.example:8080"})[0] == 400


@needs_chromium
def test_page_before_peers_after_peers_many_browsers_stalls_and_memory(tmp_path):
    from playwright.sync_api import sync_playwright
    from websockets.sync.client import connect

    with Router() as router, Dashboard(router.endpoint, "--send-timeout", "2", "--no-clocks") as dash, \
            sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = browser.new_page()
        page.goto(dash.url)
        # opened before any peer: the page says what is missing
        page.wait_for_function("() => document.getElementById('missing').textContent.includes("
                               "'waiting for armband, glasses, fusion, actuator')", timeout=40_000)
        with open_test_session(router.endpoint) as session, open_test_session(router.endpoint) as streamer:
            rig = FakeRig(session, streamer)
            rig.arrive("armband", "fusion", "actuator")
            rig.stream()
            page.wait_for_function("() => document.getElementById('missing').textContent === "
                                   "'Missing: glasses (not present on the network)'", timeout=40_000)
            page.wait_for_function("() => window.__gg.emgPoints > 100 && window.__gg.graspSeq > 0", timeout=40_000)
            # the protocol's cue, large
            session.put(KEYS.cue, wire.encode_cue(wire.ProtocolCue(1, 5.0, 4.0, "grasp", 3, 3, "power_sphere",
                                                                   "ball", 2, "cue", "run-1")))
            page.wait_for_function("() => document.getElementById('cue-grasp').textContent === 'power sphere'",
                                   timeout=30_000)
            assert page.is_visible("#cue") and "repetition 2" in page.text_content("#cue-detail")
            # a segment report without glasses: its contour is drawn on an empty frame, which the page says
            ring = np.stack([0.5 + 0.1 * np.cos(np.linspace(0, 6.2, 50)), 0.5 + 0.1 * np.sin(np.linspace(0, 6.2, 50))],
                            1).astype(np.float32)
            session.put(KEYS.segment, wire.encode_segment(wire.SegmentResult(3, 1.0, 0.9, 640, 480, ring,
                                                                             (0.38, 0.35, 0.62, 0.65))))
            page.wait_for_function("() => window.__gg.contourDrawn === 3", timeout=30_000)
            assert "frame not available" in page.text_content("#fix-info")
            # malformed messages on the dashboard's keys: counted, shown, the dashboard keeps going
            session.put(KEYS.grasp, b"\x93garbage")
            session.put(KEYS.segment, wire.encode_fixation(wire.FixationEvent(1, 1.0, 0.1, 0.5, 0.5, 0.0)))
            page.wait_for_function("() => document.getElementById('rejected').textContent.includes('fusion/grasp')",
                                   timeout=30_000)

            # 20 browsers at once (2 Chromium pages, 18 WebSocket clients reading like one: 20 Chromium pages
            # drawing at 10 Hz would measure the 2 shared cores, not the dashboard), while raw clients connect,
            # take one update and drop 60 times, and one stalls (handshake, then never reads)
            rss0 = _rss_kb(dash.proc.pid)
            page2 = browser.new_page()
            page2.goto(dash.url)
            ws_url = dash.url.replace("http", "ws") + "ws"
            readers = [WsReader(ws_url) for _ in range(18)]
            stall = socket.socket()
            stall.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)  # (before connect: a small TCP window)
            stall.connect(("127.0.0.1", dash.port))
            key = base64.b64encode(b"0123456789abcdef").decode()
            stall.sendall(f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                          f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode())
            for _ in range(60):
                with connect(ws_url, open_timeout=10) as ws:
                    ws.recv(timeout=10)
            page2.wait_for_function("() => window.__gg.updates > 5 && window.__gg.emgPoints > 100", timeout=40_000)
            counts = [r.count for r in readers]
            before = page.evaluate("window.__gg.updates")
            # 8 more updates each (10 Hz): a page and readers held up by the staller would never get them
            page.wait_for_function(f"() => window.__gg.updates >= {before + 8}", timeout=30_000)
            wait_for(lambda: all(r.count - c >= 8 for r, c in zip(readers, counts, strict=True)), 30,
                     what="8 updates at every reader")
            assert all(r.error is None for r in readers)
            # a browser that goes away and comes back gets a full message again, then deltas
            page2.reload()
            page2.wait_for_function("() => window.__gg.fulls >= 1 && window.__gg.updates > 3", timeout=30_000)
            page2.close()
            for r in readers:
                r.close()
            # the staller's socket buffers fill, its send times out (--send-timeout 2), it is cut off
            wait_for(lambda: _state(dash)["clients"]["timed_out"] >= 1, 30.0, 0.5, "the stalled browser cut off")
            stall.close()
            rss1 = _rss_kb(dash.proc.pid)

            # the peers leave: the page says so, the dashboard keeps running
            rig.close()
            rig.leave()
            page.wait_for_function("() => document.getElementById('missing').textContent.startsWith('No peers "
                                   "seen yet: waiting for armband, glasses, fusion, actuator')", timeout=40_000)
            assert "armband left" in page.text_content("#alerts")
        assert dash.proc.poll() is None
        browser.close()
        code, summary = dash.stop()
    assert code == 0
    clients = summary["clients"]
    assert clients["served"] >= 2 + 18 + 60 + 1 and clients["connected"] == 0, clients
    assert clients["timed_out"] >= 1, clients  # the stalled one was cut off, not queued for
    assert rss1 - rss0 < 40_000, (rss0, rss1)  # kB: 80 connections did not pile up buffers
    assert summary["emg_dropped"] == 0


def test_onsets_on_the_page_are_the_pipelines():
    """The dashboard's AvgRmsEmg values are the pipeline's own (powerline filter + OnsetDetector), any chunking."""
    rng = np.random.default_rng(3)
    chunks = [((2e-4 if (i // 100) % 2 else 2e-5) * rng.standard_normal((20, 12))).astype(np.float32)
              for i in range(400)]
    p, d = PowerlineFilter(2000.0, 12), OnsetDetector(2000.0, 12)
    want = np.concatenate([d.push_checked(p.process_checked(c.astype(np.float64)))[1].avg_rms for c in chunks]) * 1e6
    with Router() as router, Dashboard(router.endpoint, "--no-clocks", "--window", "30") as dash, \
            open_test_session(router.endpoint) as s:
        wait_for(lambda: "dashboard" in _state(dash)["peers"], 20.0, 0.2, "the dashboard's presence")
        for i, c in enumerate(chunks):
            s.put(KEYS.emg, wire.encode_emg(wire.EmgChunk(i, 50.0 + i * 0.01, 2000.0, c)))
            time.sleep(0.002)

        def onset_avg():
            got = json.loads(_get(dash.url, "/api/state")[1])["onset"]["avg"]
            return got if len(got) >= len(want) else None

        got = wait_for(onset_avg, 20.0, 0.2, "all onset ticks")
    got = np.array([np.nan if v is None else v for v in got], np.float64)
    np.testing.assert_allclose(got, np.round(want, 2), atol=0.006, equal_nan=True)


@needs_chromium
def test_page_asks_for_the_token():
    from playwright.sync_api import sync_playwright

    with Dashboard(None, "--token", "s3cret-token", "--no-clocks") as dash, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = browser.new_page()
        page.goto(dash.url)
        page.wait_for_selector("#token-form:not([hidden])", timeout=30_000)
        assert page.evaluate("window.__gg.updates") == 0
        page.fill("#token-input", "wrong-token")
        page.click("#token-form button")
        page.wait_for_function("() => document.getElementById('token-error').textContent === 'wrong token'")
        page.fill("#token-input", "s3cret-token")
        page.click("#token-form button")
        page.wait_for_function("() => window.__gg.connected && window.__gg.updates > 2", timeout=30_000)
        assert page.is_hidden("#token-form")
        fresh = browser.new_context().new_page()  # a link with the token in its fragment connects directly
        fresh.goto(dash.url + "#token=s3cret-token")
        fresh.wait_for_function("() => window.__gg.connected && window.__gg.updates > 2", timeout=30_000)
        browser.close()
