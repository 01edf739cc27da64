"""What the dashboard costs the live system, and how fresh its page is.

    python3 benchmarks/bench_dashboard.py [--tasks 0 3 6 9] [--repetitions 3 4] [--cache DIR] [--json]

One live run on loopback (router, fusion ``--frames query``, actuator, armband and glasses replaying repetitions
3 and 4 of a synthetic subject back to back in real time, ~76 s: :mod:`peers.commands.demo`'s subject, model trained on
1-3, and processes), in four phases of equal length:
- A1: no dashboard;
- D: ``gazegrasp dashboard`` (its own process), no browser;
- B: the dashboard with one headless Chromium page attached (Debian's chromium through Playwright, on the same
  2 cores: in use the page is drawn on the operator's device, not the rig);
- A2: dashboard and browser stopped again.
Chromium is started before the replay and stays idle on about:blank outside B; B starts 1 s after the page
shows its first updates, A2 2 s after the dashboard stopped (start-up and shutdown are left out).

Figures:
- ``tick_to_command_ms_p50/p99`` per phase: the fusion peer's own EMG received -> command published (its
  ``--latency-log``), ``delta_p50_ms`` = B - mean(A1, A2) (the issue's bar: within noise, <= 0.1 ms),
  ``dashboard_only_delta_p50_ms`` = D - mean(A1, A2), ``noise_p50_ms`` = |A1 - A2|;
- ``page_latency_ms_p50/p99``: a command's decision time (fusion clock, monotonic, same host) -> the page drew an
  update showing it (``Date.now()`` after the draw; wall clock, mapped through this process's clocks);
- ``dashboard_cpu_pct``: the dashboard process's CPU time over phase B / wall time (100 = one core), and
  ``browser_cpu_pct`` for the Chromium processes (drawing at 20 Hz: the operator's device, not the rig's).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from edge import wire
from edge.json_values import percentile_or_none
from edge.keys import Keys
from peers.runtime import logs
from peers.runtime.demo_subject import cache_root, prepare_model, prepare_subject
from sim_sources.replay_plan import ReplayPlan, repetition_segments

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

HELD_OUT_REP = 4  # peers.runtime.demo_subject.HELD_OUT
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run", "--disable-dev-shm-usage"]


def _cpu_s(pids: list[int]) -> float:
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                parts = f.read().rsplit(")", 1)[1].split()
            total += (int(parts[11]) + int(parts[12])) / tick
        except (OSError, IndexError, ValueError):
            pass
    return total


def _children(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/task/{p}/children") as f:
                kids = [int(x) for x in f.read().split()]
        except OSError:
            kids = []
        out += kids
        todo += kids
    return out



def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, nargs="+", default=[0, 3, 6, 9])
    ap.add_argument("--repetitions", type=int, nargs="+", default=[3, HELD_OUT_REP],
                    help="repetitions replayed back to back (latency does not care that 3 was trained on)")
    ap.add_argument("--cache", default=None, help="demo cache directory (default: the demo's)")
    ap.add_argument("--chromium", default=os.environ.get("GAZEGRASP_CHROMIUM", "/usr/bin/chromium"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    # imported here, not at the top: keeps start-up fast
    from playwright.sync_api import sync_playwright

    from peers.runtime.fleet import LoopbackFleet
    from peers.runtime.supervision import Observer, free_port, wait_port
    from sim_sources import load_recording

    logs.configure()  # the demo's "generating/training..." lines, as under the gazegrasp script
    root = cache_root(args.cache)
    root.mkdir(parents=True, exist_ok=True)
    rec_dir = prepare_subject(root, "S001", 0, tuple(args.tasks))
    model_path = prepare_model(root, rec_dir, "small", None, True)
    rec = load_recording(rec_dir)
    segments = sorted(s for r in args.repetitions for s in repetition_segments(rec.labels.repetition, rec.emg_t, r))
    plan = ReplayPlan(str(rec_dir), None, tuple(segments))
    run_dir = root / "bench_dashboard"
    run_dir.mkdir(exist_ok=True)
    plan_path = plan.save(run_dir / "plan.json")
    lat_log = run_dir / "tick_to_command.npy"
    http = free_port()
    drawn_cmds: dict[int, float] = {}  # seq -> decision time (monotonic)
    phases: dict[str, tuple[float, float]] = {}
    with LoopbackFleet(run_dir, observer=Observer) as fleet:
        peers, flags, session = fleet.peers, fleet.flags, fleet.observer.session
        fleet.start("fusion", ["fusion", *flags, "--model", str(model_path), "--frames", "query", "--json", "--quiet",
                               "--latency-log", str(lat_log)])
        fleet.start("actuator", ["actuator", *flags, "--json"])
        lock = threading.Lock()

        def on_grasp(sample) -> None:
            c = wire.decode_grasp(sample.payload.to_bytes())
            with lock:
                drawn_cmds[c.seq] = c.t

        sub = session.declare_subscriber(Keys().grasp, on_grasp)
        fleet.wait_present({"fusion", "actuator"})
        start = time.monotonic() + 1.5
        fleet.start_replay_devices(plan_path, start, [*flags, "--speed", "1", "--linger", "1.0", "--json"])
        q = plan.duration_s / 4.0
        print(f"live replay {plan.duration_s:.0f} s: phases of ~{q:.1f} s (A1 / D dashboard / B dashboard + browser"
              " / A2)", file=sys.stderr)
        pw = sync_playwright().start()
        browser = pw.chromium.launch(executable_path=args.chromium, headless=True, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 1400})  # idle on about:blank outside B
        browser_pids = [p for p in _children(os.getpid()) if p not in {x.proc.pid for x in peers.values()}]
        time.sleep(max(0.0, start + 2.0 - time.monotonic()))
        phases["A1"] = (start + 2.0, start + q)
        time.sleep(max(0.0, start + q - time.monotonic()))
        dash = fleet.start("dashboard", ["dashboard", *flags, "--http", f"127.0.0.1:{http}", "--truth",
                                         str(plan_path), "--json"])
        wait_port(http, 60.0)
        d0 = time.monotonic() + 2.0
        time.sleep(2.0)
        cpu_dd0 = _cpu_s([dash.proc.pid])
        d1 = max(start + 2 * q, d0 + 5.0)
        time.sleep(max(0.0, d1 - time.monotonic()))
        cpu_dd1 = _cpu_s([dash.proc.pid])
        phases["D"] = (d0, d1)
        page.goto(f"http://127.0.0.1:{http}/")
        page.wait_for_function("() => window.__gg.updates > 5 && window.__gg.graspSeq !== null", timeout=60_000)
        b0 = time.monotonic() + 1.0
        time.sleep(1.0)
        cpu_d0, cpu_b0 = _cpu_s([dash.proc.pid]), _cpu_s(browser_pids)
        b1 = max(start + 3 * q, b0 + 5.0)
        time.sleep(max(0.0, b1 - time.monotonic()))
        cpu_d1, cpu_b1 = _cpu_s([dash.proc.pid]), _cpu_s(browser_pids)
        phases["B"] = (b0, b1)
        drawn = page.evaluate("window.__gg.drawn")
        mono_to_wall = time.time() - time.monotonic()
        page.goto("about:blank")
        dash_code = dash.stop()
        phases["A2"] = (time.monotonic() + 2.0, start + plan.duration_s)
        while peers["armband"].proc.poll() is None and time.monotonic() < start + plan.duration_s + 30:
            time.sleep(0.2)
        sub.undeclare()
        browser.close()
        pw.stop()
    codes = {name: code for name, code in fleet.codes.items() if name != "dashboard"}

    log = np.load(lat_log)  # (publish time monotonic, received -> published s, has vision)
    out: dict = {"phases_s": {k: round(b - a, 2) for k, (a, b) in phases.items()}}
    for name, (a, b) in phases.items():
        lat = log[(log[:, 0] >= a) & (log[:, 0] < b), 1] * 1e3
        out[name] = {"commands": int(len(lat)), "tick_to_command_ms_p50": percentile_or_none(lat, 50),
                     "tick_to_command_ms_p99": percentile_or_none(lat, 99)}
    if any(out[k]["commands"] == 0 for k in ("A1", "D", "B", "A2")):
        raise SystemExit(f"a phase has no commands (machine too loaded for these phase lengths?): {out}")
    ref50 = np.mean([out[k]["tick_to_command_ms_p50"] for k in ("A1", "A2")])
    ref99 = np.mean([out[k]["tick_to_command_ms_p99"] for k in ("A1", "A2")])
    out["delta_p50_ms"] = out["B"]["tick_to_command_ms_p50"] - ref50
    out["delta_p99_ms"] = out["B"]["tick_to_command_ms_p99"] - ref99
    out["dashboard_only_delta_p50_ms"] = out["D"]["tick_to_command_ms_p50"] - ref50
    out["dashboard_only_delta_p99_ms"] = out["D"]["tick_to_command_ms_p99"] - ref99
    out["noise_p50_ms"] = abs(out["A1"]["tick_to_command_ms_p50"] - out["A2"]["tick_to_command_ms_p50"])
    page_lat = []
    seen = set()
    for seq, wall_ms in drawn:
        if seq in drawn_cmds and seq not in seen:  # first draw showing that command
            seen.add(seq)
            page_lat.append(wall_ms - (drawn_cmds[seq] + mono_to_wall) * 1e3)
    out["page_latency_ms_p50"] = percentile_or_none(page_lat, 50)
    out["page_latency_ms_p99"] = percentile_or_none(page_lat, 99)
    out["page_updates_drawn"] = len(page_lat)
    wall_b = phases["B"][1] - phases["B"][0]
    out["dashboard_cpu_pct"] = 100.0 * (cpu_d1 - cpu_d0) / wall_b
    out["dashboard_cpu_pct_no_browser"] = 100.0 * (cpu_dd1 - cpu_dd0) / (phases["D"][1] - phases["D"][0])
    out["browser_cpu_pct"] = 100.0 * (cpu_b1 - cpu_b0) / wall_b
    out["exit_codes"] = {**codes, "dashboard": dash_code}
    if args.json:
        print(json.dumps(out))
    else:
        for k in ("A1", "D", "B", "A2"):
            v = out[k]
            print(f"{k:>3}: tick->command p50 {v['tick_to_command_ms_p50']:.3f} ms  "
                  f"p99 {v['tick_to_command_ms_p99']:.3f} ms  ({v['commands']} commands, {out['phases_s'][k]:.1f} s)")
        print(f"dashboard + browser - without: p50 {out['delta_p50_ms']:+.3f} ms  p99 {out['delta_p99_ms']:+.3f} ms; "
              f"dashboard alone: p50 {out['dashboard_only_delta_p50_ms']:+.3f} ms  "
              f"p99 {out['dashboard_only_delta_p99_ms']:+.3f} ms  "
              f"(A1 vs A2 p50 differ by {out['noise_p50_ms']:.3f} ms)")
        print(f"page latency (decision -> drawn): p50 {out['page_latency_ms_p50']:.1f} ms  "
              f"p99 {out['page_latency_ms_p99']:.1f} ms  ({out['page_updates_drawn']} draws)")
        print(f"dashboard CPU {out['dashboard_cpu_pct']:.1f} % with the browser, "
              f"{out['dashboard_cpu_pct_no_browser']:.1f} % without; browser CPU {out['browser_cpu_pct']:.1f} % "
              "(100 % = one core)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
