#!/usr/bin/env python3
"""Writes the SciPy/NumPy reference vectors the Rust tests compare against.

Regenerate (from the repository root, after `. /work/env.sh` or with any Python that has
numpy and scipy):

    $CAREFUL_PYTHON scripts/make_reference_vectors.py

Output: tests/data/reference/{butter,filters,interp,kinematics}.json. Deterministic: inputs come
from fixed formulas and numpy's PCG64 generator with fixed seeds, and every input is written next
to its output, so the tests never regenerate anything. Floats are written with Python's repr
(round-trip exact); NaN is written as null. The numpy and scipy versions used are recorded in
each file.
"""

import json
import math
import os
import sys

import numpy as np
import scipy
import scipy.signal as sig

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "data", "reference")


def clean(v):
    """Converts numpy values to JSON-ready lists, NaN -> None."""
    if isinstance(v, np.ndarray):
        return clean(v.tolist())
    if isinstance(v, (list, tuple)):
        return [clean(x) for x in v]
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return None if math.isnan(f) else f
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, dict):
        return {k: clean(x) for k, x in v.items()}
    return v


def write(name, payload):
    payload = dict(payload)
    payload["generator"] = {
        "script": "scripts/make_reference_vectors.py",
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "python": sys.version.split()[0],
    }
    path = os.path.join(OUT, name)
    with open(path, "w") as f:
        json.dump(clean(payload), f, allow_nan=False)
        f.write("\n")
    print("wrote", os.path.relpath(path))


# --- Butterworth design ------------------------------------------------------------------------
BUTTER_CASES = [
    # (btype, order, cutoff_hz, fs_hz)
    ("lowpass", 2, 10.0, 100.0),
    ("lowpass", 4, 5.0, 100.0),
    ("lowpass", 2, 4.0, 22.0),
    ("lowpass", 1, 10.0, 100.0),
    ("lowpass", 3, 10.0, 100.0),
    ("lowpass", 5, 5.0, 100.0),
    ("lowpass", 6, 20.0, 100.0),
    ("lowpass", 3, 40.0, 100.0),
    ("lowpass", 7, 1.0, 100.0),
    ("lowpass", 8, 30.0, 100.0),
    ("lowpass", 1, 4.0, 22.0),
    ("lowpass", 9, 12.5, 100.0),
    ("highpass", 1, 3.0, 100.0),
    ("highpass", 2, 0.5, 100.0),
    ("highpass", 3, 5.0, 100.0),
    ("highpass", 4, 2.0, 22.0),
    ("highpass", 5, 30.0, 100.0),
]


def butter_vectors():
    cases = []
    for btype, order, cutoff, fs in BUTTER_CASES:
        sos = sig.butter(order, cutoff, btype=btype, fs=fs, output="sos")
        cases.append({
            "btype": btype, "order": order, "cutoff_hz": cutoff, "fs_hz": fs,
            "sos": sos, "sosfilt_zi": sig.sosfilt_zi(sos),
        })
    write("butter.json", {"cases": cases})


# --- Filtering ----------------------------------------------------------------------------------
FILTER_CASES = [
    ("lowpass", 2, 10.0, 100.0),
    ("lowpass", 4, 5.0, 100.0),
    ("lowpass", 2, 4.0, 22.0),
    ("lowpass", 1, 10.0, 100.0),
    ("lowpass", 3, 10.0, 100.0),
    ("lowpass", 5, 5.0, 100.0),
    ("highpass", 3, 5.0, 100.0),
]


def signals():
    rng = np.random.default_rng(20200101)
    t = np.arange(300) / 100.0
    out = {
        "random": rng.standard_normal(300),
        "chirp": sig.chirp(t, f0=0.5, t1=t[-1], f1=30.0, method="linear") + 0.25,
        "step": np.concatenate([np.zeros(40), np.ones(60)]) * 2.0 - 0.5,
        # just one sample more than the default padlen of a 4th-order design (15)
        "short16": rng.uniform(-1.0, 1.0, 16),
    }
    return out


def filter_vectors():
    xs = signals()
    cases = []
    for btype, order, cutoff, fs in FILTER_CASES:
        sos = sig.butter(order, cutoff, btype=btype, fs=fs, output="sos")
        for name, x in xs.items():
            padlen = 3 * (2 * len(sos) + 1 - min((sos[:, 2] == 0).sum(), (sos[:, 5] == 0).sum()))
            case = {
                "btype": btype, "order": order, "cutoff_hz": cutoff, "fs_hz": fs,
                "signal": name, "x": x, "padlen": int(padlen),
                "sosfilt": sig.sosfilt(sos, x),
                "sosfilt_steady": sig.sosfilt(sos, x, zi=sig.sosfilt_zi(sos) * x[0])[0],
            }
            if len(x) > padlen:
                case["sosfiltfilt"] = sig.sosfiltfilt(sos, x)
            else:
                case["sosfiltfilt"] = None  # SciPy raises ValueError
            cases.append(case)
    write("filters.json", {"cases": cases})


if __name__ == "__main__":
    os.makedirs(OUT, exist_ok=True)
    butter_vectors()
    filter_vectors()
