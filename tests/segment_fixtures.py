"""Tiny datasets written in the exact layouts of the public real sEMG sets (file names, delimiters, header or not,
value types, .mat variables, metadata files), for the tests of sim_sources.segments and its users. Each builder
writes into ``root`` and returns {relative path: the array a reader must return (before the layout's scale)}.

- ContractionIntensity: ``S{s}/S{s}_{split}_C{c}_R{r}.csv``, comma, no header, float volts (``%.5g``), 8 ch, 1 kHz,
  plus ``S{s}_MVC_C{c}_R{1,2}.csv`` and ``Info.txt``;
- CIILData: ``ElectrodeShift/subject{s}/{training|trial_N}/R_{r}_C_{c}.csv`` and
  ``MinimalTrainingData/subject{s}/{train | test/trial_N}/R_{r}_C_{c}.csv``, comma, no header, integer Myo counts
  (int8 range), 8 ch, 200 Hz; ``metadata.json`` (LibEMG's: entries with class_idx / class_name; none in ``train``);
- OneSubjectMyoDataset: ``trial_{n}/R_{r}_C_{c}.csv`` + ``metadata.json`` + ``stream/raw_emg.csv``;
- Long-term 30-day: ``data/sub{s}/day{d}/D{d}M{m}T{t}.csv``, comma, no header, floats, 8 ch, 300 rows;
- UniBo-INAIL: ``data/user_{u}_day_{d}_posture_{p}.mat`` with ``emg`` (T, 4) float32 (a non-negative envelope),
  ``label``/``relabel``/``gestureCounter`` (T, 1) float32.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

CIIL_NAMES = ["Hand_Close", "Hand_Open", "No_Motion", "Wrist_Extension", "Wrist_Flexion"]


def _rng(*seed: int) -> np.random.Generator:
    return np.random.default_rng(list(seed))


def write_csv(path: Path, data: np.ndarray, fmt: str = "%.5g", delimiter: str = ",", header: str | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, data, fmt=fmt, delimiter=delimiter, header=header or "", comments="")


def contraction_intensity(root: Path, subjects=(1, 2), splits=("Ramp", "20P"), classes=7, reps=2,
                          n: int = 40) -> dict[str, np.ndarray]:
    out = {}
    for s in subjects:
        for split in (*splits, "MVC"):
            for c in range(1, classes + 1):
                for r in range(1, (2 if split == "MVC" else reps) + 1):
                    x = _rng(s, c, r, len(split)).normal(0, 0.05 * (1 + (c > 1)), (n + r, 8))
                    rel = f"S{s}/S{s}_{split}_C{c}_R{r}.csv"
                    write_csv(root / rel, x)
                    out[rel] = np.loadtxt(root / rel, delimiter=",", ndmin=2)
    (root / "Info.txt").write_text("Channels: 8\nSampling Rate: 1Khz, 16-bit\n")
    return out


def _ciil_metadata(folder: Path, files: list[str]) -> None:
    meta: dict = {"continuous": False, "randomize": False, "gifs": False}
    for rel in files:
        r, c = (int(v) for v in Path(rel).stem.split("_")[1::2])
        meta[f"data/subjectX/sgt/{folder.name}/{Path(rel).name}"] = {"rep_idx": r, "class_idx": c,
                                                                      "class_name": CIIL_NAMES[c], "file_type": "png"}
    (folder / "metadata.json").write_text(json.dumps(meta))


def _ciil_folder(root: Path, folder: str, reps: int, seed: int, metadata: bool = True) -> dict[str, np.ndarray]:
    out, names = {}, []
    for r in range(reps):
        for c in range(5):
            x = _rng(seed, r, c).integers(-128, 128, (30 + c, 8))
            rel = f"{folder}/R_{r}_C_{c}.csv"
            write_csv(root / rel, x, fmt="%d")
            out[rel] = x.astype(np.float64)
            names.append(rel)
    if metadata:
        _ciil_metadata(root / folder, names)
    return out


def ciil(root: Path, subjects=(0, 1)) -> dict[str, np.ndarray]:
    out = {}
    for s in subjects:
        out |= _ciil_folder(root, f"ElectrodeShift/subject{s}/training", 3, s)
        for t in (1, 2):
            out |= _ciil_folder(root, f"ElectrodeShift/subject{s}/trial_{t}", 2, 10 * s + t)
        out |= _ciil_folder(root, f"MinimalTrainingData/subject{s}/train", 1, 100 + s, metadata=False)
        for t in (0, 1):
            out |= _ciil_folder(root, f"MinimalTrainingData/subject{s}/test/trial_{t}", 2, 200 + 10 * s + t)
    return out


def one_subject_myo(root: Path, trials=(1, 2)) -> dict[str, np.ndarray]:
    out = {}
    for t in trials:
        out |= _ciil_folder(root, f"trial_{t}", 2, t)
    write_csv(root / "stream/raw_emg.csv", _rng(9).integers(-128, 128, (50, 8)), fmt="%d")
    (root / "README.md").write_text("# OneSubjectMyoDataset")
    return out


def long_term(root: Path, subjects=(1, 2), days=(1, 2), motions=3, trials=2) -> dict[str, np.ndarray]:
    out = {}
    for s in subjects:
        for d in days:
            for m in range(1, motions + 1):
                for t in range(1, trials + 1):
                    rel = f"data/sub{s}/day{d}/D{d}M{m}T{t}.csv"
                    write_csv(root / rel, _rng(s, d, m, t).normal(0, 0.1, (300, 8)))
                    out[rel] = np.loadtxt(root / rel, delimiter=",", ndmin=2)
    (root / "code").mkdir(parents=True, exist_ok=True)
    (root / "code/set_config.m").write_text("struct.fs = 200;\n")
    return out


def unibo_labels(reps: int = 2, gestures=(6, 5), rest: int = 1, seed: int = 0) -> np.ndarray:
    """rest, then per gesture ``reps`` x (gesture run, rest run), runs of 20-40 samples."""
    rng = _rng(seed)
    runs = [(rest, 50)]
    for g in gestures:
        for _ in range(reps):
            runs += [(g, int(rng.integers(20, 40))), (rest, int(rng.integers(20, 40)))]
    return np.concatenate([np.full(n, v, np.float32) for v, n in runs])


def unibo(root: Path, users=(1, 2), days=(1,), postures=(1, 2)) -> dict[str, np.ndarray]:
    import scipy.io

    out = {}
    (root / "data").mkdir(parents=True, exist_ok=True)
    for u in users:
        for d in days:
            for p in postures:
                lab = unibo_labels(seed=100 * u + 10 * d + p)
                emg = np.abs(_rng(u, d, p).normal(0, 500, (len(lab), 4))).astype(np.float32)
                rel = f"data/user_{u}_day_{d}_posture_{p}.mat"
                scipy.io.savemat(root / rel, {"emg": emg, "label": lab[:, None], "relabel": lab[:, None],
                                              "gestureCounter": np.zeros((len(lab), 1), np.float32)})
                out[rel] = emg.astype(np.float64)
    return out
