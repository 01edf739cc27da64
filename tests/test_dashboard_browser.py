"""The dashboard in a real headless Chromium against ``gazegrasp demo --dashboard`` (a replay of a tiny synthetic
subject with a small trained vision model): the page shows the peers, the EMG traces move, the grasp shown is the
command the fusion peer published with that sequence number, a fixation's segmentation contour is drawn; the
test saves a screenshot (``GAZEGRASP_SCREENSHOT=docs/dashboard.png`` writes the README's).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

from edge import wire
from edge.keys import Keys
from peers.runtime.loopback import PEER_ENV, free_port, open_test_session, wait_for, wait_port
from tests.dashboard_util import CHROMIUM_ARGS, contour_pixels, needs_chromium


@needs_chromium
def test_browser_shows_live_demo(tmp_path):
    from playwright.sync_api import sync_playwright

    from tests.dashboard_util import CHROMIUM

    port, http = free_port(), free_port()
    demo = subprocess.Popen([sys.executable, "-m", "peers.cli", "demo", "--cache", str(tmp_path), "--tasks", "0",
                             "3", "--duration", "14", "--port", str(port), "--dashboard", f"127.0.0.1:{http}",
                             "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=PEER_ENV)
    err: list[str] = []
    threading.Thread(target=lambda: err.extend(demo.stderr), daemon=True).start()
    commands: dict[int, str] = {}
    try:
        wait_port(http, 120.0)  # after the subject and the model are ready
        with open_test_session(f"tcp/127.0.0.1:{port}") as session, sync_playwright() as pw:
            sub = session.declare_subscriber(Keys().grasp, lambda s: commands.__setitem__(
                *(lambda c: (c.seq, c.name))(wire.decode_grasp(s.payload.to_bytes()))))
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 1500})
            page.goto(f"http://127.0.0.1:{http}/")
            # the peers, as the page lists them
            page.wait_for_function("""() => ['armband', 'glasses', 'fusion', 'actuator'].every(d => {
                const r = document.querySelector(`#peers tr[data-device="${d}"]`);
                return r && r.children[1].textContent === 'up'; })""", timeout=60_000)
            # EMG traces move: newer points drawn, different pixels
            page.wait_for_function("() => window.__gg.emgPoints > 50", timeout=30_000)
            t_a, img_a = page.evaluate("window.__gg.lastEmgT"), page.evaluate(
                "document.getElementById('emg').toDataURL()")
            page.wait_for_function(f"() => window.__gg.lastEmgT > {t_a + 0.5}", timeout=30_000)
            t_b, img_b = page.evaluate("window.__gg.lastEmgT"), page.evaluate(
                "document.getElementById('emg').toDataURL()")
            assert t_b > t_a + 0.5 and img_a != img_b
            # a fixation's contour drawn on its frame
            page.wait_for_function("() => window.__gg.contourDrawn !== null", timeout=40_000)
            assert contour_pixels(page, "fixation") > 100 and contour_pixels(page, "scene") < 20
            # the grasp shown is the command published with that seq (the page shows the latest it got)
            seq, name = page.evaluate("""() => { const e = document.getElementById('grasp-name');
                return [Number(e.dataset.seq), e.textContent]; }""")
            wait_for(lambda: seq in commands, 2.0, what="the page's command seen by the test")
            assert commands[seq] == name
            assert max(commands) - seq < 100  # ... and a recent one (< 1 s of commands behind)
            assert page.text_content("#truth-name") not in ("", "–")  # the replay's true grasp, from --truth
            shot = os.environ.get("GAZEGRASP_SCREENSHOT") or str(tmp_path / "dashboard.png")
            page.screenshot(path=shot, full_page=True)
            assert os.path.getsize(shot) > 20_000
            browser.close()
            sub.undeclare()
        out, _ = demo.communicate(timeout=120)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
    assert demo.returncode == 0, "".join(err)[-3000:]
    summary = json.loads(out.strip().splitlines()[-1])
    dash = summary["dashboard"]
    assert dash["clients"]["served"] >= 1 and dash["segments"] >= 1 and dash["emg_dropped"] == 0, dash
