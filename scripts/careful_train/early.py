"""Answers before the end (docs/models.md, "Early answers"): the accuracy curves after a fraction of a
transport or a time from its start, and the early rule, a threshold per bucket of k on the calibrated
confidence max(p', 1 - p') chosen on validation answers. NumPy only.

A partial answer after k frames exists for k = 1 … n (n the transport's frames); `prefix_p[i, k - 1]`
is row i's P(positive) after k frames (NaN where there is none).
"""
from __future__ import annotations

import math

import numpy as np

from .calibration import FRAME_BUCKETS, bucket_of
from .common import EARLY_FRACTIONS, EARLY_TARGET, RATE_HZ

THRESHOLD_GRID = [round(0.5 + 0.01 * i, 2) for i in range(50)] + [0.995, 0.999]


def ms_grid(max_frames: int) -> list:
    """100 ms steps up to the longest transport (at most 132 frames = 6 s)."""
    last = int(math.ceil(max_frames / RATE_HZ * 10)) * 100
    return list(range(100, max(last, 100) + 1, 100))


def frames_after_ms(ms: int) -> int:
    """How many whole 22 Hz frames fit in the first `ms` milliseconds (at least 1)."""
    return max(1, int(math.floor(ms * RATE_HZ / 1000.0 + 1e-9)))


def frames_after_fraction(fraction: float, n: np.ndarray) -> np.ndarray:
    """The first ceil(fraction · n) frames (at least 1)."""
    return np.maximum(1, np.ceil(fraction * n - 1e-9).astype(np.int64))


def prefix_answers(prefix_p: np.ndarray, n: np.ndarray, k: np.ndarray) -> np.ndarray:
    """P(positive) after min(k, n) frames per row."""
    kk = np.minimum(k, n)
    return prefix_p[np.arange(len(n)), kk - 1]


def thresholds_by_k(thresholds: list, frames: int, buckets=FRAME_BUCKETS) -> np.ndarray:
    """The threshold in force after k = 1 … frames frames (inf where its bucket has none)."""
    t = np.array([math.inf if v is None else v for v in thresholds], np.float64)
    return t[bucket_of(np.arange(1, frames + 1), buckets)]


def first_crossing(prefix_p: np.ndarray, n: np.ndarray, threshold) -> tuple:
    """Per row: the first k <= n whose confidence max(p, 1-p) reaches the threshold in force after k
    frames (`threshold`: one number, or one per k as `thresholds_by_k` gives), 0 if none, and P there.
    Rows without an answer after k (NaN) are passed over."""
    conf = np.maximum(prefix_p, 1 - prefix_p)
    t = np.broadcast_to(np.asarray(threshold, np.float64), (prefix_p.shape[1],))[None, :]
    valid = np.arange(prefix_p.shape[1])[None, :] < n[:, None]
    with np.errstate(invalid="ignore"):
        hit = (conf >= t) & valid & ~np.isnan(prefix_p)
    any_hit = hit.any(axis=1)
    k = np.where(any_hit, hit.argmax(axis=1) + 1, 0)
    p = np.where(any_hit, prefix_p[np.arange(len(n)), np.maximum(k - 1, 0)], np.nan)
    return k, p


def early_stats(k: np.ndarray, p: np.ndarray, n: np.ndarray, y: np.ndarray) -> dict:
    """The early answers' precision, the share of transports answered, and how early: mean fraction
    k / n, mean seconds after the start (k / 22) and before the end ((n - k) / 22)."""
    reached = k > 0
    out = {"precision": None, "answered": float(reached.mean()) if len(n) else 0.0, "mean_fraction": None,
           "mean_s_after_start": None, "mean_s_before_end": None, "transports": int(len(n)),
           "answers": int(reached.sum())}
    if reached.any():
        out.update(precision=float(((p[reached] >= 0.5).astype(int) == y[reached]).mean()),
                   mean_fraction=float(np.mean(k[reached] / n[reached])),
                   mean_s_after_start=float(np.mean(k[reached] / RATE_HZ)),
                   mean_s_before_end=float(np.mean((n[reached] - k[reached]) / RATE_HZ)))
    return out


# The precision a threshold is credited with is the lower end of the Wilson interval at z = 1 (a
# one-sided 84 % bound) of the answers' share right, not the share itself: the lowest threshold that
# just reaches the target on validation is chosen because it did, and a bucket's few answers can
# reach it by luck (a weight rule of 32 answers, 90.6 % right on validation, was 75 % right on test).
PRECISION_Z = 1.0


def precision_bound(right: int, answers: int, z: float = PRECISION_Z) -> float | None:
    """The lower end of the Wilson score interval of right / answers (None without answers)."""
    if answers == 0:
        return None
    p = right / answers
    centre = p + z * z / (2 * answers)
    half = z * math.sqrt(p * (1 - p) / answers + z * z / (4 * answers * answers))
    return (centre - half) / (1 + z * z / answers)


def min_support(transports: int) -> int:
    """The fewest answers a threshold must be measured on before its precision counts."""
    return max(10, int(math.ceil(0.01 * transports)))


def choose_thresholds(prefix_p: np.ndarray, n: np.ndarray, y: np.ndarray, target: float = EARLY_TARGET,
                      buckets=FRAME_BUCKETS, grid=THRESHOLD_GRID) -> list:
    """A threshold (or None) per bucket of k, bucket by bucket from the first: among the transports
    not answered in an earlier bucket, the lowest grid confidence such that the first answers within
    the bucket reaching it, and those reaching every higher grid point measured on enough answers,
    were right at least `target` of the time (by `precision_bound`: the share right, less its
    uncertainty). None where no grid point qualifies."""
    support = min_support(len(n))
    conf = np.maximum(prefix_p, 1 - prefix_p)
    conf = np.where(np.arange(prefix_p.shape[1])[None, :] < n[:, None], np.nan_to_num(conf, nan=-1.0), -1.0)
    open_rows = np.ones(len(n), bool)
    edges = [0] + [b if b is not None else prefix_p.shape[1] for b in buckets]
    chosen = []
    for bi in range(len(buckets)):
        lo, hi = edges[bi], min(edges[bi + 1], prefix_p.shape[1])
        rows = np.flatnonzero(open_rows)
        c = conf[rows, lo:hi]
        if c.size == 0:
            chosen.append(None)
            continue
        pw = prefix_p[rows, lo:hi]
        right_w = (pw >= 0.5).astype(int) == y[rows][:, None]
        stats = []
        for t in grid:
            hit = c >= t
            any_hit = hit.any(axis=1)
            first = hit.argmax(axis=1)
            right = right_w[np.arange(len(rows)), first][any_hit]
            stats.append((t, int(any_hit.sum()), precision_bound(int(right.sum()), int(any_hit.sum()))))
        pick = None
        for t, count, precision in reversed(stats):
            if count < support:
                continue
            if precision >= target:
                pick = t
            else:
                break
        chosen.append(pick)
        if pick is not None:
            open_rows[rows[(c >= pick).any(axis=1)]] = False
    return chosen


def early_answers(prefix_p: np.ndarray, n: np.ndarray, thresholds: list, buckets=FRAME_BUCKETS) -> tuple:
    """(k, P) of each row's early answer under per-bucket thresholds (k = 0: none)."""
    return first_crossing(prefix_p, n, thresholds_by_k(thresholds, prefix_p.shape[1], buckets))


def accuracy_by_fraction(folds: list, fractions=EARLY_FRACTIONS) -> list:
    """[[f, mean over folds of the accuracy after ceil(f · n) frames], ...]; `folds`: (prefix_p, n, y)."""
    out = []
    for f in fractions:
        accs = [float(np.mean((prefix_answers(pp, n, frames_after_fraction(f, n)) >= 0.5).astype(int) == y))
                for pp, n, y in folds if len(n)]
        out.append([f, float(np.mean(accs)) if accs else None])
    return out


def accuracy_by_ms(folds: list, max_frames: int) -> list:
    """[[ms, mean over folds of the accuracy after floor(ms · 22 / 1000) frames], ...] up to the longest
    transport; a transport that has already ended counts with its final answer. `folds`:
    (prefix_p, n, y, final_p)."""
    out = []
    for ms in ms_grid(max_frames):
        k = frames_after_ms(ms)
        accs = []
        for pp, n, y, final_p in folds:
            if not len(n):
                continue
            p = np.where(n >= k, prefix_answers(pp, n, np.full(len(n), k)), final_p)
            accs.append(float(np.mean((p >= 0.5).astype(int) == y)))
        out.append([ms, float(np.mean(accs)) if accs else None])
    return out
