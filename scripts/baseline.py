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

With `--prefix` it learns on prefixes instead (issue 16): for every k, a logistic regression on
twelve summaries of the first k frames (`PREFIX_FEATURE_NAMES`: elapsed time, mean, peak and current
speed, the speed's last change, where the peak was, path length, mean and current log curvature,
mean and peak log angular velocity, current over peak speed), fitted on the training transports
that last at least k frames (those that still give an answer after k frames), LOSO. It prints the
accuracy after 10 … 100 % of each transport and after 100 ms, 200 ms, … from its start (a transport
that has ended by then answers with the nine-number model above, as the service's final answer
would). `scripts/train.py` draws the networks' curves against these.

It needs only NumPy (present in both the service's and the training venv):

    python scripts/baseline.py DATASET_DIR [--source mocap|flow] [--prefix] [--json OUT.json] [--l2 1.0]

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

PREFIX_FEATURE_NAMES = [
    "elapsed_s",
    "mean_speed",
    "peak_speed",
    "current_speed",
    "speed_change",
    "peak_fraction",
    "path_length",
    "mean_log_curvature",
    "current_log_curvature",
    "mean_log_angular_velocity",
    "peak_log_angular_velocity",
    "current_over_peak",
]
MIN_PREFIX_ROWS = 20  # fewer training transports of a k than this: the previous k's model answers


def prefix_features(padded: np.ndarray, n: np.ndarray, k: int) -> np.ndarray:
    """The twelve summaries of the first min(k, n) frames of each row (`padded` N × T × 4, `n` the
    rows' frames): N × 12, in `PREFIX_FEATURE_NAMES` order."""
    padded = np.asarray(padded, np.float64)
    n = np.asarray(n, np.int64)
    kk = np.minimum(k, n)
    if np.any(kk < 1):
        bad = int(np.flatnonzero(kk < 1)[0])
        raise ValueError(f"row {bad}: no frame to summarise")
    seen = np.arange(padded.shape[1])[None, :] < kk[:, None]
    speed = np.where(seen, padded[:, :, 0], 0.0)
    log_curv = np.where(seen, np.log1p(np.maximum(padded[:, :, 1], 0.0)), 0.0)
    log_omega = np.where(seen, np.log1p(np.maximum(padded[:, :, 3], 0.0)), 0.0)
    r = np.arange(len(n))
    last = kk - 1
    current = speed[r, last]
    peak = speed.max(axis=1)
    return np.column_stack(
        [
            kk / RATE_HZ,
            speed.sum(axis=1) / kk,
            peak,
            current,
            current - speed[r, np.maximum(last - 1, 0)],
            speed.argmax(axis=1) / np.maximum(kk - 1, 1),
            speed.sum(axis=1) / RATE_HZ,
            log_curv.sum(axis=1) / kk,
            log_curv[r, last],
            log_omega.sum(axis=1) / kk,
            log_omega.max(axis=1),
            current / np.maximum(peak, 1e-9),
        ]
    )


def _fit_standardised(x: np.ndarray, y: np.ndarray, l2: float):
    mean = x.mean(axis=0)
    std = x.std(axis=0)
    std[std == 0] = 1.0
    return mean, std, fit_logistic((x - mean) / std, y, l2)


def _probability(model, x: np.ndarray) -> np.ndarray:
    mean, std, w = model
    z = ((x - mean) / std) @ w[:-1] + w[-1]
    return 1.0 / (1.0 + np.exp(-np.clip(z, -30, 30)))


def prefix_loso(padded: np.ndarray, n: np.ndarray, y: np.ndarray, subject: np.ndarray, l2: float = 1.0,
                subjects=None) -> tuple:
    """Leave-one-subject-out prefix baseline. Returns (P after k frames, N × T with NaN past each row's
    length; P of the whole transport from the nine summary numbers, N) for the rows of the held-out
    `subjects` (default all); other rows stay NaN."""
    padded = np.asarray(padded, np.float64)
    n = np.asarray(n, np.int64)
    y = np.asarray(y, int)
    t = padded.shape[1]
    prefix = np.full((len(n), t), np.nan)
    final = np.full(len(n), np.nan)
    feats = {k: prefix_features(padded, n, k) for k in range(1, int(n.max()) + 1)}
    whole = summary_features(padded, np.arange(t)[None, :] < n[:, None])
    for s in (np.unique(subject) if subjects is None else subjects):
        test = subject == s
        train = ~test
        if not test.any() or len(np.unique(y[train])) < 2:
            continue
        model = None
        for k in range(1, int(n[test].max()) + 1):
            fit = train & (n >= k)
            if fit.sum() >= MIN_PREFIX_ROWS and len(np.unique(y[fit])) == 2:
                model = _fit_standardised(feats[k][fit], y[fit], l2)
            ask = test & (n >= k)
            if model is not None and ask.any():
                prefix[ask, k - 1] = _probability(model, feats[k][ask])
        final[test] = _probability(_fit_standardised(whole[train], y[train], l2), whole[test])
    return prefix, final


def prefix_curves(prefix: np.ndarray, final: np.ndarray, n: np.ndarray, y: np.ndarray, subject: np.ndarray,
                  fractions=None, ms=None) -> dict:
    """Accuracy (mean over held-out subjects) after each fraction of the transports (ceil(f · n) frames)
    and after each time from their start (floor(ms · 22 / 1000) frames; an ended transport answers
    with `final`)."""
    fractions = [round(0.1 * i, 1) for i in range(1, 11)] if fractions is None else fractions
    ms = list(range(100, int(np.ceil(n.max() / RATE_HZ * 10)) * 100 + 1, 100)) if ms is None else ms
    held = [s for s in np.unique(subject) if not np.all(np.isnan(final[subject == s]))]
    r = np.arange(len(n))
    by_fraction, by_ms = [], []
    for f in fractions:
        k = np.maximum(1, np.ceil(f * n - 1e-9).astype(np.int64))
        right = (prefix[r, np.minimum(k, n) - 1] >= 0.5).astype(int) == y
        by_fraction.append([f, float(np.mean([right[subject == s].mean() for s in held]))])
    for m in ms:
        k = max(1, int(np.floor(m * RATE_HZ / 1000.0 + 1e-9)))
        p = np.where(n >= k, prefix[r, np.minimum(k, n) - 1], final)
        right = (p >= 0.5).astype(int) == y
        by_ms.append([m, float(np.mean([right[subject == s].mean() for s in held]))])
    return {"accuracy_by_fraction": by_fraction, "accuracy_by_ms": by_ms}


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
            "frames": z[f"{source}_mask"][ok].sum(axis=1).astype(np.int64),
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


def evaluate_prefix(data: dict, l2: float = 1.0) -> dict:
    """The prefix baseline's curves for both tasks."""
    out = {"rows": int(len(data["frames"])), "subjects": int(len(np.unique(data["subject"]))),
           "features": PREFIX_FEATURE_NAMES, "l2": l2}
    if np.any(data["frames"] < 2):
        bad = int(np.flatnonzero(data["frames"] < 2)[0])
        raise ValueError(f"row {bad}: {int(data['frames'][bad])} real frame(s), a transport needs at least 2")
    for task in TASKS:
        prefix, final = prefix_loso(data["padded"], data["frames"], data[task], data["subject"], l2)
        out[task] = prefix_curves(prefix, final, data["frames"], data[task], data["subject"])
    return out


def print_prefix(result: dict) -> None:
    """The prefix curves as two lines per task."""
    print(f"{result['rows']} {result['source']} transports, {result['subjects']} subjects; logistic regression "
          f"(L2 {result['l2']}) per k on {len(PREFIX_FEATURE_NAMES)} summaries of the first k frames, "
          "leave-one-subject-out, test accuracy (mean over folds)")
    for task, label in (("careful", "carefulness"), ("heavy", "weight")):
        r = result[task]
        print(f"  {label} by fraction: " + ", ".join(f"{int(100 * f)} % {100 * a:.1f}" for f, a in r["accuracy_by_fraction"]))
        print(f"  {label} by time:     " + ", ".join(f"{m} ms {100 * a:.1f}" for m, a in r["accuracy_by_ms"][:25]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", type=Path, metavar="DATASET_DIR", help="folder with dataset.npz")
    ap.add_argument("--json", type=Path, metavar="OUT", help="also write the results as JSON")
    ap.add_argument("--l2", type=float, default=1.0, help="L2 penalty on the standardised weights (default 1)")
    ap.add_argument("--source", choices=SOURCES, default="mocap",
                    help="the features of which source (default mocap; flow: the camera's optical flow)")
    ap.add_argument("--prefix", action="store_true",
                    help="learn on prefixes: the accuracy after each part of the transports (see above)")
    args = ap.parse_args(argv)
    if not args.l2 >= 0:
        ap.error("--l2 must be ≥ 0")
    try:
        data = load(args.dataset, args.source)
        result = evaluate_prefix(data, args.l2) if args.prefix else evaluate(data, args.l2)
        result["source"] = args.source
    except (OSError, KeyError, ValueError) as e:
        print(f"baseline: {e}", file=sys.stderr)
        return 1
    if args.prefix:
        print_prefix(result)
        if args.json:
            args.json.write_text(json.dumps(result, indent=1) + "\n")
        return 0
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
