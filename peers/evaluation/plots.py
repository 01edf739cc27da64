"""PNG figures of an evaluation report, mirroring the paper's figures 3-7 (matplotlib, Agg backend).

- ``accuracy.png``: per-subject accuracy of Baseline, CNN, EMG, EMG+CNN (averaged over splits);
- ``weights.png``: chosen kernel weights w_emg / w_cnn of EMG+CNN per subject (averaged over splits);
- ``normalized_error.png``: error over normalized rest [-1, 0] and grasp [0, 1] time, EMG vs EMG+CNN;
- ``confusion_difference.png``: row-normalized confusion of EMG+CNN minus EMG (mean over subjects);
- ``mer_delay.png``: MER against prediction delay for every majority-vote k, EMG and EMG+CNN, error bars one
  standard deviation over subjects x splits;
- ``mer_delay_k.png``: MER and delay against the vote length k (log axis), every classifier but Baseline, mean
  over subjects with error bars of one standard deviation across subjects (per-subject means over splits).
Figures whose classifiers are missing (no visual cue) are skipped.

:func:`write_variant_figures` (``gazegrasp evaluate --variant``): each variant's figures in ``variants/NAME/`` and
``variants.png``: accuracy per classifier and variant (mean over subjects, one dot per subject) and the
per-subject paired accuracy difference of each variant against the reference (first variant).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from peers.evaluation.figures import mark_synthetic, pyplot

COLORS = {"Baseline": "#999999", "CNN": "#2ca02c", "EMG": "#1f77b4", "EMG+CNN": "#d62728"}


def write_figures(report: dict, out_dir: str | Path, synthetic: bool | None = None) -> list[Path]:
    """Write the figures of ``report`` (the report.json object) into ``out_dir``; returns the files written.

    Every figure says "synthetic data" when ``synthetic`` (default: the report's ``synthetic`` flag) is true.
    """
    plt = pyplot()
    synthetic = bool(report.get("synthetic")) if synthetic is None else synthetic
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    subjects = report.get("subjects", {})
    names = list(subjects)
    written: list[Path] = []
    if not names:
        return written
    clfs = [c for c in ("Baseline", "CNN", "EMG", "EMG+CNN") if all(c in subjects[s]["classifiers"] for s in names)]
    for file_name, figure in FIGURES:
        fig = figure(plt, subjects, names, clfs)
        if fig is None:  # its classifiers or entries are missing
            continue
        path = out_dir / file_name
        fig.tight_layout()
        mark_synthetic(fig, synthetic)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def _accuracy_figure(plt, subjects: dict, names: list[str], clfs: list[str]):
    fig, ax = plt.subplots(figsize=(max(5, 1.4 * len(names) + 3), 3.2))
    width = 0.8 / len(clfs)
    for i, c in enumerate(clfs):
        acc = [100 * subjects[s]["classifiers"][c]["accuracy"] for s in names]
        ax.bar(np.arange(len(names)) + (i - (len(clfs) - 1) / 2) * width, acc, width, label=c, color=COLORS[c])
    ax.set_xticks(np.arange(len(names)), names)
    ax.set_ylabel("accuracy (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # outside: bars reach 100 %
    ax.set_title("Per-subject accuracy (mean over splits)", fontsize=10)
    return fig


def _weights_figure(plt, subjects: dict, names: list[str], clfs: list[str]):
    if not all("EMG+CNN" in subjects[s].get("chosen", {}) for s in names):
        return None
    w_emg = np.array([subjects[s]["chosen"]["EMG+CNN"]["w_emg"] for s in names])
    # wide enough for the title and the legend beside the bars even for one subject
    fig, ax = plt.subplots(figsize=(max(5, 1.0 * len(names) + 3), 3.0))
    ax.bar(names, w_emg, color=COLORS["EMG"], label="w_emg")
    ax.bar(names, 1 - w_emg, bottom=w_emg, color=COLORS["CNN"], label="w_cnn")
    ax.set_ylim(0, 1)
    ax.set_ylabel("kernel weight")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # stacked bars fill 0..1
    ax.set_title("Chosen kernel weights (mean over splits)", fontsize=10)
    return fig


def _normalized_error_figure(plt, subjects: dict, names: list[str], clfs: list[str]):
    pair = [c for c in ("EMG", "EMG+CNN") if c in clfs]
    centers = np.array(subjects[names[0]]["normalized_error_centers"])
    fig, ax = plt.subplots(figsize=(5, 3))
    for c in pair:
        err = np.array([[np.nan if v is None else v for v in subjects[s]["classifiers"][c]["normalized_error"]]
                        for s in names], float)
        with np.errstate(invalid="ignore"):
            mean = np.nanmean(err, axis=0) if np.isfinite(err).any() else err[0]
        ax.plot(centers, 100 * mean, label=c, color=COLORS[c])
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlabel("normalized time (rest [-1, 0], grasp [0, 1])")
    ax.set_ylabel("error (%)")
    ax.legend(fontsize=8)
    ax.set_title("Normalized error")
    return fig


def _confusion_difference_figure(plt, subjects: dict, names: list[str], clfs: list[str]):
    if not all("confusion_difference" in subjects[s] for s in names):
        return None
    diffs = [np.array(subjects[s]["confusion_difference"]) for s in names]
    if len({d.shape for d in diffs}) != 1:
        return None
    diff = 100 * np.mean(diffs, axis=0)
    labels = subjects[names[0]]["class_names"]
    fig, ax = plt.subplots(figsize=(6, 5))
    lim = max(float(np.abs(diff).max()), 1e-9)
    im = ax.imshow(diff, cmap="RdBu", vmin=-lim, vmax=lim)
    ax.set_xticks(range(len(labels)), labels, rotation=90, fontsize=7)
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    fig.colorbar(im, ax=ax, label="percentage points")
    ax.set_title("Confusion EMG+CNN - EMG (row-normalized)")
    return fig


def _mer_delay_figure(plt, subjects: dict, names: list[str], clfs: list[str]):
    pair = [c for c in ("EMG", "EMG+CNN") if c in clfs]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for c in pair:
        ks = list(subjects[names[0]]["classifiers"][c]["mer"])
        mer = np.array([[_val(sp["classifiers"][c]["mer"][k]) for k in ks] for s in names
                        for sp in subjects[s]["splits"]])
        delay = np.array([[_val(sp["classifiers"][c]["delay_s"][k]) for k in ks] for s in names
                          for sp in subjects[s]["splits"]])
        with np.errstate(invalid="ignore"):
            ax.errorbar(1000 * np.nanmean(delay, 0), np.nanmean(mer, 0), xerr=1000 * np.nanstd(delay, 0),
                        yerr=np.nanstd(mer, 0), marker="o", ms=3, capsize=2, label=c, color=COLORS[c])
        for k, x, y in zip(ks, 1000 * np.nanmean(delay, 0), np.nanmean(mer, 0), strict=True):
            ax.annotate(k, (x, y), fontsize=6, xytext=(2, 2), textcoords="offset points")
    ax.set_xlabel("prediction delay (ms)")
    ax.set_ylabel("movement error rate")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title("MER vs delay over majority vote k")
    return fig


def _mer_delay_k_figure(plt, subjects: dict, names: list[str], clfs: list[str]):
    voted = [c for c in clfs if c != "Baseline"]
    if not voted:
        return None
    ks = list(subjects[names[0]]["classifiers"][voted[0]]["mer"])
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    for c in voted:
        for ax, key, scale in ((axes[0], "mer", 1.0), (axes[1], "delay_s", 1000.0)):
            v = scale * np.array([[_val(subjects[s]["classifiers"][c][key][k]) for k in ks] for s in names])
            with np.errstate(invalid="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN k (no delay measured)
                mean = np.nanmean(v, 0)
                sd = np.nanstd(v, 0, ddof=1) if len(names) > 1 else np.zeros(len(ks))
            ax.errorbar([int(k) for k in ks], mean, yerr=sd, marker="o", ms=3, capsize=2, label=c,
                        color=COLORS[c])
    for ax, label in ((axes[0], "movement error rate"), (axes[1], "prediction delay (ms)")):
        ax.set_xscale("log")
        ax.set_xlabel("majority vote length k")
        ax.set_ylabel(label)
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"MER and delay vs k (mean, sd across {len(names)} subjects)", fontsize=10)
    return fig


#: (file name, figure function) of :func:`write_figures`, in the order they are written
FIGURES = (("accuracy.png", _accuracy_figure), ("weights.png", _weights_figure),
           ("normalized_error.png", _normalized_error_figure),
           ("confusion_difference.png", _confusion_difference_figure), ("mer_delay.png", _mer_delay_figure),
           ("mer_delay_k.png", _mer_delay_k_figure))


def write_variant_figures(report: dict, out_dir: str | Path) -> list[Path]:
    """Each variant's figures in ``variants/NAME/`` and the side-by-side ``variants.png`` (module doc)."""
    out_dir = Path(out_dir)
    variants = report.get("variants", {})
    written: list[Path] = []
    for name, v in variants.items():
        written += write_figures(v, out_dir / "variants" / name, synthetic=bool(report.get("synthetic")))
    names = list(variants)
    cmp = report.get("comparison", {})
    if len(names) < 2 or not cmp:
        return written
    plt = pyplot()
    clfs = [c for c in ("Baseline", "CNN", "EMG", "EMG+CNN")
            if any(c in s["classifiers"] for v in variants.values() for s in v["subjects"].values())]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    width = 0.8 / len(names)
    for i, vname in enumerate(names):
        subj = variants[vname]["subjects"]
        for j, c in enumerate(clfs):
            acc = [100 * s["classifiers"][c]["accuracy"] for s in subj.values() if c in s["classifiers"]]
            if not acc:
                continue
            x = j + (i - (len(names) - 1) / 2) * width
            axes[0].bar(x, np.mean(acc), width, color=f"C{i}", alpha=0.6, label=vname if j == 0 else None)
            axes[0].plot([x] * len(acc), acc, "k.", ms=3)
    axes[0].set_xticks(range(len(clfs)), clfs)
    axes[0].set_ylabel("accuracy (%)")
    axes[0].set_ylim(0, 100)
    axes[0].legend(fontsize=8)
    axes[0].set_title("Accuracy per variant (bars: mean, dots: subjects)", fontsize=9)
    ref = cmp["reference"]
    pair = [c for c in ("EMG", "EMG+CNN") if c in clfs]
    for i, vname in enumerate(names[1:]):
        per = cmp["variants"][vname]
        subjects = per["subjects"]
        for j, c in enumerate(pair):
            if c not in per["classifiers"]:
                continue
            d = per["classifiers"][c]["accuracy"]["per_subject"]
            x = np.arange(len(subjects)) + (i * len(pair) + j - (len(pair) * (len(names) - 1) - 1) / 2) * 0.8 / (
                len(pair) * (len(names) - 1))
            axes[1].bar(x, [100 * d.get(s, np.nan) for s in subjects], 0.8 / (len(pair) * (len(names) - 1)),
                        color=COLORS[c], alpha=1.0 if i == 0 else 0.5, label=f"{vname}: {c}")
        axes[1].set_xticks(range(len(subjects)), subjects, fontsize=7)
    axes[1].axhline(0, color="k", lw=0.5)
    axes[1].set_ylabel(f"accuracy - {ref} (points)")
    axes[1].legend(fontsize=7)
    axes[1].set_title(f"Per-subject paired difference vs {ref}", fontsize=9)
    fig.tight_layout()
    mark_synthetic(fig, bool(report.get("synthetic")))
    path = out_dir / "variants.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    return written


def _val(v) -> float:
    return float("nan") if v is None else float(v)
