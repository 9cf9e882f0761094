#!/usr/bin/env python3
"""A plain baseline for a `careful dataset` folder: how hard is each task without deep learning?

Per MoCap transport (or per flow transport with `--source flow`), nine summary numbers are computed
from the 132-frame masked form (`mocap_padded`, `mocap_mask`, or the `flow_` arrays; per-frame
speed, curvature, radius, angular velocity at 22 Hz, see docs/models.md), standardised on the training fold, and an L2-regularised logistic regression is
fitted leave-one-subject-out (LOSO). It prints mean ± std of the test accuracy over folds for
carefulness and weight, and writes them as JSON with `--json`.

The nine numbers follow issue 8: duration, peak speed, mean speed, time of the speed peak, path
length, and instead of the peak velocity per axis (dataset.npz has no per-axis velocity: the
models see only the four features) four numbers of the features the models do see: the time of
the peak as a fraction of the duration, the mean speed over the first fifth of the transport (the
lift-off, where the synthetic weight effect lives), the mean log curvature and the peak angular
velocity.

It needs only NumPy (present in both the service's and the training venv):

    python scripts/baseline.py DATASET_DIR [--source mocap|flow] [--json OUT.json] [--l2 1.0]

Why it exists: a synthetic experiment on which this baseline beats the paper's deep models by far
(weight 54-62 %, carefulness 88-95 % on the real data) is easier than the real one; the synthetic
defaults (src/synth/params.rs) are calibrated against it (reports/calibration.md).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

RATE_HZ = 22.0
FEATURE_NAMES = [
    "duration_s",
    "peak_speed",
    "mean_speed",
    "peak_time_s",
    "path_length",
    "peak_fraction",
    "onset_speed",
    "mean_log_curvature",
    "peak_angular_velocity",
]
TASKS = ("careful", "heavy")


def summary_features(padded: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The summary numbers of each transport: `padded` N × T × 4 (speed, curvature, radius,
    angular velocity), `mask` N × T (true on real frames, at the start). Returns N × 9."""
    padded = np.asarray(padded, np.float64)
    mask = np.asarray(mask, bool)
    n = mask.sum(axis=1)
    if np.any(n < 2):
        bad = int(np.flatnonzero(n < 2)[0])
        raise ValueError(f"row {bad}: {int(n[bad])} real frame(s), a transport needs at least 2")
    speed = np.where(mask, padded[:, :, 0], 0.0)
    curvature = padded[:, :, 1]
    omega = np.where(mask, padded[:, :, 3], 0.0)
    duration = n / RATE_HZ
    peak_index = speed.argmax(axis=1)
    onset_frames = np.maximum(1, np.ceil(n / 5.0)).astype(int)
    frame = np.arange(mask.shape[1])[None, :]
    onset = frame < onset_frames[:, None]
    log_curv = np.where(mask, np.log1p(np.maximum(curvature, 0.0)), 0.0)
    return np.column_stack(
        [
            duration,
            speed.max(axis=1),
            speed.sum(axis=1) / n,
            peak_index / RATE_HZ,
            speed.sum(axis=1) / RATE_HZ,
            peak_index / np.maximum(n - 1, 1),
            (speed * onset).sum(axis=1) / onset_frames,
            log_curv.sum(axis=1) / n,
            omega.max(axis=1),
        ]
    )


def fit_logistic(x: np.ndarray, y: np.ndarray, l2: float, iterations: int = 50) -> np.ndarray:
    """L2-regularised logistic regression by Newton's method; `x` N × F (already standardised),
    `y` in {0, 1}. Returns F + 1 weights, the intercept last (not penalised)."""
    xa = np.column_stack([x, np.ones(len(x))])
    w = np.zeros(xa.shape[1])
    penalty = np.full(xa.shape[1], l2)
    penalty[-1] = 0.0
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-np.clip(xa @ w, -30, 30)))
        grad = xa.T @ (p - y) + penalty * w
        hess = (xa * (p * (1 - p))[:, None]).T @ xa + np.diag(penalty) + 1e-9 * np.eye(len(w))
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.max(np.abs(step)) < 1e-10:
            break
    return w


def predict(w: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Class (0/1) of each row of `x` under weights `w` from `fit_logistic`."""
    return (x @ w[:-1] + w[-1] > 0).astype(int)


def loso(x: np.ndarray, y: np.ndarray, subject: np.ndarray, l2: float) -> dict:
    """Leave-one-subject-out: per held-out subject, standardise on the others, fit, test."""
    folds = []
    for s in np.unique(subject):
        test = subject == s
        train = ~test
        if len(np.unique(y[train])) < 2 or not test.any():
            continue
        mean = x[train].mean(axis=0)
        std = x[train].std(axis=0)
        std[std == 0] = 1.0
        w = fit_logistic((x[train] - mean) / std, y[train], l2)
        acc_test = float((predict(w, (x[test] - mean) / std) == y[test]).mean())
        acc_train = float((predict(w, (x[train] - mean) / std) == y[train]).mean())
        folds.append({"subject": int(s), "test": acc_test, "train": acc_train, "weights": w[:-1].tolist()})
    tests = np.array([f["test"] for f in folds])
    trains = np.array([f["train"] for f in folds])
    return {
        "folds": len(folds),
        "test_mean": float(tests.mean() * 100),
        "test_std": float(tests.std() * 100),
        "train_mean": float(trains.mean() * 100),
        "train_std": float(trains.std() * 100),
        "per_subject": {f["subject"]: round(f["test"] * 100, 2) for f in folds},
        "mean_weights": dict(zip(FEATURE_NAMES, np.mean([f["weights"] for f in folds], axis=0).round(3).tolist())),
    }


SOURCES = ("mocap", "flow")


def load(dataset_dir: Path, source: str = "mocap") -> dict:
    """The arrays of `dataset.npz` that the baseline uses (rows with a transport of `source` only)."""
    if source not in SOURCES:
        raise ValueError(f"source {source!r}: use one of {', '.join(SOURCES)}")
    path = dataset_dir / "dataset.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no dataset.npz (write one with `careful dataset`)")
    with np.load(path) as z:
        for name in (f"{source}_padded", f"{source}_mask", f"{source}_ok", "careful", "heavy", "subject",
                     "direction"):
            if name not in z:
                hint = " (the sessions had no camera?)" if source == "flow" else ""
                raise KeyError(f"{path}: array `{name}` missing{hint}")
        ok = z[f"{source}_ok"].astype(bool)
        return {
            "padded": z[f"{source}_padded"][ok],
            "mask": z[f"{source}_mask"][ok],
            "careful": z["careful"][ok].astype(int),
            "heavy": z["heavy"][ok].astype(int),
            "subject": z["subject"][ok].astype(int),
            "direction": z["direction"][ok].astype(int),
        }


def evaluate(data: dict, l2: float = 1.0) -> dict:
    """LOSO baseline for both tasks, plus weight on scale → shelf transports only (direction 0)."""
    x = summary_features(data["padded"], data["mask"])
    out = {"rows": int(len(x)), "subjects": int(len(np.unique(data["subject"]))), "features": FEATURE_NAMES, "l2": l2}
    for task in TASKS:
        out[task] = loso(x, data[task], data["subject"], l2)
    d0 = data["direction"] == 0
    if d0.any():
        out["heavy_scale_to_shelf"] = loso(x[d0], data["heavy"][d0], data["subject"][d0], l2)
    durations = x[:, 0]
    nc = data["careful"] == 0
    out["median_duration_s"] = {
        "not_careful": float(np.median(durations[nc])) if nc.any() else None,
        "careful": float(np.median(durations[~nc])) if (~nc).any() else None,
    }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", type=Path, metavar="DATASET_DIR", help="folder with dataset.npz")
    ap.add_argument("--json", type=Path, metavar="OUT", help="also write the results as JSON")
    ap.add_argument("--l2", type=float, default=1.0, help="L2 penalty on the standardised weights (default 1)")
    ap.add_argument("--source", choices=SOURCES, default="mocap",
                    help="the features of which source (default mocap; flow: the camera's optical flow)")
    args = ap.parse_args(argv)
    if not args.l2 >= 0:
        ap.error("--l2 must be ≥ 0")
    try:
        data = load(args.dataset, args.source)
        result = evaluate(data, args.l2)
        result["source"] = args.source
    except (OSError, KeyError, ValueError) as e:
        print(f"baseline: {e}", file=sys.stderr)
        return 1
    print(f"{result['rows']} {args.source} transports, {result['subjects']} subjects; logistic regression (L2 {args.l2}) on "
          f"{len(FEATURE_NAMES)} summary numbers, leave-one-subject-out, test accuracy mean ± std over folds")
    for key, label in (("careful", "carefulness"), ("heavy", "weight"), ("heavy_scale_to_shelf", "weight, scale→shelf")):
        if key in result:
            r = result[key]
            print(f"  {label:22s} {r['test_mean']:6.2f} ± {r['test_std']:5.2f} %  ({r['folds']} folds; "
                  f"train {r['train_mean']:.2f} ± {r['train_std']:.2f})")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
