"""The dashboard's hand panel in a real headless Chromium: the actuator drives the pty hand simulator (fingers
closing on an object, so currents and touch rise and the current cap holds them), the dashboard subscribes to the
hand feedback, and the page shows the joint bars and the touch map of the feedback the test also received."""

from __future__ import annotations

import threading
import time

import numpy as np

from edge import wire
from edge.keys import Keys
from edge.taxonomy import GRASPS
from peers.runtime.loopback import Router, open_test_session, spawn_peer, stop_peer, wait_for, wait_present
from sim_sources.ability_hand_sim import AbilityHandSim
from tests.dashboard_util import Dashboard, browser, needs_chromium

KEYS = Keys()


@needs_chromium
def test_hand_panel_shows_joints_and_touch(tmp_path):
    sim = AbilityHandSim(tmp_path / "ttyHAND", obstacle=(40.0,) * 4 + (None, None)).start()
    feedback: list[wire.HandFeedback] = []
    stop = threading.Event()
    with Router() as router, Dashboard(router.endpoint, "--no-clocks") as dash, \
            open_test_session(router.endpoint) as s:
        s.declare_subscriber(KEYS.hand, lambda smp: feedback.append(wire.decode_hand_feedback(smp.payload.to_bytes())))
        actuator = spawn_peer("actuator", "--driver", "ability-hand", "--driver-opt", f"port={sim.path}",
                              endpoint=router.endpoint)
        pub = s.declare_publisher(KEYS.grasp)

        def commands():  # power sphere (fingers to 55 degrees, the object stops them at 40), every 10 ms
            seq = 0
            while not stop.is_set():
                seq += 1
                t = time.monotonic()
                pub.put(wire.encode_grasp(wire.GraspCommand(seq, t, 5, GRASPS[5], np.zeros(len(GRASPS), np.float32),
                                                            ("emg",), "test", {"emg": t})))
                time.sleep(0.01)

        sender = threading.Thread(target=commands, daemon=True)
        try:
            wait_present(s, "actuator", 20, KEYS)
            sender.start()
            wait_for(lambda: feedback and feedback[-1].limited & 0b1111 == 0b1111, 15,
                     what="fingers held on the object")
            with browser() as b:
                page = b.new_page(viewport={"width": 1300, "height": 1400})
                page.goto(dash.url)
                page.wait_for_function("() => (window.__gg.handSeq || 0) > 0", timeout=30_000)
                page.wait_for_function("""() => document.querySelectorAll('#hand-joints .joint.held').length === 4
                    && [...document.querySelectorAll('#hand-touch .cell')].some(c => Number(c.dataset.n) > 1)""",
                                       timeout=20_000)
                rows = page.evaluate("""() => [...document.querySelectorAll('#hand-joints .joint')].map(r =>
                    [r.dataset.joint, Number(r.dataset.pos), r.classList.contains('held')])""")
                touch = page.evaluate("() => [...document.querySelectorAll('#hand-touch .cell')]"
                                      ".map(c => Number(c.dataset.n))")
                last = feedback[-1]
                assert [r[0] for r in rows] == list(last.joints)
                assert all(abs(r[1] - p) < 1.0 for r, p in zip(rows, last.position, strict=True))  # held: steady
                assert [r[2] for r in rows] == [bool(last.limited >> i & 1) for i in range(6)]
                assert len(touch) == 30 and max(touch[:24]) > 1 and max(touch[24:]) == 0  # fingers press, thumb free
                assert np.allclose(touch, np.round(last.touch, 2), atol=0.6)
                assert "ability-hand · power_sphere" in page.text_content("#hand-info")
                shot = tmp_path / "hand_panel.png"
                page.locator("#sec-hand").screenshot(path=str(shot))
                assert shot.stat().st_size > 5_000
        finally:
            stop.set()
            if sender.is_alive():
                sender.join()
            assert stop_peer(actuator) == 0
            sim.stop()
