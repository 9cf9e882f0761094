#!/usr/bin/env python3
"""Reference vectors for the offline transport segmentation (tests/it/segment.rs).

Builds speed profiles from minimum-jerk bumps (reach, transport, depart) with and without
noise, at the MoCap rate (100 Hz) and the camera rate (22 Hz), plus broken trials, and applies
the paper's rule with SciPy, written independently of the Rust code:

  speed -> butter(4, 5 Hz, fs, output='sos') -> sosfiltfilt
  peaks = find_peaks(filtered, prominence=0.1 * max(filtered))
  bouts: consecutive peaks stay in one bout while the lowest filtered speed between them is at
  least 7 % of max(filtered) (the pause level); exactly 3 bouts (reach, transport, depart), each
  phase's peak the highest of its bout; transport bounds where the filtered speed crosses 5 % of
  the transport peak, searching outwards from it to the neighbouring bouts (linear interpolation
  between the samples around the crossing); reach start / depart end: 5 % of the reach peak
  before it / of the depart peak after it.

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
    pause = 0.07 * y.max()
    bouts = []
    for k, p in enumerate(peaks):
        if k > 0 and y[peaks[k - 1] : p + 1].min() >= pause:
            bouts[-1].append(int(p))
        else:
            bouts.append([int(p)])
    out = {"filtered": y.tolist(), "peaks": peaks.tolist(), "bouts": bouts}
    if len(bouts) < 3:
        out["reason"] = "TooFewBouts"
        return out
    if len(bouts) > 3:
        out["reason"] = "TooManyBouts"
        return out
    # np.argmax: the first of equal maxima.
    p1, p2, p3 = (b[int(np.argmax(y[b]))] for b in bouts)
    out["bout_peaks"] = [p1, p2, p3]
    reach_last, depart_first = bouts[0][-1], bouts[2][0]
    lvl = 0.05 * y[p2]
    before = [k for k in range(reach_last, p2) if y[k] < lvl]
    after = [k for k in range(p2 + 1, depart_first + 1) if y[k] < lvl]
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
    # Optical-flow-like: the transport is a lift-off then the carry (dip to ~20 % between them),
    # the depart two bumps; pauses between the phases.
    ("flow_double_transport", 22.0, 6.0,
     [(0.5, 1.0, 3.0), (1.9, 0.5, 2.0), (2.25, 1.1, 4.0), (3.85, 0.6, 2.0), (4.25, 0.6, 1.5)], 0.05),
    ("mocap_double_transport", 100.0, 6.0,
     [(0.5, 1.0, 0.6), (1.9, 0.5, 0.4), (2.25, 1.1, 0.8), (3.9, 1.0, 0.7)], 0.01),
    # The grasp pause is only a dip to ~6 % of the top speed: under the pause level (two
    # bouts), but not under 5 % of the transport peak, where the transport would start.
    ("shallow_grasp_pause", 100.0, 5.0, [(0.5, 1.0, 0.8), (1.4, 1.2, 0.9), (3.2, 1.0, 0.7)], 0.0),
    # The lift-off comes to rest before the carry: four bouts.
    ("transport_pauses_midway", 100.0, 6.5,
     [(0.5, 1.0, 0.6), (1.9, 0.5, 0.4), (2.6, 1.1, 0.8), (4.2, 1.0, 0.7)], 0.0),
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
        print(c["name"], c.get("reason", "ok"), c.get("transport_start"), c.get("transport_end"),
              len(c["peaks"]), "peaks in", len(c["bouts"]), "bouts")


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
