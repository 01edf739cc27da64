"""Helpers for the dashboard tests: a dashboard peer subprocess and a real headless Chromium (Debian's
``chromium`` package driven by Playwright through ``executable_path``; browser downloads are never used).

- ``CHROMIUM``: the browser's path; ``needs_chromium``: skip mark when it or Playwright is absent (``.ci/setup``
  installs both, so CI runs these tests).
- ``Dashboard(endpoint, *flags)``: ``gazegrasp dashboard`` on a free loopback HTTP port, stderr to a file;
  ``.url``, ``.stop() -> (exit code, JSON summary)``.
- ``browser()``: context manager yielding a Playwright Browser.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile

import pytest

from peers.runtime.loopback import PEER_ENV, free_port, loopback_flags, stop_peer, wait_port
from peers.runtime.supervision import spawn

CHROMIUM = os.environ.get("GAZEGRASP_CHROMIUM", shutil.which("chromium") or "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run", "--disable-dev-shm-usage"]


def _have_playwright() -> bool:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return False
    return True


needs_chromium = pytest.mark.skipif(not (os.path.exists(CHROMIUM) and _have_playwright()),
                                    reason="needs Debian's chromium and playwright (bash .ci/setup installs them)")


class Dashboard:
    def __init__(self, endpoint: str | None, *flags: str, port: int | None = None) -> None:
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}/"
        self.err = tempfile.NamedTemporaryFile("w+", suffix=".log", delete=False)  # noqa: SIM115
        zflags = loopback_flags(endpoint) if endpoint else ["-l", "tcp/127.0.0.1:0", "--no-multicast-scouting"]
        self.proc = spawn(["dashboard", *zflags, "--http", f"127.0.0.1:{self.port}", "--json", *flags],
                          env=PEER_ENV, stderr=self.err)
        try:
            wait_port(self.port, 20.0)
        except TimeoutError:
            self.proc.kill()
            raise RuntimeError(f"dashboard did not start: {self.log()}") from None

    def log(self) -> str:
        with open(self.err.name) as f:
            return f.read()

    def stop(self) -> tuple[int, dict]:
        code = stop_peer(self.proc)
        out = self.proc.stdout.read() if self.proc.stdout else ""
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        return code, (json.loads(lines[-1]) if lines else {})

    def __enter__(self) -> Dashboard:
        return self

    def __exit__(self, exc_type, *_exc) -> None:
        try:
            if self.proc.poll() is None:
                self.stop()
        except AssertionError:
            if exc_type is None:  # (never hide the test's own failure behind the shutdown's)
                raise
        finally:
            if exc_type is not None:
                print(f"--- dashboard log ---\n{self.log()[-3000:]}")
            os.unlink(self.err.name)


@contextlib.contextmanager
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


def contour_pixels(page, canvas_id: str) -> int:
    """Pixels of the segmentation contour's colour (#00ffff, which the synthetic scenes do not have) on a canvas."""
    return page.evaluate("""(id) => { const c = document.getElementById(id);
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0;
        for (let i = 0; i < d.length; i += 4) if (d[i] < 40 && d[i + 1] > 215 && d[i + 2] > 215) n++;
        return n; }""", canvas_id)
