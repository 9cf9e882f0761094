"""Tests of scripts/baseline.py on small made-up datasets whose answers are known.

Run with either venv (NumPy only): python -m unittest discover -s scripts/tests
"""
from __future__ import annotations

import io
import json
import sys
import tempfile
import unittest
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np

SCRIPTS = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(SCRIPTS))

import baseline as B  # noqa: E402

FRAMES = 132


def transport(n: int, peak: float, peak_at: float) -> np.ndarray:
    """A bell-shaped speed profile of `n` frames peaking at `peak` at fraction `peak_at`, as the
    padded 132 × 4 form (speed, curvature, radius, angular velocity)."""
    rows = np.zeros((FRAMES, 4), np.float32)
    tau = (np.arange(n) + 0.5) / n
    a = 4.0 * peak_at
    b = 4.0 - a
    speed = tau**a * (1 - tau) ** b
    rows[:n, 0] = peak * speed / speed.max()
    rows[:n, 1] = 0.001
    rows[:n, 2] = 1000.0
    rows[:n, 3] = rows[:n, 0] / 1000.0
    return rows


def made_up(subjects: int, per_subject: int, rng: np.random.Generator, careful_sets_duration: bool,
            heavy_random: bool) -> dict:
    """Rows where carefulness alone sets the duration (when asked) and weight is a coin toss
    (when asked), everything else drawn at random."""
    padded, mask, careful, heavy, subject, direction = [], [], [], [], [], []
    for s in range(1, subjects + 1):
        for k in range(per_subject):
            c = k % 2
            h = int(rng.integers(0, 2)) if heavy_random else (k // 2) % 2
            n = (44 if c else 32) if careful_sets_duration else int(rng.integers(30, 46))
            n += int(rng.integers(-2, 3))
            padded.append(transport(n, float(rng.uniform(700, 900)), float(rng.uniform(0.4, 0.5))))
            m = np.zeros(FRAMES, bool)
            m[:n] = True
            mask.append(m)
            careful.append(c)
            heavy.append(h)
            subject.append(s)
            direction.append(k % 4 // 2)
    return {
        "padded": np.array(padded),
        "mask": np.array(mask),
        "careful": np.array(careful),
        "heavy": np.array(heavy),
        "subject": np.array(subject),
        "direction": np.array(direction),
    }


class SummaryFeatures(unittest.TestCase):
    def test_numbers_of_a_known_transport(self):
        rows = transport(22, 1000.0, 0.5)[None]
        mask = np.zeros((1, FRAMES), bool)
        mask[0, :22] = True
        f = dict(zip(B.FEATURE_NAMES, B.summary_features(rows, mask)[0]))
        self.assertAlmostEqual(f["duration_s"], 1.0)
        self.assertAlmostEqual(f["peak_speed"], 1000.0, places=3)
        s = rows[0, :22, 0].astype(np.float64)
        self.assertAlmostEqual(f["mean_speed"], s.mean(), places=3)
        self.assertAlmostEqual(f["path_length"], s.sum() / 22.0, places=3)
        self.assertAlmostEqual(f["peak_time_s"], int(s.argmax()) / 22.0)
        self.assertAlmostEqual(f["onset_speed"], s[:5].mean(), places=3)  # ceil(22 / 5) frames
        # Padding beyond the mask never counts, whatever it holds.
        rows[0, 22:, 0] = 1e6
        self.assertAlmostEqual(B.summary_features(rows, mask)[0][1], 1000.0, places=3)

    def test_a_transport_of_one_frame_is_refused_by_row(self):
        mask = np.zeros((2, FRAMES), bool)
        mask[0, :10] = True
        mask[1, :1] = True
        with self.assertRaisesRegex(ValueError, "row 1"):
            B.summary_features(np.zeros((2, FRAMES, 4)), mask)


class Loso(unittest.TestCase):
    def test_a_perfectly_separating_feature_gives_full_accuracy_and_coin_tosses_chance(self):
        rng = np.random.default_rng(3)
        data = made_up(8, 40, rng, careful_sets_duration=True, heavy_random=True)
        r = B.evaluate(data)
        self.assertEqual(r["careful"]["folds"], 8)
        self.assertEqual(r["careful"]["test_mean"], 100.0)
        self.assertGreater(r["careful"]["mean_weights"]["duration_s"], 0.5)
        # Weight is random: leave-one-subject-out must not find it (expected 50 %, one fold has
        # 40 rows, so the mean of 8 folds stays within a few points of it).
        self.assertLess(abs(r["heavy"]["test_mean"] - 50.0), 10.0, r["heavy"])

    def test_without_the_cue_carefulness_is_chance_too(self):
        rng = np.random.default_rng(4)
        data = made_up(8, 40, rng, careful_sets_duration=False, heavy_random=True)
        r = B.evaluate(data)
        self.assertLess(abs(r["careful"]["test_mean"] - 50.0), 10.0, r["careful"])


class Prefix(unittest.TestCase):
    def test_prefix_numbers_of_a_known_transport(self):
        rows = transport(22, 1000.0, 0.5)[None]
        s = rows[0, :22, 0].astype(np.float64)
        for k in (1, 5, 22, 40):  # 40: past the end, the whole transport
            f = dict(zip(B.PREFIX_FEATURE_NAMES, B.prefix_features(rows, np.array([22]), k)[0]))
            kk = min(k, 22)
            seen = s[:kk]
            self.assertAlmostEqual(f["elapsed_s"], kk / 22.0)
            self.assertAlmostEqual(f["mean_speed"], seen.mean(), places=3)
            self.assertAlmostEqual(f["peak_speed"], seen.max(), places=3)
            self.assertAlmostEqual(f["current_speed"], seen[-1], places=3)
            self.assertAlmostEqual(f["speed_change"], seen[-1] - seen[max(kk - 2, 0)], places=3)
            self.assertAlmostEqual(f["path_length"], seen.sum() / 22.0, places=3)
            self.assertAlmostEqual(f["mean_log_curvature"], np.log1p(0.001), places=6)
            self.assertAlmostEqual(f["current_over_peak"], seen[-1] / seen.max(), places=6)

    def test_prefix_baseline_answers_from_the_first_frames_when_they_carry_the_class(self):
        # Carefulness sets the first frames' speed (slow starts), weight is a coin toss.
        rng = np.random.default_rng(8)
        data = made_up(6, 30, rng, careful_sets_duration=False, heavy_random=True)
        for i, c in enumerate(data["careful"]):
            data["padded"][i, :3, 0] = (20.0 if c else 60.0) * rng.uniform(0.9, 1.1, 3)
        n = data["mask"].sum(axis=1)
        prefix, final = B.prefix_loso(data["padded"], n, data["careful"], data["subject"])
        self.assertFalse(np.isnan(prefix[:, 0]).any())
        self.assertTrue(np.isnan(prefix[np.arange(len(n)), n]).all())  # nothing past each row's end
        curves = B.prefix_curves(prefix, final, n, data["careful"], data["subject"])
        by_fraction = dict(curves["accuracy_by_fraction"])
        self.assertEqual(by_fraction[0.1], 1.0)
        self.assertEqual(dict(curves["accuracy_by_ms"])[100], 1.0)
        # Once every transport has ended, the nine-number model answers (the duration: all right).
        both = made_up(6, 30, rng, careful_sets_duration=True, heavy_random=True)
        nb = both["mask"].sum(axis=1)
        p2, f2 = B.prefix_loso(both["padded"], nb, both["careful"], both["subject"])
        self.assertEqual(B.prefix_curves(p2, f2, nb, both["careful"], both["subject"], ms=[5000])["accuracy_by_ms"],
                         [[5000, 1.0]])
        prefix, final = B.prefix_loso(data["padded"], n, data["heavy"], data["subject"])
        chance = B.prefix_curves(prefix, final, n, data["heavy"], data["subject"])
        self.assertLess(abs(dict(chance["accuracy_by_fraction"])[0.5] - 0.5), 0.15)

    def test_only_the_asked_subjects_are_held_out(self):
        rng = np.random.default_rng(9)
        data = made_up(4, 12, rng, careful_sets_duration=True, heavy_random=True)
        n = data["mask"].sum(axis=1)
        prefix, final = B.prefix_loso(data["padded"], n, data["careful"], data["subject"], subjects=[2])
        self.assertFalse(np.isnan(final[data["subject"] == 2]).any())
        self.assertTrue(np.isnan(final[data["subject"] != 2]).all())


def write_dataset(d: Path, mocap: dict, flow: dict | None = None, flow_ok: np.ndarray | None = None) -> None:
    """A `dataset.npz` in `d` with `mocap`'s rows and labels, and `flow`'s transports when given
    (all rows usable unless `flow_ok` says otherwise)."""
    n = len(mocap["careful"])
    arrays = dict(mocap_padded=mocap["padded"], mocap_mask=mocap["mask"], mocap_ok=np.ones(n, bool),
                  careful=mocap["careful"].astype(np.int8), heavy=mocap["heavy"].astype(np.int8),
                  subject=mocap["subject"].astype(np.int32), direction=mocap["direction"].astype(np.int8))
    if flow is not None:
        arrays.update(flow_padded=flow["padded"], flow_mask=flow["mask"],
                      flow_ok=np.ones(n, bool) if flow_ok is None else flow_ok)
    np.savez(d / "dataset.npz", **arrays)


class Command(unittest.TestCase):
    def test_reads_a_dataset_folder_and_writes_json(self):
        rng = np.random.default_rng(5)
        data = made_up(4, 20, rng, careful_sets_duration=True, heavy_random=True)
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            write_dataset(d, data)
            out = io.StringIO()
            with redirect_stdout(out):
                self.assertEqual(B.main([str(d), "--json", str(d / "b.json")]), 0)
            self.assertIn("carefulness", out.getvalue())
            got = json.loads((d / "b.json").read_text())
            self.assertEqual(got["rows"], 80)
            self.assertEqual(got["careful"]["test_mean"], 100.0)

    def test_prefix_mode_prints_both_curves_and_writes_json(self):
        rng = np.random.default_rng(5)
        data = made_up(4, 20, rng, careful_sets_duration=True, heavy_random=True)
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            write_dataset(d, data)
            out = io.StringIO()
            with redirect_stdout(out):
                self.assertEqual(B.main([str(d), "--prefix", "--json", str(d / "p.json")]), 0)
            self.assertIn("carefulness by fraction", out.getvalue())
            got = json.loads((d / "p.json").read_text())
            self.assertEqual([f for f, _ in got["careful"]["accuracy_by_fraction"]][-1], 1.0)
            # 100 ms steps up to the longest transport (46 frames: 2.1 s).
            self.assertEqual([m for m, _ in got["careful"]["accuracy_by_ms"]], list(range(100, 2101, 100)))
            self.assertTrue(all(0.0 <= a <= 1.0 for _, a in got["heavy"]["accuracy_by_ms"]))

    def test_the_flow_source_reads_the_flow_arrays_and_only_those(self):
        rng = np.random.default_rng(6)
        sep = made_up(4, 20, rng, careful_sets_duration=True, heavy_random=True)
        noise = made_up(4, 20, rng, careful_sets_duration=False, heavy_random=True)
        n = len(sep["careful"])
        # MoCap carries no carefulness cue here, flow carries a perfect one; the labels are shared.
        mocap = dict(sep, padded=noise["padded"], mask=noise["mask"])
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            write_dataset(d, mocap, flow=sep, flow_ok=np.arange(n) % 8 != 0)
            with redirect_stdout(io.StringIO()):
                self.assertEqual(B.main([str(d), "--source", "flow", "--json", str(d / "f.json")]), 0)
                self.assertEqual(B.main([str(d), "--json", str(d / "m.json")]), 0)
            flow = json.loads((d / "f.json").read_text())
            mocap = json.loads((d / "m.json").read_text())
            self.assertEqual(flow["source"], "flow")
            self.assertEqual(flow["rows"], n - n // 8)
            self.assertEqual(flow["careful"]["test_mean"], 100.0)
            self.assertEqual(mocap["rows"], n)
            self.assertLess(mocap["careful"]["test_mean"], 75.0)

    def test_flow_without_a_camera_is_a_clear_error(self):
        data = made_up(2, 4, np.random.default_rng(1), careful_sets_duration=True, heavy_random=True)
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            write_dataset(d, data)
            err = io.StringIO()
            from contextlib import redirect_stderr
            with redirect_stderr(err):
                self.assertEqual(B.main([str(d), "--source", "flow"]), 1)
            self.assertIn("flow_padded", err.getvalue())
            self.assertIn("camera", err.getvalue())

    def test_a_folder_without_a_dataset_is_a_clear_error(self):
        with tempfile.TemporaryDirectory() as tmp:
            err = io.StringIO()
            from contextlib import redirect_stderr
            with redirect_stderr(err):
                self.assertEqual(B.main([tmp]), 1)
            self.assertIn("no dataset.npz", err.getvalue())


if __name__ == "__main__":
    unittest.main()
