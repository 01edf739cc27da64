"""PNG figures of an evaluation report, mirroring the paper's figures 3-7 (matplotlib, Agg backend).

- ``accuracy.png``: per-subject accuracy of Baseline, CNN, EMG, EMG+CNN (averaged over splits);
- ``weights.png``: chosen kernel weights w_emg / w_cnn of EMG+CNN per subject (averaged over splits);
- ``normalized_error.png``: error over normalized rest [-1, 0] and grasp [0, 1] time, EMG vs EMG+CNN;
- ``confusion_difference.png``: row-normalized confusion of EMG+CNN minus EMG (mean over subjects);
- ``mer_delay.png``: MER against prediction delay for every majority-vote k, EMG and EMG+CNN, error bars one
  standard deviation over subjects x splits.
Figures whose classifiers are missing (no visual cue) are skipped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

COLORS = {"Baseline": "#999999", "CNN": "#2ca02c", "EMG": "#1f77b4", "EMG+CNN": "#d62728"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_figures(report: dict, out_dir: str | Path) -> list[Path]:
    """Write the figures of ``report`` (the report.json object) into ``out_dir``; returns the files written."""
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    subjects = report.get("subjects", {})
    names = list(subjects)
    written: list[Path] = []
    if not names:
        return written

    def save(fig, name):
        path = out_dir / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    clfs = [c for c in ("Baseline", "CNN", "EMG", "EMG+CNN") if all(c in subjects[s]["classifiers"] for s in names)]
    fig, ax = plt.subplots(figsize=(max(4, 1.4 * len(names) + 2), 3.2))
    width = 0.8 / len(clfs)
    for i, c in enumerate(clfs):
        acc = [100 * subjects[s]["classifiers"][c]["accuracy"] for s in names]
        ax.bar(np.arange(len(names)) + (i - (len(clfs) - 1) / 2) * width, acc, width, label=c, color=COLORS[c])
    ax.set_xticks(np.arange(len(names)), names)
    ax.set_ylabel("accuracy (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8, ncol=len(clfs), loc="lower center")
    ax.set_title("Per-subject accuracy (mean over splits)")
    save(fig, "accuracy.png")

    have_mc = all("EMG+CNN" in subjects[s].get("chosen", {}) for s in names)
    if have_mc:
        w_emg = np.array([subjects[s]["chosen"]["EMG+CNN"]["w_emg"] for s in names])
        fig, ax = plt.subplots(figsize=(max(3.5, 1.0 * len(names) + 2), 3.0))
        ax.bar(names, w_emg, color=COLORS["EMG"], label="w_emg")
        ax.bar(names, 1 - w_emg, bottom=w_emg, color=COLORS["CNN"], label="w_cnn")
        ax.set_ylim(0, 1)
        ax.set_ylabel("kernel weight")
        ax.legend(fontsize=8)
        ax.set_title("Chosen kernel weights (mean over splits)")
        save(fig, "weights.png")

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
    save(fig, "normalized_error.png")

    if all("confusion_difference" in subjects[s] for s in names):
        diffs = [np.array(subjects[s]["confusion_difference"]) for s in names]
        if len({d.shape for d in diffs}) == 1:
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
            save(fig, "confusion_difference.png")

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
    save(fig, "mer_delay.png")
    return written


def _val(v) -> float:
    return float("nan") if v is None else float(v)
