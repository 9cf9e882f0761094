#!/usr/bin/env python3
"""Reference vectors for the offline transport segmentation (tests/segment.rs).

Builds speed profiles from minimum-jerk bumps (reach, transport, depart) with and without
noise, at the MoCap rate (100 Hz) and the camera rate (22 Hz), plus broken trials, and applies
the paper's rule with SciPy, written independently of the Rust code:

  speed -> butter(4, 5 Hz, fs, output='sos') -> sosfiltfilt
  peaks = find_peaks(filtered, prominence=0.1 * max(filtered))
  exactly 3 peaks; transport bounds where the filtered speed crosses 5 % of peak 2, searching
  outwards from peak 2 (linear interpolation between the samples around the crossing);
  reach start / depart end: 5 % of peak 1 before it / of peak 3 after it.

Writes tests/data/segment/offline_cases.json, and tests/data/plot/synthetic_trial.csv (a
trial in the `careful plot trial` CSV format: MoCap speed at 100 Hz, flow speed at 22 Hz).
Run with $CAREFUL_PYTHON:
  $CAREFUL_PYTHON scripts/make_segment_vectors.py
"""

import json
import os

import numpy as np
from scipy.signal import butter, find_peaks, sosfiltfilt

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "data", "segment", "offline_cases.json")


def bump(t, t0, duration, peak):
    """Speed of a minimum-jerk movement starting at t0, peak speed `peak`."""
    tau = np.clip((t - t0) / duration, 0.0, 1.0)
    return peak * 16.0 * tau**2 * (1.0 - tau) ** 2


def profile(fs, total, bumps, noise=0.0, seed=0):
    t = np.arange(int(round(total * fs))) / fs + 100.0
    s = np.zeros_like(t)
    for t0, dur, peak in bumps:
        s += bump(t, 100.0 + t0, dur, peak)
    if noise > 0:
        rng = np.random.default_rng(seed)
        s = np.abs(s + rng.normal(0.0, noise, size=s.shape))
    return t, s


def cross(t, s, k0, k1, level):
    f = (level - s[k0]) / (s[k1] - s[k0]) if s[k1] != s[k0] else 1.0
    f = min(max(f, 0.0), 1.0)
    return t[k0] + f * (t[k1] - t[k0])


def segment(t, s):
    fs = 1.0 / np.median(np.diff(t))
    sos = butter(4, 5.0, btype="low", fs=fs, output="sos")
    y = sosfiltfilt(sos, s)
    peaks, _ = find_peaks(y, prominence=0.1 * y.max())
    out = {"filtered": y.tolist(), "peaks": peaks.tolist()}
    if len(peaks) < 3:
        out["reason"] = "TooFewPeaks"
        return out
    if len(peaks) > 3:
        out["reason"] = "TooManyPeaks"
        return out
    p1, p2, p3 = peaks
    lvl = 0.05 * y[p2]
    before = [k for k in range(p1, p2) if y[k] < lvl]
    after = [k for k in range(p2 + 1, p3 + 1) if y[k] < lvl]
    if not before:
        out["reason"] = "NoPauseBeforeTransport"
        return out
    if not after:
        out["reason"] = "NoPauseAfterTransport"
        return out
    k = before[-1]
    out["transport_start"] = cross(t, y, k, k + 1, lvl)
    k = after[0]
    out["transport_end"] = cross(t, y, k - 1, k, lvl)
    l1 = 0.05 * y[p1]
    pre = [k for k in range(0, p1) if y[k] < l1]
    if not pre:
        out["reason"] = "MovingAtStart"
        return out
    out["reach_start"] = cross(t, y, pre[-1], pre[-1] + 1, l1)
    l3 = 0.05 * y[p3]
    post = [k for k in range(p3 + 1, len(y)) if y[k] < l3]
    if not post:
        out["reason"] = "NoReturnToRest"
        return out
    out["depart_end"] = cross(t, y, post[0] - 1, post[0], l3)
    return out


CASES = [
    # name, fs, total, bumps (t0, duration, peak), noise
    ("mocap_clean", 100.0, 5.0, [(0.5, 1.0, 0.8), (1.9, 1.2, 0.7), (3.4, 1.0, 0.9)], 0.0),
    ("mocap_noisy", 100.0, 5.5, [(0.4, 0.9, 0.6), (1.7, 1.4, 0.75), (3.5, 1.1, 0.65)], 0.015),
    ("mocap_slow_reach", 100.0, 6.0, [(0.6, 1.5, 0.3), (2.5, 1.0, 0.9), (3.9, 1.2, 0.5)], 0.01),
    ("flow_clean", 22.0, 5.0, [(0.5, 1.0, 4.0), (1.9, 1.2, 3.0), (3.4, 1.0, 5.0)], 0.0),
    ("flow_noisy", 22.0, 6.0, [(0.6, 1.1, 3.0), (2.1, 1.3, 4.0), (3.8, 1.2, 3.5)], 0.08),
    ("two_phases", 100.0, 4.0, [(0.5, 1.0, 0.8), (1.9, 1.2, 0.7)], 0.0),
    ("four_phases", 100.0, 6.5, [(0.5, 1.0, 0.8), (1.9, 1.2, 0.7), (3.4, 1.0, 0.9), (4.9, 1.0, 0.6)], 0.0),
    ("reach_merges_into_transport", 100.0, 5.0, [(0.5, 1.0, 0.8), (1.2, 1.2, 0.7), (3.0, 1.0, 0.9)], 0.0),
    ("moving_at_start", 100.0, 4.5, [(-0.3, 1.0, 0.8), (1.1, 1.2, 0.7), (2.6, 1.0, 0.9)], 0.0),
    ("cut_before_rest", 100.0, 4.15, [(0.5, 1.0, 0.8), (1.9, 1.2, 0.7), (3.4, 1.0, 0.9)], 0.0),
]


def main():
    cases = []
    for name, fs, total, bumps, noise in CASES:
        t, s = profile(fs, total, bumps, noise, seed=len(cases) + 1)
        ref = segment(t, s)
        cases.append({"name": name, "fs": fs, "bumps": bumps, "t": t.tolist(), "speed": s.tolist(), **ref})
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as f:
        json.dump({"generator": "scripts/make_segment_vectors.py", "cases": cases}, f)
    write_plot_csv()
    for c in cases:
        print(c["name"], c.get("reason", "ok"), c.get("transport_start"), c.get("transport_end"), len(c["peaks"]))


def write_plot_csv():
    bumps = [(0.6, 1.0, 0.8), (2.0, 1.3, 0.7), (3.7, 1.0, 0.9)]
    tm, sm = profile(100.0, 5.4, bumps, noise=0.01, seed=101)
    tf, sf = profile(22.0, 5.4, bumps, noise=0.0, seed=102)
    rng = np.random.default_rng(103)
    sf = np.abs(5.0 * sf + rng.normal(0.0, 0.08, size=sf.shape))
    tf = tf + 0.004  # the camera clock is not the Optotrak's
    rows = [(t, f"{t:.4f},{s:.5f},") for t, s in zip(tm, sm)]
    rows += [(t, f"{t:.4f},,{s:.5f}") for t, s in zip(tf, sf)]
    rows.sort()
    path = os.path.join(os.path.dirname(OUT), "..", "plot", "synthetic_trial.csv")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write("# synthetic trial from scripts/make_segment_vectors.py: minimum-jerk reach, transport\n")
        f.write("# (starts 2.0 s after the first sample, lasts 1.3 s) and depart; MoCap m/s, flow px/frame\n")
        f.write("t,mocap_speed,flow_speed\n")
        f.write("\n".join(r[1] for r in rows) + "\n")


if __name__ == "__main__":
    main()
