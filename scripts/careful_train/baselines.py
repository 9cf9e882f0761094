"""The prefix baseline of scripts/baseline.py (a logistic regression per k on summaries of the frames seen
so far, LOSO) on a training run's rows, for the reports' network-against-baseline curves."""
from __future__ import annotations

import sys

import numpy as np

from .common import REPO
from .data import Analysis, Dataset, analysis_rows

sys.path.insert(0, str(REPO / "scripts"))
import baseline as B  # noqa: E402


def prefix_curves(ds: Dataset, a: Analysis, source: str, subjects=None) -> dict:
    """The baseline's accuracy curves (by fraction, by time) on the analysis' rows of a source, each
    held-out subject in `subjects` (default all) answered by a model fitted on the others."""
    rows = analysis_rows(ds, a)
    rows = rows[ds[f"{source}_ok"][rows]]
    padded = ds[f"{source}_padded"][rows]
    n = ds[f"{source}_frames"][rows].astype(np.int64)
    y = ds[a.task][rows].astype(int)
    subject = ds["subject"][rows]
    prefix, final = B.prefix_loso(padded, n, y, subject, subjects=subjects)
    keep = ~np.isnan(final)
    return B.prefix_curves(prefix[keep], final[keep], n[keep], y[keep], subject[keep])
