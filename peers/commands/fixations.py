"""``gazegrasp fixations --data RECORDING [--json]``: run the online fixation detector over a recording.

The recording is replayed through :class:`edge.frontend.FrontEnd` in 10 ms EMG chunks, gaze pushed up to each
chunk's last sample (``--offline`` runs the vectorized twin instead: same results, faster). Prints the
fixations; on a recording with ground truth also the quality block (hit rate, false fixations per minute,
timing, relabeled onset error: see :mod:`edge.fixation_quality`). ``--plot FILE.png`` draws the paper's
Fig. 1 view (AvgRmsEmg with its upper Bollinger band and onsets, volatility with its threshold, fixations).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from edge.frontend import FrontEnd, FrontEndOutput, process_recording
from edge.json_values import json_safe
from edge.powerline import remove_powerline
from edge.recording import RecordingError
from edge.ticks import SignalError
from peers.runtime.arguments import add_data_argument, check_subject, data_path
from peers.runtime.frontend_options import add_frontend_arguments, frontend_params


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_data_argument(parser, "recording directory, directory of subjects, or MDS1 .mat file",
                      positional_alias=True)
    parser.add_argument("--subject", default=None, help="subject to pick from a multi-subject directory")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--offline", action="store_true", help="use the vectorized offline twin (same results)")
    parser.add_argument("--no-relabel", action="store_true", help="skip the relabeling part of the quality block")
    add_frontend_arguments(parser)
    parser.add_argument("--plot", default=None, metavar="PNG", help="write a Fig. 1-style plot")
    parser.add_argument("--plot-range", type=float, nargs=2, default=None, metavar=("T0", "T1"),
                        help="time range of the plot, s (default: the first 30 s)")


def run_online(rec, cfg, progress: bool = True):
    """Replay ``rec`` through the online front end in tick-sized chunks; returns the concatenated output."""
    # imported here, not at the top: keeps start-up fast
    from tqdm import tqdm

    fe = FrontEnd(rec.emg_fs, rec.n_channels, cfg)
    chunk = max(int(round(cfg.mdwt.step_s * rec.emg_fs)), 1)
    parts, g = [], 0
    n = len(rec.emg)
    with tqdm(total=n, unit="sample", unit_scale=True, disable=None if progress else True, file=sys.stderr,
              desc="fixations") as bar:
        for i in range(0, n, chunk):
            j = min(i + chunk, n)
            hi = int(np.searchsorted(rec.gaze_t, rec.emg_t[j - 1], side="right"))
            if hi > g:
                fe.push_gaze(rec.gaze_t[g:hi], rec.gaze_xy[g:hi], rec.gaze_valid[g:hi])
                g = hi
            parts.append(fe.push_emg(rec.emg_t[i], rec.emg[i:j]))
            bar.update(j - i)
    return FrontEndOutput.concatenate(parts, fe.n_features)


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from sim_sources import load_recording

    check_subject(str(data_path(args)), args.subject)
    rec = load_recording(data_path(args), args.subject)  # a RecordingError: one line, exit 1 (peers.cli)
    cfg = frontend_params(args)
    t0 = time.perf_counter()
    try:
        out = process_recording(rec, cfg) if args.offline else run_online(rec, cfg, progress=not args.json)
    except SignalError as exc:  # the recording's signals cannot be processed: a data error like a bad file
        raise RecordingError(f"{rec.subject}: {exc}") from exc
    elapsed = time.perf_counter() - t0
    result = {
        "subject": rec.subject,
        "mode": "offline" if args.offline else "online",
        "duration_s": rec.duration_s,
        "elapsed_s": elapsed,
        "onsets": int(out.onsets.onset_id[-1]) if len(out.onsets.onset_id) else 0,
        "resets": out.resets,
        "fixations": [f.to_dict() for f in out.fixations],
    }
    if rec.truth is not None:
        result["quality"] = _quality(rec, out, args.no_relabel)
    if args.plot:
        _plot(rec, out, args.plot, args.plot_range, cfg)
        result["plot"] = args.plot
    if args.json:
        print(json.dumps(json_safe(result)))
    else:
        _print_text(result)
    return 0


def _quality(rec, out, no_relabel: bool) -> dict:
    # imported here, not at the top: keeps start-up fast
    from edge.fixation_quality import score_fixations
    from edge.relabel import relabel_intervals

    relabeled = None
    if not no_relabel and rec.labels is not None:
        relabeled = relabel_intervals(remove_powerline(np.asarray(rec.emg), rec.emg_fs), rec.emg_fs, rec.labels)
    return score_fixations(rec, out.fixations, relabeled)


def _print_text(result: dict) -> None:
    print(f"{result['subject']}: {len(result['fixations'])} fixations, {result['onsets']} onsets in "
          f"{result['duration_s']:.1f} s ({result['mode']}, {result['elapsed_s']:.1f} s)")
    print(f"{'id':>5} {'t s':>9} {'start s':>9} {'dur s':>6} {'x':>6} {'y':>6} {'disp':>7} {'onset':>6}")
    for f in result["fixations"]:
        print(f"{f['id']:5d} {f['t']:9.3f} {f['start']:9.3f} {f['duration']:6.2f} {f['x']:6.3f} {f['y']:6.3f} "
              f"{f['dispersion']:7.4f} {f['onset_id']:6d}")
    q = result.get("quality")
    if q:
        print("quality: " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in q.items()))


def _plot(rec, out, path: str, span, cfg) -> None:
    # imported here, not at the top: keeps start-up fast
    from peers.evaluation.figures import mark_synthetic, pyplot
    from sim_sources import is_synthetic

    plt = pyplot()
    t0, t1 = span if span else (float(out.tick_t[0]) if len(out.tick_t) else 0.0, 0.0)
    if not span:
        t1 = t0 + 30.0
    sel = (out.tick_t >= t0) & (out.tick_t <= t1)
    t = out.tick_t[sel]
    avg = out.onsets.avg_rms
    m = cfg.onsets.boll_len()
    upper = np.full(len(avg), np.nan)
    if len(avg) >= m:
        w = np.lib.stride_tricks.sliding_window_view(avg, m)
        upper[m - 1:] = w.mean(axis=1) + cfg.onsets.eta * w.std(axis=1)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(12, 6), sharex=True)
    ax1.plot(t, avg[sel] * 1e6, color="tab:blue", lw=1, label="AvgRmsEmg")
    ax1.plot(t, upper[sel] * 1e6, color="tab:green", lw=0.8, label="upper Bollinger band")
    act = out.onsets.active[sel]
    ax1.fill_between(t, 0, np.nanmax(avg[sel] * 1e6) if sel.any() else 1, where=act, color="tab:red", alpha=0.3,
                     step="mid", label="onset")
    ax1.set_ylabel("uV")
    ax1.legend(loc="upper right", fontsize=8)
    ax2.plot(t, out.gaze.volatility[sel], color="m", lw=1, label="gaze volatility")
    ax2.plot(t, out.gaze.threshold[sel], color="gold", lw=1.2,
             label=f"threshold ({cfg.fixations.percentile:g}th percentile)")
    fx = [f for f in out.fixations if t0 <= f.t <= t1]
    ax2.plot([f.t for f in fx], [f.dispersion for f in fx], "ko", mfc="none", label="fixations")
    if rec.truth is not None:
        for mv in rec.truth.movements:
            if t0 <= mv.emg_onset <= t1:
                for ax in (ax1, ax2):
                    ax.axvline(mv.emg_onset, color="k", ls=":", lw=0.8)
    ax2.set_ylabel("normalized")
    ax2.set_xlabel("time (s)")
    ax2.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{rec.subject}: fixation detection (dotted: true EMG onsets)")
    fig.tight_layout()
    mark_synthetic(fig, is_synthetic(rec.meta))
    fig.savefig(path, dpi=110)
    plt.close(fig)
