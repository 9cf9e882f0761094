#!/usr/bin/env python3
"""The Farneback call of careful's flow stage in opencv-python, for benches/flow.rs.

Reads the grey PGM frames the Rust bench wrote (sorted by name), runs
cv2.calcOpticalFlowFarneback between consecutive frames with the given parameters and prints
ms per frame (best of the repeats; wall time and the calling thread's CPU time, which with
one OpenCV thread is the whole cost and is not inflated by other load) for the bare call, and for the call plus the moving-region
threshold and mean (NumPy) that careful's stage also does.

  $CAREFUL_PYTHON scripts/bench_flow_opencv.py DIR [--threads N] [--repeats R] [params…]
"""

import argparse
import glob
import os
import time

import cv2
import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--threads", type=int, default=-1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--pyr-scale", type=float, default=0.5)
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--winsize", type=int, default=15)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--poly-n", type=int, default=5)
    ap.add_argument("--poly-sigma", type=float, default=1.2)
    ap.add_argument("--threshold", type=float, default=0.5)
    a = ap.parse_args()
    cv2.setNumThreads(a.threads)
    paths = sorted(glob.glob(os.path.join(a.dir, "*.pgm")))
    frames = [cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in paths]
    if len(frames) < 2 or any(f is None for f in frames):
        raise SystemExit(f"need at least 2 readable PGM frames in {a.dir}")
    params = (a.pyr_scale, a.levels, a.winsize, a.iterations, a.poly_n, a.poly_sigma, 0)

    pairs = len(frames) - 1

    def timed(body):
        """(wall, calling-thread CPU) ms per frame of one run of body()."""
        w, c = time.perf_counter(), time.thread_time()
        body()
        return ((time.perf_counter() - w) * 1e3 / pairs, (time.thread_time() - c) * 1e3 / pairs)

    def farneback_only():
        flow = None
        for p, n in zip(frames, frames[1:]):
            flow = cv2.calcOpticalFlowFarneback(p, n, flow, *params)

    def stage():
        flow = None
        t2 = a.threshold * a.threshold
        for p, n in zip(frames, frames[1:]):
            flow = cv2.calcOpticalFlowFarneback(p, n, flow, *params)
            moving = (flow[..., 0] ** 2 + flow[..., 1] ** 2) > t2
            if moving.any():
                flow[moving].mean(axis=0)

    timed(farneback_only)  # warm-up
    fb_runs = [timed(farneback_only) for _ in range(a.repeats)]
    st_runs = [timed(stage) for _ in range(a.repeats)]
    fb, fbc = min(r[0] for r in fb_runs), min(r[1] for r in fb_runs)
    st, stc = min(r[0] for r in st_runs), min(r[1] for r in st_runs)
    print(f"opencv {cv2.__version__}, threads {cv2.getNumThreads()}, {len(frames)} frames {frames[0].shape[1]}x{frames[0].shape[0]}")
    print(f"farneback_ms_per_frame {fb:.4f}")
    print(f"stage_ms_per_frame {st:.4f}")
    print(f"farneback_cpu_ms_per_frame {fbc:.4f}")
    print(f"stage_cpu_ms_per_frame {stc:.4f}")


if __name__ == "__main__":
    main()
