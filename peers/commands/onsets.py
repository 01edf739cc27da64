"""``gazegrasp onsets --data DIR [--preset NAME | --layout PATTERN --fs HZ] [--calibrate SPLIT] [--rule NAME]``:
grasp-onset times per file and their false-onset / detection rates (docs/onsets.md).

Data: a real dataset of one file per repetition x class (``--preset``/``--layout``, :mod:`sim_sources.segments`),
or a recording / directory of subjects / MDS1 ``.mat`` (:func:`sim_sources.load_recording`). Each file is run
through the causal powerline filter and the online detector from its own start (files are never glued, except
that ``--splice-rest`` also scores rest -> movement transitions made of a rest file followed by a movement file).

- ``--calibrate SPLIT``: each subject's rest level is learned from the rest files of that split/session/day
  (:func:`edge.onset_rules.fit_reference`); those files are not scored. Without it a referenced rule learns the
  rest level from each file's first ``--init-s`` (files shorter than that get no onset: counted).
- Rates: false onsets per minute of rest (rest-class files / rest-labelled time) and, on rest -> movement
  transitions, the fraction detected within [-100, +300] ms of the baseline-threshold reference onset and the
  median delay (:mod:`edge.onset_eval`).
- ``--plot FILE.png --file RELPATH``: the envelope, its threshold, the score and the onsets of one file.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from peers.runtime.arguments import add_data_argument, data_path
from peers.runtime.errors import UsageError

#: rule-parameter flags -> OnsetParams fields
_PARAM_FLAGS = {"eta": "Bollinger threshold (paper/gated, default 2)",
                "min_relative_std": "relative-width gate of rule gated (default 0.05)",
                "h": "threshold = rest mean + h x rest SD (default 3)",
                "on_ratio": "rest rule: onset threshold >= this x rest level (default 2)",
                "off_ratio": "rest rule: release below this x rest level (default 1.5)",
                "env_s": "rest rule: AvgRmsEmg window, s (default 0.1)",
                "min_on_s": "rest rule: above threshold this long before an onset, s (default 0.03)",
                "min_off_s": "rest rule: below release this long before it ends, s (default 0.2)",
                "track_s": "rest rule: rest-level tracking time constant, s (default 60; 0 off)",
                "init_s": "without --calibrate: initial rest period learned, s (default 1.5)",
                "settle_s": "referenced rules: quiet this long after a file's start (filters settling), s "
                            "(default 0.3)",
                "highpass_hz": "high-pass before the referenced rules' envelope, Hz (default 20)"}


@dataclass(frozen=True)
class OnsetsOptions:
    """The command's options, checked once."""

    data: Path
    rule: str
    params: Any  # edge.onsets.OnsetParams
    calibrate: str | None
    splice_rest: bool
    subject: str | None
    mains_hz: float
    plot: Path | None
    file: str | None
    json: bool


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # imported here, not at the top: keeps start-up fast
    from edge.onset_params import RULES
    from sim_sources.segments import add_layout_arguments

    add_data_argument(parser, "a real dataset's root (with --preset/--layout), a recording, a directory of "
                              "subjects or an MDS1 .mat")
    add_layout_arguments(parser)
    parser.add_argument("--subject", default=None, help="a recording directory's subject, or one subject of a "
                                                        "real dataset")
    parser.add_argument("--calibrate", default=None, metavar="SPLIT",
                        help="learn each subject's rest level from the rest files of this split/session/day; "
                             "each[:N]: each session's from its own first N rest repetitions (default 1: the "
                             "rest recorded when the armband is put on)")
    parser.add_argument("--rule", default="rest", choices=RULES, help="onset rule (default rest)")
    parser.add_argument("--splice-rest", action="store_true",
                        help="also score transitions made of a rest file followed by each movement file (for "
                             "datasets whose movement files begin mid-contraction)")
    parser.add_argument("--mains-hz", type=float, default=50.0, help="powerline frequency (default 50)")
    g = parser.add_argument_group("rule parameters (edge.onsets.OnsetParams)")
    for name, help_ in _PARAM_FLAGS.items():
        g.add_argument("--" + name.replace("_", "-"), dest=name, type=float, default=None, help=help_)
    parser.add_argument("--plot", default=None, metavar="FILE.png", help="plot one file (needs --file)")
    parser.add_argument("--file", default=None, metavar="RELPATH", help="the file to plot (relative to --data)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def options(args: argparse.Namespace) -> OnsetsOptions:
    # imported here, not at the top: keeps start-up fast
    from edge.onsets import OnsetParams

    values = {name: getattr(args, name) for name in _PARAM_FLAGS if getattr(args, name, None) is not None}
    try:
        params = OnsetParams(rule=args.rule, **values)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if (args.plot is None) != (args.file is None):
        raise UsageError("--plot FILE.png and --file RELPATH go together")
    if args.plot is not None and not args.plot.lower().endswith(".png"):
        raise UsageError(f"--plot {args.plot}: a .png file name")
    if not args.mains_hz > 0:
        raise UsageError(f"--mains-hz {args.mains_hz}: a frequency > 0")
    return OnsetsOptions(Path(data_path(args)), args.rule, params, args.calibrate, args.splice_rest, args.subject,
                         float(args.mains_hz), Path(args.plot) if args.plot else None, args.file, bool(args.json))


# ------------------------------------------------------------------------------------------------- detection

def _filtered(emg: np.ndarray, fs: float, opts: OnsetsOptions, raw: bool) -> np.ndarray:
    # imported here, not at the top: keeps start-up fast
    from edge.powerline import PowerlineParams, causal_powerline

    x = np.asarray(emg, np.float64)
    return causal_powerline(x, fs, PowerlineParams(mains_hz=opts.mains_hz)) if raw and len(x) else x


def detect(emg: np.ndarray, fs: float, params, reference=None):
    """(tick ends (K,), OnsetTrack, onset times s) of one file: the online detector's offline twin."""
    # imported here, not at the top: keeps start-up fast
    from edge.onset_eval import onset_times
    from edge.onsets import onsets_offline

    ends, track = onsets_offline(emg, fs, params, reference=reference)
    return ends, track, onset_times(ends, track.active, fs)


def _scored_s(track, params) -> float:
    """Time of a file where the detector could fire: ticks with a defined envelope (and learned reference)."""
    ok = np.isfinite(track.threshold) if params.referenced else np.isfinite(track.bollinger)
    return float(ok.sum()) * params.step_s


class _Run:
    """Accumulates files, tallies and rejections (one per command run)."""

    def __init__(self, opts: OnsetsOptions) -> None:
        # imported here, not at the top: keeps start-up fast
        from edge.onset_eval import ReferenceParams, RestTally, TransitionTally

        self.opts = opts
        self.rp = ReferenceParams()
        self.rest, self.trans = RestTally(), TransitionTally(self.rp.early_s, self.rp.late_s)
        self.splice = TransitionTally(self.rp.early_s, self.rp.late_s)
        self.files: list[dict] = []
        self.rejected: dict[str, int] = {}
        self.subjects: dict[str, dict] = {}
        self._subject_rest: dict[str, RestTally] = {}
        self.plot_data = None

    def add_rest(self, subject: str, onsets: int, seconds: float) -> None:
        # imported here, not at the top: keeps start-up fast
        from edge.onset_eval import RestTally

        self.rest.add(onsets, seconds)
        self._subject_rest.setdefault(subject, RestTally()).add(onsets, seconds)

    def subject_rest(self, subject: str):
        tally = self._subject_rest.get(subject)
        return None if tally is None else tally.per_minute

    def reject(self, reason: str, n: int = 1) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + n

    def summary(self) -> dict:
        # imported here, not at the top: keeps start-up fast
        from edge.onset_eval import _r

        out = {"rule": self.opts.rule, "params": asdict(self.opts.params), "calibrate": self.opts.calibrate,
               "files": self.files,
               "rest": {"files": self.rest.files, "minutes": _r(self.rest.seconds / 60), "onsets": self.rest.onsets,
                        "per_minute": _r(self.rest.per_minute)},
               "transitions": self.trans.summary(), "rejected": self.rejected, "subjects": self.subjects}
        if self.opts.splice_rest:
            out["spliced_transitions"] = self.splice.summary()
        return out


def _baseline(cal: list[np.ndarray], fs: float, rp) -> tuple[float, float] | None:
    # imported here, not at the top: keeps start-up fast
    from edge.onset_eval import reference_signal

    vals = [reference_signal(x, fs, rp) for x in cal if len(x) >= 32]
    if not vals:
        return None
    v = np.concatenate(vals)
    return float(v.mean()), float(v.std())


# ------------------------------------------------------------------------------------------- real datasets

def _run_segments(opts: OnsetsOptions, layout, run: _Run) -> None:
    # imported here, not at the top: keeps start-up fast
    from tqdm import tqdm

    from edge.onset_rules import ReferenceError, fit_reference
    from sim_sources.segments import open_segments

    ds = open_segments(opts.data, layout)
    fs, raw = ds.fs, ds.kind == "raw"
    params = opts.params if raw else replace(opts.params, highpass_hz=0.0)  # an envelope has no DC to remove
    rest_label = ds.rest_class
    subjects = ds.subjects()
    if opts.subject is not None and opts.subject not in subjects:
        raise UsageError(f"--subject {opts.subject}: not in {opts.data} (subjects: {', '.join(subjects[:20])})")
    if opts.subject is not None:
        subjects = [opts.subject]
    if opts.calibrate is not None and _each_count(opts.calibrate) is not None:
        if rest_label is None:
            raise UsageError("--calibrate needs the rest class (--rest-class VALUE)")
    elif opts.calibrate is not None:
        if rest_label is None:
            raise UsageError("--calibrate needs the rest class (--rest-class VALUE)")
        sessions = ds.sessions()
        if opts.calibrate not in sessions:
            raise UsageError(f"--calibrate {opts.calibrate}: no such split/session (have: {', '.join(sessions)})")
        if not ds.select(subjects, session=opts.calibrate, label=rest_label):
            raise UsageError(f"--calibrate {opts.calibrate}: the split has no rest files (class {rest_label})")
    infos = ds.select(subjects)
    if opts.file is not None and opts.file not in {i.name for i in infos}:
        raise UsageError(f"--file {opts.file}: no such file in the dataset (e.g. {infos[0].name})")
    bar = tqdm(total=len(infos), unit="file", disable=True if opts.json else None, file=sys.stderr, desc="onsets")
    for subject in subjects:
        mine = [i for i in infos if i.subject == subject]
        refs = []
        for cal_infos, scored in _calibration_groups(mine, rest_label, opts.calibrate):
            cal = [_filtered(s.emg, fs, opts, raw) for s in ds.iter_segments(cal_infos)]
            base = _baseline(cal, fs, run.rp)
            ref = None
            if opts.calibrate is not None:
                if not cal:
                    run.reject("subject_without_calibration_rest")
                    bar.update(len(scored))
                    continue
                if params.referenced:
                    try:
                        ref = fit_reference(cal, fs, params)
                    except ReferenceError as exc:
                        run.reject("calibration_refused")
                        run.subjects[subject] = {"error": str(exc)}
                        bar.update(len(scored))
                        continue
                    refs.append(ref.to_dict())
            _score_group(ds, scored, subject, fs, raw, params, ref, base, rest_label, opts, run, bar)
        run.subjects[subject] = {**run.subjects.get(subject, {}), "rest_per_minute": run.subject_rest(subject),
                                 "rest_reference": (refs[0] if len(refs) == 1 else refs) if refs else None}
    bar.close()


def _calibration_groups(mine: list, rest_label: str | None, calibrate: str | None) -> list[tuple[list, list]]:
    """(calibration rest files, files scored with their reference) of one subject. ``--calibrate SPLIT``: one
    group, the split's rest files calibrate everything else; ``each[:N]``: one group per session, its first N
    rest repetitions (the rest recorded when the armband is put on) calibrate the session's other files;
    none: every rest file gives the transitions' baseline, nothing is left out."""
    if rest_label is None:
        return [([], mine)]
    if calibrate is None:
        return [([i for i in mine if i.label == rest_label], mine)]
    n_each = _each_count(calibrate)
    if n_each is None:
        cal = [i for i in mine if i.label == rest_label and i.session == calibrate]
        return [(cal, [i for i in mine if i.session != calibrate or i.label != rest_label])]
    # imported here, not at the top: keeps start-up fast
    from sim_sources.segments import label_sort_key

    groups = []
    for session in sorted({i.session for i in mine}, key=label_sort_key):
        here = [i for i in mine if i.session == session]
        reps = sorted({i.rep for i in here if i.label == rest_label}, key=label_sort_key)[:n_each]
        cal = [i for i in here if i.label == rest_label and i.rep in reps]
        groups.append((cal, [i for i in here if i not in cal]))
    return groups


def _each_count(calibrate: str) -> int | None:
    """N of ``each`` / ``each:N`` (None for a split name)."""
    if calibrate != "each" and not calibrate.startswith("each:"):
        return None
    n = calibrate.partition(":")[2] or "1"
    if not n.isdigit() or int(n) < 1:
        raise UsageError(f"--calibrate {calibrate}: each or each:N with N >= 1 rest repetitions")
    return int(n)


def _score_group(ds, scored, subject, fs, raw, params, ref, base, rest_label, opts, run: _Run, bar) -> None:
    """Run the detector over ``scored`` files (one reference) and tally rest, transitions and splices."""
    # imported here, not at the top: keeps start-up fast
    from edge.onset_eval import reference_onset

    rest_by_key, movements = {}, []  # filtered arrays kept for the spliced transitions (one group at a time)
    for seg in ds.iter_segments(scored):
        info = seg.info
        x = _filtered(seg.emg, fs, opts, raw)
        ends, track, on = detect(x, fs, params, ref)
        entry: dict[str, Any] = {"path": info.name, "subject": subject, "session": info.session,
                                 "class": info.label, "onsets_s": [round(float(t), 4) for t in on]}
        scored_s = _scored_s(track, params)
        if scored_s <= 0:
            run.reject("shorter_than_window_or_init")
            entry["rejected"] = "shorter than the envelope window (or the initial rest period)"
        elif rest_label is not None and info.label == rest_label:
            run.add_rest(subject, len(on), scored_s)
            entry["per_minute"] = round(len(on) / (scored_s / 60.0), 3)
            rest_by_key[(info.session, info.rep)] = x
        elif base is not None:
            if opts.splice_rest:
                movements.append((info, x))
            r0 = reference_onset(x, fs, *base, run.rp)
            if np.isfinite(r0) and r0 < run.rp.min_rest_s:  # no rest before the movement in this file
                r0 = float("nan")
            d = run.trans.add(on, r0)
            entry["reference_onset_s"] = None if not np.isfinite(r0) else round(r0, 4)
            entry["delay_ms"] = None if not np.isfinite(d) else round(d * 1e3, 1)
        if opts.file == info.name:
            run.plot_data = (info.name, ends / fs, track, on, entry.get("reference_onset_s"))
        run.files.append(entry)
        bar.update(1)
    if opts.splice_rest and base is not None:
        _score_spliced(movements, rest_by_key, fs, params, ref, base, run)


def _score_spliced(movements, rest_by_key, fs, params, ref, base, run: _Run) -> None:
    """A scored rest file (same session and rep, else same rep, else the session's first, else any) + movement
    file: one transition each."""
    # imported here, not at the top: keeps start-up fast
    from edge.onset_eval import reference_onset

    by_session: dict[str, np.ndarray] = {}
    by_rep: dict[str, np.ndarray] = {}
    for (session, rep), x in sorted(rest_by_key.items()):
        by_session.setdefault(session, x)
        by_rep.setdefault(rep, x)
    first = next(iter(by_session.values()), None)
    for info, mv in movements:
        rest = rest_by_key.get((info.session, info.rep), by_rep.get(info.rep, by_session.get(info.session, first)))
        if rest is None:
            run.reject("splice_without_rest_file")
            continue
        x = np.concatenate([rest, mv])  # each file filtered on its own
        _, _, on = detect(x, fs, params, ref)
        t0 = len(rest) / fs
        run.splice.add(on, reference_onset(x, fs, *base, run.rp, search_from_s=t0))


# ---------------------------------------------------------------------------------------------- recordings

def _run_recording(opts: OnsetsOptions, run: _Run) -> None:
    # imported here, not at the top: keeps start-up fast
    from edge.frontend import FrontEndParams, segments
    from edge.onset_eval import reference_onset
    from edge.onsets import OnsetDetector, OnsetTrack
    from sim_sources import load_recording

    if opts.calibrate is not None:
        raise UsageError("--calibrate needs a real dataset (--preset/--layout); a recording learns its rest level "
                         "from its first --init-s")
    rec = load_recording(opts.data, opts.subject)
    name = opts.data.name if opts.data.is_file() else (opts.subject or ".")
    if opts.file is not None and opts.file != name:
        raise UsageError(f"--file {opts.file}: the recording is {name!r}")
    fs, p = rec.emg_fs, opts.params
    det = OnsetDetector(fs, rec.n_channels, p)
    x_all = np.zeros(rec.emg.shape, np.float64)
    ends_all, parts = [], []
    for a, b in segments(rec.emg_t, fs, FrontEndParams()):
        det.reset()
        x = _filtered(rec.emg[a:b], fs, opts, True)
        x_all[a:b] = x
        offs, track = det.push(x)
        ends_all.append(a + offs)
        parts.append(track)
    ends = np.concatenate(ends_all) if ends_all else np.zeros(0, np.int64)
    track = OnsetTrack.concatenate(parts)
    t_tick = rec.emg_t[ends - 1] if len(ends) else np.zeros(0)
    rise = track.active & ~np.concatenate([[False], track.active[:-1]])
    on = t_tick[rise] - rec.emg_t[0]
    entry: dict[str, Any] = {"path": name, "subject": rec.subject, "onsets_s": [round(float(t), 4) for t in on]}
    if rec.labels is not None:
        rep = np.asarray(rec.labels.best_repetition) > 0
        guard = int(round(1.0 * fs))  # rest this far from any movement sample: reaction and release excluded
        moving = np.convolve(rep.astype(np.int64), np.ones(2 * guard + 1, np.int64), "same") > 0
        rest_tick = ~moving[ends - 1] & np.isfinite(track.threshold if p.referenced else track.bollinger)
        n_rest = int(np.sum(rise & rest_tick))
        run.rest.add(n_rest, float(rest_tick.sum()) * p.step_s)
        entry["rest_onsets"] = n_rest
        base = _baseline([x_all[~moving]], fs, run.rp) if (~moving).sum() > 32 else None
        starts = np.flatnonzero(rep & ~np.concatenate([[False], rep[:-1]]))
        stops = np.flatnonzero(rep & ~np.concatenate([rep[1:], [False]])) + 1
        prev_stop = 0
        for s, e in zip(starts, stops, strict=True):
            a = max(prev_stop + guard, s - 3 * guard)
            prev_stop = e
            if base is None or s - a < run.rp.min_rest_s * fs:
                run.trans.add(np.zeros(0), float("nan"))
                continue
            r0 = reference_onset(x_all[a:e], fs, *base, run.rp)
            if np.isfinite(r0) and r0 < run.rp.min_rest_s:
                r0 = float("nan")
            t_a = rec.emg_t[a] - rec.emg_t[0]
            run.trans.add(on - t_a, r0)
    if opts.file == name:
        run.plot_data = (name, t_tick - rec.emg_t[0], track, on, None)
    run.files.append(entry)


# ---------------------------------------------------------------------------------------------------- output

def _plot(path: Path, data, rule: str) -> None:
    # imported here, not at the top: keeps start-up fast
    import matplotlib

    matplotlib.use("Agg")
    # imported here, not at the top: keeps start-up fast
    import matplotlib.pyplot as plt

    name, t, track, on, ref = data
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(10, 5.5))
    env_label = "AvgRmsEmg" if rule in ("rest", "paper", "gated") else f"{rule} envelope"
    a1.plot(t, track.avg_rms, lw=1, label=env_label)
    a1.plot(t, track.threshold, lw=1, ls="--", label="threshold")
    a2.plot(t, track.bollinger, lw=1, color="C2", label="score")
    a2.fill_between(t, 0, 1, where=track.active, transform=a2.get_xaxis_transform(), color="C3", alpha=0.2,
                    step="mid", label="active")
    for ax in (a1, a2):
        for x in on:
            ax.axvline(x, color="C3", lw=0.8)
        if ref is not None:
            ax.axvline(ref, color="k", ls=":", lw=1)
        ax.legend(loc="upper left", fontsize=8)
    a1.set_ylabel("envelope")
    a2.set_ylabel("score (Bollinger b / rest SDs)")
    a2.set_xlabel("s from the file's start")
    fig.suptitle(f"{name}: rule {rule}, {len(on)} onsets (red){'; dotted: reference onset' if ref else ''}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from edge.recording import RecordingError
    from edge.ticks import SignalError
    from sim_sources.segments import layout_from_args

    layout = layout_from_args(args)
    opts = options(args)
    run = _Run(opts)
    try:
        if layout is not None:
            _run_segments(opts, layout, run)
        else:
            _run_recording(opts, run)
    except SignalError as exc:
        raise RecordingError(str(exc)) from exc
    if opts.plot is not None and run.plot_data is not None:
        _plot(opts.plot, run.plot_data, opts.rule)
    result = run.summary()
    if opts.json:
        print(json.dumps(_clean(result)))
        return 0
    r, tr = result["rest"], result["transitions"]
    print(f"rule {opts.rule}: {len(run.files)} files; rest {r['onsets']} onsets in {r['minutes']} min = "
          f"{r['per_minute']} /min; transitions {tr['detected']}/{tr['scored']} detected (rate "
          f"{tr['detection_rate']}), median delay {tr['median_delay_ms']} ms, {tr['no_reference']} without a "
          "reference onset")
    if opts.splice_rest:
        s = result["spliced_transitions"]
        print(f"spliced rest -> movement: {s['detected']}/{s['scored']} detected (rate {s['detection_rate']}), "
              f"median delay {s['median_delay_ms']} ms")
    if run.rejected:
        print("rejected: " + ", ".join(f"{k} {v}" for k, v in run.rejected.items()))
    return 0


def _clean(value):
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        return _clean(value.item())
    return value


