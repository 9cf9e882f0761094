"""Calibrated probabilities (docs/models.md, "Calibration"): Platt scaling of P(positive) per bucket of k
(the frames the model has been given), fitted on validation answers only, and the calibration error.

    p' = sigmoid(a * logit(p) + b),  logit(p) with p clipped to [1e-6, 1 - 1e-6]

The service applies it (Rust, `infer/`), not the graph: the LSTM graph is fed frames incrementally and
does not know k. NumPy only.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .common import PADDED_FRAMES

# Buckets of k, by their largest k (None: no upper bound). Narrow at the start, where the answers
# change fastest, wide where few transports are still going.
FRAME_BUCKETS = [1, 2, 3, 4, 6, 8, 11, 15, 20, 26, 33, 44, None]
ECE_FRACTIONS = [0.1, 0.3, 0.5, 0.7, 0.9, 1.0]
ECE_BINS = 10
P_CLIP = 1e-6


def logit(p: np.ndarray) -> np.ndarray:
    """logit(p) with p clipped to [1e-6, 1 - 1e-6] (the contract's)."""
    p = np.clip(np.asarray(p, np.float64), P_CLIP, 1 - P_CLIP)
    return np.log(p) - np.log1p(-p)


def sigmoid(z: np.ndarray) -> np.ndarray:
    """1 / (1 + e^-z), without overflow."""
    z = np.asarray(z, np.float64)
    return np.where(z >= 0, 1 / (1 + np.exp(-np.abs(z))), np.exp(-np.abs(z)) / (1 + np.exp(-np.abs(z))))


def platt(p: np.ndarray, a: float, b: float) -> np.ndarray:
    """The calibrated probability."""
    return sigmoid(a * logit(p) + b)


def fit_platt(p: np.ndarray, y: np.ndarray, w: np.ndarray | None = None, prior: float = 1e-3) -> tuple:
    """(a, b) minimising the weighted log loss of sigmoid(a * logit(p) + b) against y, by Newton's
    method, with a weak pull towards (1, 0) (`prior` times the total weight) so that a bucket whose
    answers are all right does not send a to infinity. Empty input: (1, 0), the identity."""
    p = np.asarray(p, np.float64)
    y = np.asarray(y, np.float64)
    w = np.ones(len(p)) if w is None else np.asarray(w, np.float64)
    if len(p) == 0 or w.sum() <= 0:
        return 1.0, 0.0
    z = logit(p)
    lam = prior * w.sum()
    theta = np.array([1.0, 0.0])
    for _ in range(100):
        q = sigmoid(theta[0] * z + theta[1])
        r = w * (q - y)
        grad = np.array([r @ z, r.sum()]) + lam * (theta - [1.0, 0.0])
        s = w * q * (1 - q)
        hess = np.array([[s @ (z * z), s @ z], [s @ z, s.sum()]]) + lam * np.eye(2)
        step = np.linalg.solve(hess, grad)
        theta -= step
        if np.max(np.abs(step)) < 1e-10:
            break
    return float(theta[0]), float(theta[1])


def bucket_of(k: np.ndarray, buckets=FRAME_BUCKETS) -> np.ndarray:
    """Index of the first bucket with k <= frames_max, per k."""
    edges = np.array([b if b is not None else np.iinfo(np.int64).max for b in buckets])
    return np.searchsorted(edges, np.asarray(k), side="left")


@dataclasses.dataclass
class PartialCalibration:
    """Platt (a, b) per bucket of k."""

    buckets: list
    a: list
    b: list

    def apply(self, p: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Calibrated P for answers p given after k frames (same shapes)."""
        idx = bucket_of(k, self.buckets)
        return platt(p, np.asarray(self.a)[idx], np.asarray(self.b)[idx])

    def apply_prefixes(self, prefix_p: np.ndarray) -> np.ndarray:
        """The calibrated [rows, 132] matrix of answers after every frame (NaN stays NaN)."""
        k = np.broadcast_to(np.arange(1, prefix_p.shape[1] + 1)[None, :], prefix_p.shape)
        out = self.apply(np.nan_to_num(prefix_p, nan=0.5), k)
        return np.where(np.isnan(prefix_p), np.nan, out).astype(np.float64)

    def card(self) -> list:
        """The card's `calibration.partial`."""
        return [{"frames_max": f, "a": a, "b": b} for f, a, b in zip(self.buckets, self.a, self.b)]


def prefix_rows(prefix_p: np.ndarray, n: np.ndarray):
    """Every answer after k <= n frames: (row index, k, p), flattened."""
    k = np.arange(1, prefix_p.shape[1] + 1)[None, :]
    valid = k <= n[:, None]
    r, c = np.nonzero(valid)
    return r, c + 1, prefix_p[r, c]


def fit_partial(prefix_p: np.ndarray, n: np.ndarray, y: np.ndarray, buckets=FRAME_BUCKETS) -> PartialCalibration:
    """Platt per bucket on every answer after k <= n frames of the given (validation) transports; each
    transport weighs the same in a bucket whatever its number of answers there. A bucket with no
    answers keeps the previous bucket's (a, b) (the identity for the first)."""
    r, k, p = prefix_rows(prefix_p, n)
    idx = bucket_of(k, buckets)
    a_list, b_list = [], []
    prev = (1.0, 0.0)
    for bi in range(len(buckets)):
        sel = idx == bi
        if not sel.any():
            a_list.append(prev[0])
            b_list.append(prev[1])
            continue
        rr = r[sel]
        counts = np.bincount(rr, minlength=len(n))
        w = 1.0 / counts[rr]
        prev = fit_platt(p[sel], y[rr], w)
        a_list.append(prev[0])
        b_list.append(prev[1])
    return PartialCalibration(buckets=list(buckets), a=a_list, b=b_list)


def ece(p: np.ndarray, y: np.ndarray, bins: int = ECE_BINS) -> float | None:
    """Expected calibration error: over `bins` equal-width bins of P(positive), the answers' share
    times |mean P - share positive|. None without answers."""
    p = np.asarray(p, np.float64)
    y = np.asarray(y, np.float64)
    if len(p) == 0:
        return None
    idx = np.minimum((p * bins).astype(int), bins - 1)
    total = 0.0
    for b in range(bins):
        sel = idx == b
        if sel.any():
            total += sel.sum() / len(p) * abs(p[sel].mean() - y[sel].mean())
    return float(total)


def reliability(p: np.ndarray, y: np.ndarray, bins: int = ECE_BINS) -> list:
    """Per non-empty bin: (mean P, share positive, answers), for a reliability diagram."""
    p = np.asarray(p, np.float64)
    y = np.asarray(y, np.float64)
    idx = np.minimum((p * bins).astype(int), bins - 1)
    return [(float(p[idx == b].mean()), float(y[idx == b].mean()), int((idx == b).sum()))
            for b in range(bins) if (idx == b).any()]


def at_fraction(prefix_p: np.ndarray, n: np.ndarray, fraction: float) -> np.ndarray:
    """Each row's answer after its first ceil(fraction * n) frames (at least 1)."""
    k = np.maximum(1, np.ceil(fraction * n - 1e-9).astype(np.int64))
    return prefix_p[np.arange(len(n)), np.minimum(k, n) - 1]


def ece_by_fraction(prefix_p: np.ndarray, n: np.ndarray, y: np.ndarray, fractions=ECE_FRACTIONS) -> list:
    """[[fraction, ECE of the answers after ceil(fraction * n) frames], ...]."""
    return [[f, ece(at_fraction(prefix_p, n, f), y)] for f in fractions]


def confident_partials(prefix_p: np.ndarray, n: np.ndarray, y: np.ndarray, levels=(0.9, 0.95)) -> dict:
    """Of every answer after k <= n frames whose confidence max(p, 1 - p) reaches each level: their
    share of all answers and the share of them that were wrong."""
    r, _, p = prefix_rows(prefix_p, n)
    conf = np.maximum(p, 1 - p)
    wrong = (p >= 0.5).astype(int) != y[r]
    out = {}
    for lv in levels:
        sel = conf >= lv
        out[f"{lv:g}"] = {"share": float(sel.mean()) if len(sel) else None,
                          "wrong": float(wrong[sel].mean()) if sel.any() else None, "answers": int(sel.sum())}
    return out


@dataclasses.dataclass
class FinalCalibration:
    """Platt (a, b) of the answer to the whole transport."""

    a: float
    b: float

    def apply(self, p: np.ndarray) -> np.ndarray:
        """Calibrated P of final answers."""
        return platt(p, self.a, self.b)

    def card(self) -> dict:
        """The card's `calibration.final`."""
        return {"a": self.a, "b": self.b}


def fit_final(p: np.ndarray, y: np.ndarray) -> FinalCalibration:
    """Platt on the final answers of the (validation) transports."""
    a, b = fit_platt(p, y)
    return FinalCalibration(a=a, b=b)


def nan_full(rows: int) -> np.ndarray:
    """A [rows, 132] matrix of NaN (no answer)."""
    return np.full((rows, PADDED_FRAMES), math.nan)
