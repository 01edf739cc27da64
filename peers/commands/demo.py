"""``gazegrasp demo``: the whole system live on loopback with a synthetic subject (the README's main job).

1. Generates a synthetic subject (one static task per grasp by default, 4 repetitions; ``--tasks``), or
   reuses it from the cache (``--cache``, default ``$GAZEGRASP_CACHE_DIR/demo`` or ``~/.cache/gazegrasp/demo``).
2. Trains the multi-cue model on repetitions 1-3 (:func:`peers.runtime.training.train_recording`, the small grid
   by default so a first run stays well under 10 minutes), cached by subject/grid/backbone.
3. Starts a router, the fusion peer, the actuator, then the armband and glasses peers as separate processes
   on loopback (explicit ``tcp/127.0.0.1`` endpoints, multicast scouting off). The two device peers replay the
   held-out repetition 4 (each task's 4th movement with the rest before it, back to back:
   :mod:`sim_sources.replay_plan`) in real time, from one shared start instant. ``--duration`` shortens the replay.
4. Watches the commands as the actuator receives them: live progress (true vs commanded grasp, cues,
   fixations, latency) on stderr, once per second.
5. Summary: accuracy of the live commands against the synthetic ground truth (true EMG activity), the EMG-only
   and baseline (always rest) accuracy on the same stretches (the same pipeline object replayed offline with
   the EMG-only fallback), end-to-end command latency (EMG window captured → command at the actuator side)
   p50/p99, the fusion peer's own chunk-received → command-published latency, fixations detected (and how many
   were on the object about to be grasped), commands received/lost, messages rejected. ``--json`` prints it as
   one object. ``--kill-glasses-at S`` kills the glasses peer S seconds into the replay (degraded mode: the
   commands must continue, EMG-only).

With ``--data DIR --preset NAME|--layout ...`` the demo replays a REAL subject's files instead
(:mod:`peers.runtime.real_demo`).

Exit code 0 only if the run was clean: every peer exited normally (bar the one killed on purpose), commands
kept coming (none lost), no malformed message. Samples rejected as late (beyond the fusion's bounded wait, e.g.
on an overloaded machine) are reported with their reasons.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from edge.json_values import percentile_or_none
from edge.taxonomy import GRASPS, protocol_tasks
from peers.runtime.arguments import add_backbone_argument, add_list_argument, positive_float
from peers.runtime.demo_subject import HELD_OUT, cache_root, log_step, prepare_model, prepare_subject
from peers.runtime.fleet import DEVICE_EXIT_WAIT_S, IN_FLIGHT_S, REPLAY_OVERRUN_S, LoopbackFleet, SystemObserver
from peers.runtime.supervision import Peer
from sim_sources.replay_plan import ReplayPlan, repetition_segments

LOG = logging.getLogger(__name__)

#: one static seated task per grasp (its first object): every grasp, with the many-to-many objects
DEMO_TASKS = tuple(i for i, t in enumerate(protocol_tasks()) if t.dynamic == 0 and t.position == 0)[::3]
#: the replay starts this long after the device peers are spawned, s: their interpreters start meanwhile, so
#: both begin from the same instant without losing the first samples
REPLAY_START_DELAY_S = 1.5
#: the device peers keep serving (clock probes, frame queries) this long after their replay ends, s
DEVICE_LINGER_S = 1.0
#: the watch loop's poll period and its progress line's period, s
WATCH_POLL_S, PROGRESS_PERIOD_S = 0.05, 1.0
#: a fixation counts as on a movement's object when the object was looked at within this of it, s (half a
#: 100 Hz gaze sample either side: the fixation time and the truth table are on different grids)
FIXATION_MATCH_S = 0.05
#: a fixation belongs to a movement from this long before its cue until this long after it ends, s (the eye
#: leads the hand by 0.5-1.8 s in the generator; it may stay on the object shortly after release)
FIXATION_LEAD_S, FIXATION_TRAIL_S = 1.5, 1.0
#: commands after killing the glasses count as degraded-mode commands from this long after the kill, s: well
#: after the fusion's stale-stream timeout (250 ms)
STALE_AFTER_KILL_S = 0.5
#: the command gap at the kill is measured over [kill - before, kill + after], s
KILL_GAP_WINDOW_S = (1.0, 2.0)
#: the progress line's latency is the median over the last this many commands (1 s of 10 ms commands)
PROGRESS_COMMANDS = 100
#: a command's EMG time is matched to the sample at or just before it: a quarter sample of slack absorbs the
#: float rounding of device times (a whole sample would pick the next one)
SAMPLE_SLACK = 0.25


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cache", default=None, help="cache directory for the subject and the model")
    parser.add_argument("--subject", default="S001", help="id of the synthetic subject to generate (default S001)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic subject (default 0)")
    add_list_argument(parser, "--tasks", item=int, what="task indices", example="0,9,48", default=None,
                      help="task indices into edge.taxonomy.protocol_tasks() (default: one per grasp)")
    parser.add_argument("--grid", choices=["small", "paper"], default="small", help="training grid (default small)")
    add_backbone_argument(parser)
    parser.add_argument("--no-vision", action="store_true", help="EMG-only model and fusion")
    parser.add_argument("--duration", type=float, default=None, help="replay at most S seconds (default: all)")
    parser.add_argument("--speed", type=positive_float, default=1.0, help="replay speed (1 = real time)")
    parser.add_argument("--vote-k", type=int, default=None, help="majority vote length (fusion default if omitted)")
    parser.add_argument("--kill-glasses-at", type=float, default=None, metavar="S",
                        help="kill the glasses peer S seconds into the replay (degraded-mode demonstration)")
    parser.add_argument("--port", type=int, default=0, help="router port on 127.0.0.1 (default: a free one)")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    parser.add_argument("--dashboard", nargs="?", const="127.0.0.1:8080", default=None, metavar="HOST:PORT",
                        help="also run the web dashboard (default address 127.0.0.1:8080; true grasps shown)")
    parser.add_argument("--dashboard-token", default=None, help="the dashboard's --token (needed off loopback)")
    # imported here, not at the top: keeps start-up fast
    from peers.runtime import real_demo  # a REAL subject's files (--data DIR --preset NAME): issue 25

    real_demo.add_arguments(parser)


# ---------------------------------------------------------------------------------------------------- processes
# ---------------------------------------------------------------------------------------------------- scoring
def fixation_targets(rec, r_times: np.ndarray) -> int:
    """How many fixations (recording times) fall on the object of the movement they precede or belong to."""
    if rec.truth is None or len(rec.truth.fixations) == 0 or not rec.movements:
        return 0
    tf = np.asarray(rec.truth.fixations)
    hits = 0
    for r in r_times:
        k = np.flatnonzero((tf[:, 0] <= r + FIXATION_MATCH_S) & (tf[:, 1] >= r - FIXATION_MATCH_S))
        if not len(k):
            continue
        looked = {int(tf[i, 2]) for i in k}
        for m in rec.movements:
            if m.stimulus_start - FIXATION_LEAD_S <= r <= m.stimulus_end + FIXATION_TRAIL_S and m.object in looked:
                hits += 1
                break
    return hits


# ---------------------------------------------------------------------------------------------------- main
def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from peers.runtime import real_demo

    if real_demo.uses_segments(args):
        return real_demo.main(args)
    # imported here, not at the top: keeps start-up fast
    from sim_sources import load_recording
    from sim_sources.synthetic import truth_labels

    if args.dashboard:  # check its address before any work
        # imported here, not at the top: keeps start-up fast
        from peers.dashboard import parse_http, resolve_token

        resolve_token(args.dashboard_token, parse_http(args.dashboard)[0])
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    root = cache_root(args.cache)
    root.mkdir(parents=True, exist_ok=True)
    tasks = tuple(args.tasks) if args.tasks else DEMO_TASKS
    rec_dir = prepare_subject(root, args.subject, args.seed, tasks)
    timings["subject_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    model_path = prepare_model(root, rec_dir, args.grid, args.backbone, not args.no_vision)
    timings["train_s"] = time.perf_counter() - t1

    rec = load_recording(rec_dir)
    labels = truth_labels(rec)
    plan = ReplayPlan(str(rec_dir), None, repetition_segments(rec.labels.repetition, rec.emg_t, HELD_OUT))
    plan = plan.capped(args.duration)
    run_dir = root / "run"
    run_dir.mkdir(exist_ok=True)
    plan_path = plan.save(run_dir / "plan.json")
    reference = _offline_reference(rec, labels, model_path, plan, timings)

    with LoopbackFleet(run_dir, args.port, device_wait_s=DEVICE_EXIT_WAIT_S) as fleet:
        start, killed_at = _run_live(fleet, args, model_path, plan, plan_path, rec, labels, timings)
    peers, observer = fleet.peers, fleet.observer
    with observer.lock:
        commands = list(observer.commands)
        fixations = list(observer.fixations)
        postures = list(observer.postures)
        wire_rejected = observer.rejected
        observer_errors = observer.stats.totals()["handler_errors"]
    if "armband" not in peers:
        for p in peers.values():
            LOG.error(f"--- {p.name} ---\n{p.tail()}")
        return 1

    summary = _summarize(rec, labels, plan, start, commands, fixations, postures, peers, fleet.codes, killed_at,
                         args.speed)
    summary.update({**reference, "wire_rejected_at_actuator_side": wire_rejected, "timings_s": timings,
                    "model": str(model_path), "recording": str(rec_dir)})
    summary["rejected"] += wire_rejected
    summary["malformed"] += wire_rejected
    summary["handler_errors"] += observer_errors
    if "dashboard" in peers:
        summary["dashboard"] = peers["dashboard"].json()
    summary["clean"] = _run_was_clean(summary, fleet.codes, peers)
    return _report(summary, peers, args.json)


def _offline_reference(rec, labels, model_path: Path, plan, timings: dict[str, float]) -> dict[str, float | None]:
    """The references on the same stretches, through the same pipeline object offline: the EMG-only fallback's
    accuracy and the always-rest baseline."""
    # imported here, not at the top: keeps start-up fast
    from edge.frontend import FrontEnd, FrontEndParams
    from edge.online_evaluation import RunParams, run_recording
    from edge.online_predictor import OnlinePredictor
    from edge.pipeline import PipelineParams
    from peers.runtime.model_files import load_model

    model = load_model(model_path)
    t2 = time.perf_counter()
    emg_only = run_recording(rec, OnlinePredictor(model), FrontEnd(rec.emg_fs, rec.n_channels, FrontEndParams()),
                             None, RunParams(pipeline=PipelineParams()), plan.segments)
    timings["offline_reference_s"] = time.perf_counter() - t2
    true_ref = _labels_at(rec, labels, emg_only.t)
    return {"accuracy_emg_only": float(np.mean(emg_only.grasp == true_ref)) if len(true_ref) else None,
            "baseline_accuracy": float(np.mean(true_ref == 0)) if len(true_ref) else None}


def _run_live(fleet: LoopbackFleet, args: argparse.Namespace, model_path: Path, plan, plan_path: Path, rec, labels,
              timings: dict[str, float]) -> tuple[float, float | None]:
    """Start the dashboard (if asked), fusion and actuator, then the replaying device peers, and watch the run;
    (the replay's start instant, when the glasses were killed)."""
    peers, flags = fleet.peers, fleet.flags
    if args.dashboard:
        dash_argv = ["dashboard", *flags, "--http", args.dashboard, "--truth", str(plan_path), "--json"]
        fleet.start("dashboard", dash_argv + (["--token", args.dashboard_token] if args.dashboard_token else []))
        log_step(f"dashboard: http://{args.dashboard}/ (log {peers['dashboard'].log})")
    fusion_argv = ["fusion", *flags, "--model", str(model_path), "--frames", "query", "--json"]
    if args.vote_k:
        fusion_argv += ["--vote-k", str(args.vote_k)]
    if args.no_vision:
        fusion_argv.append("--no-vision")
    fleet.start("fusion", fusion_argv)
    if _has_module("peers.actuator"):
        fleet.start("actuator", ["actuator", *flags, "--json"])
    log_step(f"waiting for the fusion peer (model {model_path.name})...")
    fleet.wait_present({"fusion"} | ({"actuator"} if "actuator" in peers else set()))
    start = time.monotonic() + REPLAY_START_DELAY_S
    fleet.start_replay_devices(plan_path, start, [*flags, "--speed", str(args.speed), "--linger",
                                                  str(DEVICE_LINGER_S), "--json"])
    log_step(f"replaying held-out repetition {HELD_OUT}: {len(plan.segments)} movements, "
             f"{plan.duration_s:.0f} s at {args.speed:g}x")
    t3 = time.perf_counter()
    killed_at = _watch(fleet.observer, peers, plan, rec, labels, start, args.speed, args.kill_glasses_at)
    time.sleep(IN_FLIGHT_S)
    timings["live_s"] = time.perf_counter() - t3
    return start, killed_at


def _report(summary: dict, peers: dict[str, Peer], as_json: bool) -> int:
    """Print the summary (one JSON object or lines for a person) and the logs of failed peers; the exit code."""
    if as_json:
        print(json.dumps(summary), flush=True)
    else:
        _print_summary(summary)
    if not summary["clean"]:
        for p in peers.values():
            if p.proc.returncode not in (0, None) and not p.killed:
                LOG.error(f"--- {p.name} (exit {p.proc.returncode}) ---\n{p.tail()}")
    return 0 if summary["clean"] else 1


def _has_module(name: str) -> bool:
    return importlib.util.find_spec(name) is not None


def _labels_at(rec, labels, r: np.ndarray) -> np.ndarray:
    r = np.asarray(r, np.float64)
    ok = np.isfinite(r)
    idx = np.clip(np.searchsorted(rec.emg_t, np.where(ok, r, 0.0) - SAMPLE_SLACK / rec.emg_fs), 0, len(rec.emg_t) - 1)
    out = np.asarray(labels.best_grasp)[idx].astype(np.int64)
    return np.where(ok, out, -1)


def _capture_local(plan, start: float, device_t: np.ndarray, speed: float) -> np.ndarray:
    """The monotonic instant the replay captured device time(s) ``device_t`` (exact: shared start instant)."""
    return start + (np.asarray(device_t, np.float64) - plan.starts[0]) / speed


def _rec_times(plan, start: float, local: np.ndarray, speed: float) -> np.ndarray:
    """Recording times of compute-unit (monotonic) times, through the shared replay start instant."""
    return plan.to_recording_time(plan.starts[0] + (np.asarray(local, np.float64) - start) * speed)


def _watch(observer: SystemObserver, peers: dict[str, Peer], plan, rec, labels, start: float, speed: float,
           kill_glasses_at: float | None) -> float | None:
    """Live progress until the armband's replay ends; kill the glasses on request."""
    killed_at = None
    end_by = start + plan.duration_s / speed + REPLAY_OVERRUN_S
    next_print = time.monotonic() + PROGRESS_PERIOD_S
    while peers["armband"].proc.poll() is None and time.monotonic() < end_by:
        time.sleep(WATCH_POLL_S)
        now = time.monotonic()
        if kill_glasses_at is not None and killed_at is None and now - start >= kill_glasses_at:
            peers["glasses"].kill()
            killed_at = now
            log_step(f"killed the glasses peer at {now - start:.1f} s")
        if now >= next_print:
            next_print += PROGRESS_PERIOD_S
            with observer.lock:
                recent = [(t, c) for t, c in observer.commands[-PROGRESS_COMMANDS:] if c.source_t]
                n_fix, n_cmd = len(observer.fixations), len(observer.commands)
            if not recent:
                log_step(f"t={now - start:5.1f} s  waiting for commands")
                continue
            t_rx, cmd = recent[-1]
            r = plan.to_recording_time(np.array([cmd.source_t["emg"]]))
            true = int(_labels_at(rec, labels, r)[0])
            lat = (np.array([t for t, _ in recent])
                   - _capture_local(plan, start, np.array([c.source_t["emg"] for _, c in recent]), speed)) * 1e3
            name = GRASPS[true] if 0 <= true < len(GRASPS) else "?"
            log_step(f"t={now - start:5.1f} s  true {name:<22} command {cmd.name:<22} "
                 f"cues {'+'.join(cmd.cues) or 'none':<8} fixations {n_fix:3d}  commands {n_cmd:5d}  "
                 f"latency p50 {np.median(lat):5.1f} ms")
    return killed_at


def _summarize(rec, labels, plan, start, commands, fixations, postures, peers, codes, killed_at,
               speed: float) -> dict:
    live = [(t, c) for t, c in commands if c.source_t]
    r = plan.to_recording_time(np.array([c.source_t["emg"] for _, c in live]))
    true = _labels_at(rec, labels, r)
    pred = np.array([c.grasp for _, c in live], np.int64)
    ok = true >= 0
    # latency: the instant the window's last EMG sample was captured (exact, from the shared replay start and
    # the command's device time) -> the command received here; independent of the fusion's clock estimate
    lat = list((np.array([t for t, _ in live]) - _capture_local(plan, start, np.array([c.source_t["emg"] for _, c
                                                                                      in live]), speed)) * 1e3)
    seqs = sorted(c.seq for _, c in commands)
    lost = (seqs[-1] - seqs[0] + 1 - len(set(seqs))) if seqs else 0
    fusion = peers["fusion"].json() if "fusion" in peers else {}
    fix_r = _rec_times(plan, start, np.array([f.t for f in fixations]), speed)
    out: dict[str, Any] = {
        "accuracy": float(np.mean(pred[ok] == true[ok])) if ok.any() else None,
        "latency_ms_p50": percentile_or_none(lat, 50), "latency_ms_p99": percentile_or_none(lat, 99),
        "tick_to_command_ms_p50": fusion.get("tick_to_command_ms_p50"),
        "tick_to_command_ms_p99": fusion.get("tick_to_command_ms_p99"),
        "fixations": len(fixations), "fixations_on_target": fixation_targets(rec, fix_r[np.isfinite(fix_r)]),
        "commands": len(commands), "commands_safe": len(commands) - len(live), "lost_commands": int(lost),
        "commands_with_cnn": int(sum("cnn" in c.cues for _, c in live)),
        "postures": len(postures), "replayed_s": plan.duration_s,
        "rejected": int(fusion.get("rejected") or 0), "rejected_by": fusion.get("rejected_by", {}),
        "handler_errors": int(fusion.get("handler_errors") or 0),
        "dropped_before_clock_sync": fusion.get("dropped_unsynced", {}),
        "malformed": int(sum(n for k, n in fusion.get("rejected_by", {}).items()
                             if k.startswith("wire.") or k.endswith((".shape", ".non_finite", ".future")))),
        "fusion": fusion, "exit_codes": codes,
    }
    if killed_at is not None:
        after = [c for t, c in live if t > killed_at + STALE_AFTER_KILL_S]
        before = [c for t, c in commands if t <= killed_at]
        out["glasses_killed_at_s"] = killed_at - start
        out["commands_after_kill"] = len(after)
        out["cues_after_kill"] = sorted({"+".join(c.cues) for c in after})
        before_s, after_s = KILL_GAP_WINDOW_S
        out["command_gap_ms_at_kill"] = _max_gap_ms([t for t, _ in commands
                                                     if killed_at - before_s <= t <= killed_at + after_s])
        out["commands_before_kill"] = len(before)
    return out


def _max_gap_ms(times: list[float]) -> float | None:
    return float(np.max(np.diff(times)) * 1e3) if len(times) > 1 else None


def _run_was_clean(summary: dict, codes: dict[str, int], peers: dict[str, Peer]) -> bool:
    """Every peer exited normally (bar one killed on purpose), commands came and none was lost, no malformed
    message anywhere, no handler error (a bug). Late samples (beyond the fusion's bounded wait) are reported,
    not counted against it."""
    procs_ok = all(code == 0 for name, code in codes.items() if not peers[name].killed)
    return bool(procs_ok and summary["commands"] > 0 and summary["lost_commands"] == 0
                and summary["malformed"] == 0 and summary["handler_errors"] == 0)


def _counts(counts: dict[str, Any]) -> str:
    """``{"late": 3, "wire.bad": 1}`` -> ``"late 3, wire.bad 1"`` (``"none"`` when empty or all zero)."""
    items = [f"{k} {v}" for k, v in sorted(counts.items()) if v]
    return ", ".join(items) or "none"


def _print_summary(s: dict) -> None:
    """The summary as aligned lines for a person (``--json`` prints the same figures as one object)."""
    def pct(x):
        return "n/a" if x is None else f"{100 * x:.1f} %"

    def ms(x):
        return "n/a" if x is None else f"{x:.2f} ms"

    timings = ", ".join(f"{k.removesuffix('_s').replace('_', ' ')} {v:.1f} s" for k, v in s["timings_s"].items())
    exits = ", ".join(f"{name} {code}" for name, code in s["exit_codes"].items())
    lines = [
        "", "gazegrasp demo — summary (held-out repetition, live over Zenoh on loopback)",
        f"  accuracy (live commands)      {pct(s['accuracy'])}",
        f"  accuracy EMG-only             {pct(s['accuracy_emg_only'])}",
        f"  baseline (always rest)        {pct(s['baseline_accuracy'])}",
        f"  command latency p50 / p99     {ms(s['latency_ms_p50'])} / {ms(s['latency_ms_p99'])}"
        "  (EMG window captured -> command received)",
        f"  fusion chunk -> command       {ms(s['tick_to_command_ms_p50'])} / {ms(s['tick_to_command_ms_p99'])}",
        f"  fixations detected            {s['fixations']} ({s['fixations_on_target']} on the grasped object)",
        f"  commands                      {s['commands']} ({s['commands_with_cnn']} with the CNN cue, "
        f"{s['commands_safe']} safe, {s['lost_commands']} lost)",
        f"  messages rejected             {s['rejected']} ({s['malformed']} malformed): {_counts(s['rejected_by'])}",
        f"  dropped before clock sync     {_counts(s['dropped_before_clock_sync'])}",
        f"  handler errors (bugs)         {s['handler_errors']}",
        f"  replayed                      {s['replayed_s']:.1f} s",
        f"  timings                       {timings}",
    ]
    if "glasses_killed_at_s" in s:
        lines.append(f"  glasses killed at {s['glasses_killed_at_s']:.1f} s: {s['commands_after_kill']} commands "
                     f"after, cues {', '.join(s['cues_after_kill']) or 'none'}, longest gap "
                     f"{ms(s['command_gap_ms_at_kill'])}")
    lines.append(f"  clean run                     {'yes' if s['clean'] else 'NO'} (exit codes: {exits})")
    print("\n".join(lines), flush=True)
