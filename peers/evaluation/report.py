"""Assembling ``gazegrasp evaluate``'s report from stored jobs: subjects, tables across subjects, variants.

- :func:`subject_entry`: one subject's entry (as the one-process protocol gives it: :func:`edge.evaluation.
  subject_summary` of its split jobs, plus the prepare job's counts and times);
- :func:`summarize`: means over subjects (the report's ``summary``, unchanged from version 1);
- :func:`tables`: ``per_subject`` rows (variant, subject, classifier: accuracy, MER and delay per k, weights)
  and ``pooled`` rows (variant, classifier: mean and sample std over subjects, and the accuracy pooled over all
  test samples of all subjects, from the summed confusion matrices);
- :func:`compare_variants`: per-subject paired differences (variant - reference, the first variant) of every
  classifier's accuracy and MER/delay per k, over the subjects both evaluated, with mean, std, min, max and
  the counts of subjects better / worse (higher accuracy, lower MER and delay are better).
"""

from __future__ import annotations

import numpy as np

CLASSIFIERS = ("Baseline", "CNN", "EMG", "EMG+CNN")


def subject_entry(meta: dict, splits: list[dict], params) -> dict:
    """A subject's report entry from its prepare meta and split results (any order; sorted by test repetition)."""
    # imported here, not at the top: keeps start-up fast
    from edge.evaluation import subject_summary

    splits = sorted(splits, key=lambda s: s["test_repetition"])
    entry = subject_summary(splits, np.array(meta["classes"]), params)
    entry["n_fixations"] = meta["n_fixations"]
    entry["backbone"] = meta["backbone"]
    protocol = float(sum(s["times_s"]["total"] for s in splits))
    t = meta["timing_s"]
    entry["timing_s"] = {"frontend": t["load"] + t["frontend"], "vision": t["vision"], "samples": t["samples"],
                         "protocol": protocol, "total": t["load"] + t["frontend"] + t["vision"] + t["samples"]
                         + protocol}
    entry["n_samples"] = meta["n_samples"]
    entry["has_visual_fraction"] = meta["has_visual_fraction"]
    return entry


def summarize(subjects: dict) -> dict:
    """Means over subjects of accuracy, weights, MER and delay per k."""
    out: dict = {"accuracy": {}, "mer": {}, "delay_s": {}}
    names = list(subjects)
    if not names:
        return out
    for clf in CLASSIFIERS:
        per = [subjects[s]["classifiers"][clf] for s in names if clf in subjects[s]["classifiers"]]
        if not per:
            continue
        out["accuracy"][clf] = float(np.mean([p["accuracy"] for p in per]))
        for key in ("mer", "delay_s"):
            ks = per[0][key]
            vals = {k: [p[key][k] for p in per if p[key][k] is not None] for k in ks}
            out[key][clf] = {k: (float(np.mean(v)) if v else None) for k, v in vals.items()}
    w = [subjects[s]["chosen"]["EMG+CNN"]["w_emg"] for s in names if "EMG+CNN" in subjects[s].get("chosen", {})]
    if w:
        out["w_emg"], out["w_cnn"] = float(np.mean(w)), float(1 - np.mean(w))
    out["grid_edges"] = {s: {c: v["grid_edges"] for c, v in subjects[s].get("chosen", {}).items()} for s in names}
    return out


def _stats(values: list) -> dict:
    v = np.array([np.nan if x is None else x for x in values], float)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "n": int(len(v))}


def tables(variants: dict[str, dict]) -> dict:
    """``per_subject`` and ``pooled`` rows over ``variants`` (name -> {"subjects": {id: entry}})."""
    per_subject, pooled = [], []
    for vname, v in variants.items():
        subjects = v["subjects"]
        for clf in CLASSIFIERS:
            have = [s for s in subjects if clf in subjects[s]["classifiers"]]
            if not have:
                continue
            for s in have:
                c = subjects[s]["classifiers"][clf]
                row = {"variant": vname, "subject": s, "classifier": clf, "accuracy": c["accuracy"],
                       "accuracy_per_split": c["accuracy_per_split"], "mer": c["mer"], "delay_s": c["delay_s"]}
                if clf in subjects[s].get("chosen", {}):
                    row["w_emg"] = subjects[s]["chosen"][clf]["w_emg"]
                per_subject.append(row)
            entries = [subjects[s]["classifiers"][clf] for s in have]
            conf = [np.array(e["confusion"]) for e in entries]
            ks = list(entries[0]["mer"])
            row = {"variant": vname, "classifier": clf, "n_subjects": len(have),
                   "accuracy": _stats([e["accuracy"] for e in entries]),
                   "accuracy_pooled": float(sum(np.trace(c) for c in conf) / max(sum(c.sum() for c in conf), 1)),
                   "mer": {k: _stats([e["mer"][k] for e in entries]) for k in ks},
                   "delay_s": {k: _stats([e["delay_s"][k] for e in entries]) for k in ks}}
            if all(clf in subjects[s].get("chosen", {}) for s in have):
                row["w_emg"] = _stats([subjects[s]["chosen"][clf]["w_emg"] for s in have])
            pooled.append(row)
    return {"per_subject": per_subject, "pooled": pooled}


def _paired(ref: dict, other: dict, higher_is_better: bool) -> dict:
    common = [s for s in ref if s in other and ref[s] is not None and other[s] is not None]
    diff = {s: float(other[s] - ref[s]) for s in common}
    d = np.array(list(diff.values()), float)
    out = {"per_subject": diff, **_stats(list(d))}
    out["min"] = float(d.min()) if len(d) else None
    out["max"] = float(d.max()) if len(d) else None
    better = d > 0 if higher_is_better else d < 0
    worse = d < 0 if higher_is_better else d > 0
    out["n_better"], out["n_worse"] = int(better.sum()), int(worse.sum())
    return out


def compare_variants(variants: dict[str, dict]) -> dict:
    """Paired per-subject differences of every variant against the first (module doc)."""
    names = list(variants)
    if len(names) < 2:
        return {}
    ref_name = names[0]
    ref = variants[ref_name]["subjects"]
    out: dict = {"reference": ref_name, "variants": {}}
    for name in names[1:]:
        other = variants[name]["subjects"]
        common = [s for s in ref if s in other]
        per: dict = {"subjects": common, "classifiers": {}}
        for clf in CLASSIFIERS:
            if not all(clf in ref[s]["classifiers"] and clf in other[s]["classifiers"] for s in common) or not common:
                continue
            a = {s: ref[s]["classifiers"][clf] for s in common}
            b = {s: other[s]["classifiers"][clf] for s in common}
            ks = list(a[common[0]]["mer"])
            per["classifiers"][clf] = {
                "accuracy": _paired({s: a[s]["accuracy"] for s in common}, {s: b[s]["accuracy"] for s in common},
                                    True),
                "mer": {k: _paired({s: a[s]["mer"][k] for s in common}, {s: b[s]["mer"][k] for s in common}, False)
                        for k in ks},
                "delay_s": {k: _paired({s: a[s]["delay_s"][k] for s in common},
                                       {s: b[s]["delay_s"][k] for s in common}, False) for k in ks}}
        out["variants"][name] = per
    return out
