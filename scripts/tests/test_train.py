"""Tests of scripts/train.py (the careful_train package): its pure parts, and a `--quick` run on a dataset
the Rust builder wrote.

Run with the training venv (scripts/setup.sh --train prints CAREFUL_TRAIN_PYTHON into the env file):

    $CAREFUL_TRAIN_PYTHON -m unittest discover -s scripts/tests

The quick run needs the `careful` binary (CAREFUL_BIN, else target/debug/careful): it writes a small
synthetic experiment (`careful synth`) and builds its dataset (`careful dataset`), as a user would.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import unittest
from pathlib import Path

import numpy as np

SCRIPTS = Path(__file__).resolve().parent.parent
REPO = SCRIPTS.parent
sys.path.insert(0, str(SCRIPTS))

from careful_train import calibration as C  # noqa: E402
from careful_train import cards as CD  # noqa: E402
from careful_train import cli  # noqa: E402
from careful_train import common as K  # noqa: E402
from careful_train import data as D  # noqa: E402
from careful_train import early as E  # noqa: E402
from careful_train import fusion as FU  # noqa: E402
from careful_train import config as CF  # noqa: E402
from careful_train import export as X  # noqa: E402
from careful_train import loop as LP  # noqa: E402
from careful_train import models as M  # noqa: E402

M.configure_torch(1)
import onnx  # noqa: E402
import torch  # noqa: E402

NAMES = [f"{task}-{source}-{kind}" for task in K.TASKS for source in K.SOURCES for kind in K.KINDS]


def sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


class PureParts(unittest.TestCase):
    """Functions whose answers are known by hand."""

    def test_frames_after_ms_counts_whole_22hz_frames(self):
        self.assertEqual(E.frames_after_ms(100), 2)  # 2.2 frames
        self.assertEqual(E.frames_after_ms(40), 1)  # less than one frame: at least 1
        self.assertEqual(E.frames_after_ms(1000), 22)
        self.assertEqual(E.frames_after_ms(500), 11)

    def test_frames_after_fraction_rounds_up_and_keeps_one(self):
        n = np.array([33, 10, 1])
        self.assertEqual(E.frames_after_fraction(0.1, n).tolist(), [4, 1, 1])
        self.assertEqual(E.frames_after_fraction(0.5, n).tolist(), [17, 5, 1])
        self.assertEqual(E.frames_after_fraction(1.0, n).tolist(), [33, 10, 1])

    def test_split_validation_is_stratified_disjoint_and_seeded(self):
        rows = np.arange(100, 200)
        y = np.zeros(300, np.int64)
        y[150:200] = 1
        fit, val = D.split_validation(rows, y, 0.2, seed=7)
        self.assertEqual(len(np.intersect1d(fit, val)), 0)
        self.assertEqual(sorted(np.concatenate([fit, val]).tolist()), rows.tolist())
        self.assertEqual(int((y[val] == 0).sum()), 10)
        self.assertEqual(int((y[val] == 1).sum()), 10)
        fit2, val2 = D.split_validation(rows, y, 0.2, seed=7)
        self.assertEqual(val.tolist(), val2.tolist())
        _, val3 = D.split_validation(rows, y, 0.2, seed=8)
        self.assertNotEqual(val.tolist(), val3.tolist())

    def test_split_by_subjects_holds_back_whole_subjects(self):
        subjects = np.repeat(np.arange(1, 11), 6)
        rows = np.flatnonzero(subjects != 4)
        fit, val = D.split_by_subjects(rows, subjects, 3, seed=5)
        self.assertEqual(sorted(np.concatenate([fit, val]).tolist()), rows.tolist())
        held = set(subjects[val].tolist())
        self.assertEqual(len(held), 3)
        self.assertNotIn(4, held)
        self.assertFalse(held & set(subjects[fit].tolist()))
        self.assertEqual(D.split_by_subjects(rows, subjects, 3, seed=5)[1].tolist(), val.tolist())
        # Never every subject: one is always left to fit on.
        fit1, val1 = D.split_by_subjects(np.arange(12), subjects[:12], 5, seed=1)
        self.assertEqual(len(set(subjects[val1].tolist())), 1)
        self.assertTrue(len(fit1) > 0)

    def test_first_crossing_finds_the_first_confident_frame(self):
        p = np.full((2, K.PADDED_FRAMES), np.nan, np.float32)
        p[0, :5] = [0.5, 0.6, 0.2, 0.05, 0.9]  # confidence 0.5, 0.6, 0.8, 0.95, 0.9
        p[1, :3] = [0.5, 0.55, 0.6]
        k, q = E.first_crossing(p, np.array([5, 3]), 0.8)
        self.assertEqual(k.tolist(), [3, 0])
        self.assertAlmostEqual(float(q[0]), 0.2, places=6)
        self.assertTrue(np.isnan(q[1]))
        # A threshold per k: nothing before frame 4, 0.9 from there on.
        t = np.full(K.PADDED_FRAMES, np.inf)
        t[3:] = 0.9
        k, q = E.first_crossing(p, np.array([5, 3]), t)
        self.assertEqual(k.tolist(), [4, 0])

    def test_thresholds_by_k_follow_the_buckets(self):
        t = E.thresholds_by_k([None, 0.9, 0.8], 8, buckets=[2, 5, None])
        self.assertEqual(t.tolist(), [math.inf, math.inf, 0.9, 0.9, 0.9, 0.8, 0.8, 0.8])

    def test_thresholds_per_bucket_keep_ninety_percent_and_stay_away_from_noise(self):
        # 200 transports of 12 frames, buckets k <= 4 and the rest. In the first bucket every answer
        # is a coin toss at confidence 0.6; from frame 5 the right answer comes at 0.95 for 170 of
        # them, and a wrong one at 0.7 for the other 30.
        rng = np.random.default_rng(3)
        n = np.full(200, 12)
        y = rng.integers(0, 2, 200)
        p = np.full((200, K.PADDED_FRAMES), np.nan)
        for i in range(200):
            side = rng.integers(0, 2)
            p[i, :4] = 0.6 if side else 0.4
            if i < 170:
                p[i, 4:12] = 0.95 if y[i] else 0.05
            else:
                p[i, 4:12] = 0.7 if not y[i] else 0.3
        chosen = E.choose_thresholds(p, n, y, 0.9, buckets=[4, None])
        self.assertIsNone(chosen[0])  # coin tosses never qualify
        self.assertIsNotNone(chosen[1])
        self.assertGreater(chosen[1], 0.7)  # from 0.7 down the wrong ones come in: 170/200 < 0.9
        self.assertLessEqual(chosen[1], 0.95)
        k, q = E.early_answers(p, n, chosen, buckets=[4, None])
        s = E.early_stats(k, q, n, y)
        self.assertEqual(s["answers"], 170)
        self.assertEqual(s["precision"], 1.0)
        self.assertAlmostEqual(s["answered"], 0.85)
        self.assertAlmostEqual(s["mean_fraction"], 5 / 12)
        self.assertAlmostEqual(s["mean_s_after_start"], 5 / 22)
        self.assertAlmostEqual(s["mean_s_before_end"], 7 / 22)

    def test_precision_bound_is_the_lower_end_of_the_wilson_interval(self):
        # The Wilson score interval of 90 right in 100 at z = 1.96 is (0.8256, 0.9448) (e.g.
        # statsmodels.stats.proportion.proportion_confint(90, 100, method="wilson")).
        self.assertAlmostEqual(E.precision_bound(90, 100, z=1.96), 0.8256, places=4)
        self.assertIsNone(E.precision_bound(0, 0))
        self.assertLess(E.precision_bound(29, 32), 0.9)  # 90.6 % right, but on 32 answers
        self.assertGreater(E.precision_bound(920, 1000), 0.9)

    def test_thresholds_are_none_when_nothing_is_right_often_enough(self):
        n = np.full(30, 6)
        y = np.zeros(30, np.int64)
        p = np.full((30, K.PADDED_FRAMES), np.nan)
        p[:, :6] = 0.9  # confident and always wrong
        self.assertEqual(E.choose_thresholds(p, n, y, buckets=[3, None]), [None, None])

    def test_accuracy_by_ms_counts_ended_transports_with_their_final_answer(self):
        p = np.full((2, K.PADDED_FRAMES), np.nan)
        p[0, :3] = [0.9, 0.9, 0.9]  # right partials (y = 1), 3 frames
        p[1, :30] = 0.1  # right partials (y = 0), 30 frames
        n, y = np.array([3, 30]), np.array([1, 0])
        final = np.array([0.2, 0.1])  # the first one's final answer is wrong
        by_ms = dict(E.accuracy_by_ms([(p, n, y, final)], 30))
        self.assertEqual(by_ms[100], 1.0)  # 2 frames: both still going and right
        self.assertEqual(by_ms[200], 0.5)  # 4 frames: the first has ended, its final is wrong

    def test_fusion_rules(self):
        a, b = np.array([0.9, 0.2]), np.array([0.6, 0.4])
        np.testing.assert_allclose(FU.fuse(a, b, "mean"), [0.75, 0.3])
        np.testing.assert_allclose(FU.fuse(a, b, "product"), [0.54 / (0.54 + 0.04), 0.08 / (0.08 + 0.48)])

    def test_fused_partials_pair_each_mocap_frame_with_the_newest_flow_partial(self):
        m = np.full((2, K.PADDED_FRAMES), np.nan)
        f = np.full((2, K.PADDED_FRAMES), np.nan)
        m[:, :5] = 0.8
        f[0, :4] = [0.0, 0.2, 0.4, 0.6]
        f[1, :4] = [0.0, 0.2, 0.4, 0.6]
        # Row 0: flow started 2 frames after MoCap (d = -2); row 1: one frame before (d = 1).
        out = FU.fused_prefixes(m, f, np.array([5, 5]), np.array([4, 4]), np.array([-2, 1]))
        self.assertTrue(np.isnan(out[0, :2]).all())  # no flow partial yet
        np.testing.assert_allclose(out[0, 2:5], [(0.8 + 0.0) / 2, (0.8 + 0.2) / 2, (0.8 + 0.4) / 2])
        np.testing.assert_allclose(out[1, :5], [(0.8 + 0.2) / 2, (0.8 + 0.4) / 2, (0.8 + 0.6) / 2,
                                                (0.8 + 0.6) / 2, (0.8 + 0.6) / 2])  # the flow ended: its last
        self.assertTrue(np.isnan(out[:, 5:]).all())

    def test_name_lists_accept_known_names_only(self):
        parse = cli._names(["careful", "heavy"])
        self.assertEqual(parse("careful, heavy"), ["careful", "heavy"])
        for bad in ("careful,weight", "", ","):
            with self.assertRaises(Exception):
                parse(bad)

    def test_the_note_never_claims_a_calibration_by_default(self):
        self.assertNotIn("calibrated", CD.data_note("synthetic", None))
        self.assertIn("not a reproduction", CD.data_note("synthetic", None))
        self.assertTrue(CD.data_note("synthetic", "NOT yet calibrated").endswith(". NOT yet calibrated"))
        self.assertEqual(CD.data_note("recorded", None), "recorded data")

    def test_roles_give_finals_to_the_more_accurate_and_partials_to_the_lstm(self):
        r = CD.roles({"cnn_lstm": 0.9198, "lstm": 0.9010})
        self.assertEqual((r["cnn_lstm"]["final"], r["lstm"]["final"]), (True, False))
        self.assertEqual((r["cnn_lstm"]["partials"], r["lstm"]["partials"]), (False, True))
        self.assertEqual(r["lstm"]["final_reason"], "LOSO test 91.98 % (cnn_lstm) against 90.10 % (lstm)")
        r = CD.roles({"cnn_lstm": 0.9, "lstm": 0.9})
        self.assertTrue(r["lstm"]["final"])

    def test_bad_options_are_refused_before_any_work(self):
        for argv in (["x", "--out", "y", "--folds", "0"], ["x", "--out", "y", "--analyses", "nope"],
                     ["x", "--out", "y", "--sources", "camera"], ["x", "--out", "y", "--reports-subdir", "../z"]):
            with self.assertRaises(SystemExit, msg=argv):
                with open(os.devnull, "w") as null, contextlib.redirect_stderr(null):
                    cli.main(argv)

    def test_a_missing_dataset_is_one_clear_line(self):
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            self.assertEqual(cli.main(["/nonexistent/d", "--out", "/tmp/x"]), 1)
        self.assertIn("/nonexistent/d/dataset.npz: not found", err.getvalue())


class Calibration(unittest.TestCase):
    """Platt scaling and the calibration error against numbers worked out independently."""

    def test_platt_is_the_contracts_formula(self):
        p = np.array([1e-9, 0.2, 0.5, 0.83, 1.0])
        q = np.clip(p, 1e-6, 1 - 1e-6)
        want = sigmoid(0.8 * np.log(q / (1 - q)) + 0.1)
        np.testing.assert_allclose(C.platt(p, 0.8, 0.1), want, rtol=1e-12)

    def test_fit_platt_recovers_the_map_that_made_the_labels(self):
        rng = np.random.default_rng(11)
        p = rng.uniform(0.01, 0.99, 40000)
        y = (rng.uniform(size=p.size) < sigmoid(0.6 * np.log(p / (1 - p)) - 0.4)).astype(int)
        a, b = C.fit_platt(p, y)
        self.assertAlmostEqual(a, 0.6, delta=0.03)
        self.assertAlmostEqual(b, -0.4, delta=0.03)

    def test_fit_platt_on_perfect_answers_stays_finite(self):
        p = np.array([0.9] * 50 + [0.1] * 50)
        y = np.array([1] * 50 + [0] * 50)
        a, b = C.fit_platt(p, y)
        self.assertTrue(np.isfinite(a) and np.isfinite(b) and a > 1)
        self.assertEqual(C.fit_platt(np.zeros(0), np.zeros(0)), (1.0, 0.0))

    def test_ece_by_hand(self):
        # Bin [0.1, 0.2): P 0.15 twice, one positive -> |0.15 - 0.5| = 0.35, weight 2/4;
        # bin [0.9, 1.0]: P 0.95 and 1.0, both positive -> |0.975 - 1| = 0.025, weight 2/4.
        self.assertAlmostEqual(C.ece(np.array([0.15, 0.15, 0.95, 1.0]), np.array([1, 0, 1, 1])),
                               0.5 * 0.35 + 0.5 * 0.025)
        self.assertIsNone(C.ece(np.zeros(0), np.zeros(0)))

    def test_partial_calibration_uses_each_ks_bucket(self):
        cal = C.PartialCalibration(buckets=[2, None], a=[1.0, 2.0], b=[0.0, 0.5])
        p = np.array([0.7, 0.7, 0.7])
        got = cal.apply(p, np.array([1, 2, 3]))
        z = np.log(0.7 / 0.3)
        np.testing.assert_allclose(got, [0.7, 0.7, sigmoid(2 * z + 0.5)])
        self.assertEqual(cal.card(), [{"frames_max": 2, "a": 1.0, "b": 0.0}, {"frames_max": None, "a": 2.0, "b": 0.5}])
        pp = np.full((1, K.PADDED_FRAMES), np.nan)
        pp[0, :3] = 0.7
        out = cal.apply_prefixes(pp)
        np.testing.assert_allclose(out[0, :3], got)
        self.assertTrue(np.isnan(out[0, 3:]).all())

    def test_fit_partial_fits_each_bucket_on_its_own_answers(self):
        # Labels drawn from sigmoid(z); the answers after 1-2 frames say sigmoid(2 z) (overconfident:
        # a = 0.5 undoes it), later ones sigmoid(z) (honest: a = 1).
        rng = np.random.default_rng(2)
        rows = 6000
        z = rng.normal(0, 1.5, rows)
        y = (rng.uniform(size=rows) < sigmoid(z)).astype(int)
        pp = np.full((rows, K.PADDED_FRAMES), np.nan)
        pp[:, :2] = sigmoid(2 * z)[:, None]
        pp[:, 2:6] = sigmoid(z)[:, None]
        cal = C.fit_partial(pp, np.full(rows, 6), y, buckets=[2, None])
        self.assertAlmostEqual(cal.a[0], 0.5, delta=0.06)
        self.assertAlmostEqual(cal.a[1], 1.0, delta=0.1)
        self.assertAlmostEqual(cal.b[1], 0.0, delta=0.1)
        # A bucket without answers keeps the one before it.
        cal = C.fit_partial(pp, np.full(rows, 6), y, buckets=[2, 6, None])
        self.assertEqual((cal.a[2], cal.b[2]), (cal.a[1], cal.b[1]))

    def test_confident_partials_count_the_wrong_ones(self):
        pp = np.full((2, K.PADDED_FRAMES), np.nan)
        pp[0, :4] = [0.95, 0.95, 0.5, 0.92]  # y = 1: right, right, -, right
        pp[1, :2] = [0.97, 0.3]  # y = 0: wrong at 0.97
        out = C.confident_partials(pp, np.array([4, 2]), np.array([1, 0]))
        self.assertEqual(out["0.9"]["answers"], 4)
        self.assertAlmostEqual(out["0.9"]["wrong"], 0.25)
        self.assertAlmostEqual(out["0.95"]["wrong"], 1 / 3)
        self.assertAlmostEqual(out["0.9"]["share"], 4 / 6)

    def test_calibration_cases_are_float32_inputs_with_float64_answers(self):
        rng = np.random.default_rng(0)
        p = rng.uniform(0, 1, 500)
        k = rng.integers(1, 60, 500)
        cal = C.PartialCalibration(buckets=C.FRAME_BUCKETS, a=list(np.linspace(0.5, 1.5, 13)),
                                   b=list(np.linspace(-0.2, 0.2, 13)))
        cases = CD.calibration_cases(p, k, cal.apply)
        self.assertGreaterEqual(len(cases), 30)
        buckets = {int(C.bucket_of(np.array([c["k"]]))[0]) for c in cases}
        self.assertEqual(len(buckets), len(np.unique(C.bucket_of(k))))
        for c in cases:
            self.assertEqual(c["p_raw"], float(np.float32(c["p_raw"])))
            idx = int(C.bucket_of(np.array([c["k"]]))[0])
            q = min(max(c["p_raw"], 1e-6), 1 - 1e-6)
            want = 1 / (1 + math.exp(-(cal.a[idx] * math.log(q / (1 - q)) + cal.b[idx])))
            self.assertAlmostEqual(c["p_calibrated"], want, places=12)
        final = CD.calibration_cases(p, None, lambda pp, _: C.platt(pp, 0.9, 0.0))
        self.assertTrue(all(c["k"] is None for c in final))


class Networks(unittest.TestCase):
    """Properties of the networks that the ONNX contract relies on."""

    def lstm(self):
        torch.manual_seed(0)
        m = M.build_model("lstm", CF.Config(), [100.0, 0.1, 5.0, 0.2], [50.0, 0.2, 2.0, 0.3])
        return m.eval()

    def test_lstm_reads_the_last_real_frame_whatever_the_padding(self):
        m = self.lstm()
        x = torch.rand(3, 20, 4) * torch.tensor([500.0, 0.5, 1e3, 2.0])
        lengths = [20, 7, 1]
        pad = torch.zeros(3, K.PADDED_FRAMES, 4)
        mask = torch.zeros(3, K.PADDED_FRAMES)
        for i, n in enumerate(lengths):
            pad[i, :n] = x[i, :n]
            pad[i, n:] = 123.0  # garbage after the end must not matter
            mask[i, :n] = 1
        with torch.no_grad():
            padded = m(pad, mask)
            prefixes = m.prefix_logits(x)
            for i, n in enumerate(lengths):
                alone = m(x[i:i + 1, :n], torch.ones(1, n))
                torch.testing.assert_close(padded[i], alone[0], rtol=0, atol=1e-5)
                torch.testing.assert_close(prefixes[i, n - 1], alone[0], rtol=0, atol=1e-5)

    def test_every_frame_loss_is_the_mean_of_each_transports_frame_losses(self):
        m = self.lstm()
        rng = np.random.default_rng(1)
        frames = np.array([5, 2, 9])
        x = rng.gamma(2.0, 50.0, (3, K.PADDED_FRAMES, 4)).astype(np.float32)
        mask = (np.arange(K.PADDED_FRAMES)[None, :] < frames[:, None]).astype(np.float32)
        inp = D.Inputs(x=x, mask=mask, frames=frames, ok=np.ones(3, bool))
        y = torch.tensor([1, 0, 1])
        with torch.no_grad():
            loss, right, count = LP.every_frame_loss(m, inp, y, np.arange(3))
            want, want_right = 0.0, 0.0
            for i, n in enumerate(frames):
                lg = m.prefix_logits(torch.from_numpy(x[i:i + 1, :n]))[0]
                ce = torch.nn.functional.cross_entropy(lg, y[i].repeat(n), reduction="mean")
                want += float(ce) / 3
                want_right += float((lg.argmax(-1) == y[i]).float().mean())
        self.assertAlmostEqual(float(loss), want, places=5)
        self.assertAlmostEqual(right, want_right, places=5)
        self.assertEqual(count, 3)

    def test_frame_weights_spread_over_the_frames_and_weigh_the_last(self):
        mask = torch.tensor([[1.0, 1, 1, 1, 0], [1, 1, 0, 0, 0]])
        w = LP.frame_weights(mask, 0.3)
        want = torch.tensor([[0.175, 0.175, 0.175, 0.475, 0], [0.35, 0.65, 0, 0, 0]])
        torch.testing.assert_close(w, want)
        torch.testing.assert_close(LP.frame_weights(mask, 0.0).sum(dim=1), torch.ones(2))

    def test_every_moment_lstm_answers_a_prefix_as_the_whole_and_ignores_padding(self):
        torch.manual_seed(3)
        m = M.build_model("lstm", CF.Config(), [4.0, 0.1, 5.0, 0.2], [1.0, 0.2, 2.0, 0.3],
                          CF.EVERY_FRAME_TRANSFORMS, every_moment=True).eval()
        self.assertIsInstance(m, M.LstmEveryMoment)
        x = torch.rand(2, 12, 4) * torch.tensor([500.0, 0.5, 1e3, 2.0])
        pad = torch.zeros(2, 30, 4)
        mask = torch.zeros(2, 30)
        pad[:, :12] = x
        pad[:, 12:] = 77.0
        mask[0, :12] = 1
        mask[1, :5] = 1
        with torch.no_grad():
            out = m(pad, mask)
            pre = m.prefix_logits(x)
            torch.testing.assert_close(out[0], pre[0, 11], rtol=0, atol=1e-5)
            torch.testing.assert_close(out[1], pre[1, 4], rtol=0, atol=1e-5)
            torch.testing.assert_close(m(x[1:, :5], torch.ones(1, 5))[0], pre[1, 4], rtol=0, atol=1e-5)

    def test_normalisation_is_the_logs_then_standardisation(self):
        norm = M.Normalise([False, True, True, True], [1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 5.0, 0.5])
        x = torch.tensor([[[5.0, 9.0, 99.0, 0.0]]])
        want = torch.tensor([[[(5 - 1) / 2, (np.log(10) - 2) / 4, (np.log(100) - 3) / 5, (0 - 4) / 0.5]]])
        torch.testing.assert_close(norm(x), want.float())

    def test_log1p_exact_keeps_the_digits_that_log_of_one_plus_x_loses(self):
        x = torch.tensor([0.0, 1e-9, 3e-8, 1e-6, 1.234e-3, 0.05, 0.7, 3.0, 250.0, 1e4], dtype=torch.float32)
        want = np.log1p(x.double().numpy())
        exact = M.log1p_exact(x).double().numpy()
        naive = torch.log(1 + x).double().numpy()
        rel = lambda a: np.abs(a - want)[1:] / want[1:]
        self.assertLess(rel(exact).max(), 4 * 2.0 ** -24)
        self.assertGreater(rel(naive).max(), 1e-3)  # what the exporter's Log(1 + x) gave
        self.assertEqual(float(M.log1p_exact(x)[0]), 0.0)

    def test_exact_log1p_graph_rewrites_an_old_export_once(self):
        class Old(torch.nn.Module):
            def forward(self, x):
                return torch.log1p(x)

        buf = io.BytesIO()
        torch.onnx.export(Old(), (torch.zeros(2, 5),), buf, input_names=["x"], output_names=["y"],
                          dynamic_axes={"x": {0: "b"}}, opset_version=K.OPSET, dynamo=False)
        new, n = X.exact_log1p_graph(buf.getvalue())
        self.assertEqual(n, 1)
        onnx.checker.check_model(onnx.load_from_string(new))
        again, n2 = X.exact_log1p_graph(new)
        self.assertEqual((n2, again), (0, new))
        x = np.array([[0.0, 1e-7, 2e-4, 0.3, 900.0]] * 2, np.float32)
        run = lambda b: X.ort_session(b).run(None, {"x": x})[0]
        want = np.log1p(x.astype(np.float64))
        self.assertGreater(np.abs(run(buf.getvalue()) - want)[:, 1:].max() / want[0, 1], 1e-2)
        np.testing.assert_allclose(run(new), want, rtol=4 * 2.0 ** -24, atol=0)

    def test_cnn_lstm_reads_four_subsequences_of_eight_frames(self):
        # Changing frames 8..31 must leave the convolution output of sub-sequence 0 alone.
        torch.manual_seed(1)
        m = M.build_model("cnn_lstm", CF.Config(), [0.0] * 4, [1.0] * 4).eval()
        seen = []
        m.pool.register_forward_hook(lambda mod, inp, out: seen.append(out.detach().clone()))
        x = torch.rand(1, 32, 4)
        y = x.clone()
        y[:, 8:] += 1.0
        with torch.no_grad():
            m(x)
            m(y)
        self.assertEqual(seen[0].shape[0], 4)
        torch.testing.assert_close(seen[0][0], seen[1][0])
        self.assertFalse(torch.allclose(seen[0][1], seen[1][1]))

    def test_training_is_deterministic(self):
        rng = np.random.default_rng(0)
        n = 48
        x = rng.gamma(2.0, 1.0, (n, K.PADDED_FRAMES, 4)).astype(np.float32)
        frames = rng.integers(5, 30, n)
        mask = (np.arange(K.PADDED_FRAMES)[None, :] < frames[:, None]).astype(np.float32)
        inp = D.Inputs(x=x, mask=mask, frames=frames, ok=np.ones(n, bool))
        y = rng.integers(0, 2, n)
        cfg = CF.Config(epochs_max=2)
        rows = np.arange(n)
        for recipe in (CF.RECIPE["lstm_paper"], CF.RECIPE["lstm"]):
            a = LP.fit_model(recipe, inp, y, rows[:36], rows[36:], cfg, seed=5)
            b = LP.fit_model(recipe, inp, y, rows[:36], rows[36:], cfg, seed=5)
            for k, v in a.model.state_dict().items():
                torch.testing.assert_close(v, b.model.state_dict()[k], rtol=0, atol=0)
            self.assertEqual(a.history, b.history)

    def test_the_every_moment_lstm_learns_what_the_first_frames_say(self):
        # The class sets the first frames' speed and nothing else: trained after every frame, the LSTM
        # must answer from the first frames; the paper's loss (at the end) gives it no reason to.
        rng = np.random.default_rng(4)
        n = 160
        frames = rng.integers(20, 30, n)
        y = rng.integers(0, 2, n)
        x = rng.gamma(4.0, 50.0, (n, K.PADDED_FRAMES, 4)).astype(np.float32)
        x[:, :3, 0] = np.where(y[:, None] == 1, 20.0, 80.0) * rng.uniform(0.8, 1.2, (n, 3))
        mask = (np.arange(K.PADDED_FRAMES)[None, :] < frames[:, None]).astype(np.float32)
        x = x * mask[:, :, None]
        inp = D.Inputs(x=x, mask=mask, frames=frames, ok=np.ones(n, bool))
        rows = np.arange(n)
        cfg = CF.Config(epochs_max=15, every_frame_patience=15)
        fit = LP.fit_model(CF.RECIPE["lstm"], inp, y, rows[:120], rows[120:], cfg, seed=1)
        pp = LP.predict_prefixes(fit.model, inp, rows[120:])
        self.assertGreater(float(np.mean((pp[:, 2] >= 0.5) == y[120:])), 0.9)


def careful_bin() -> Path:
    p = Path(os.environ.get("CAREFUL_BIN", REPO / "target" / "debug" / "careful"))
    if not p.is_file():
        raise RuntimeError(f"{p}: the careful binary is missing; build it with `cargo build` (or set CAREFUL_BIN)")
    return p


_WORK = None
_DATASET = None


def setUpModule():
    global _WORK
    _WORK = Path(tempfile.mkdtemp(prefix="careful-train-test-"))


def tearDownModule():
    shutil.rmtree(_WORK, ignore_errors=True)


def dataset_dir() -> Path:
    """The small dataset all the tests below share, built once."""
    global _DATASET
    if _DATASET is None:
        _DATASET = build_dataset(_WORK)
    return _DATASET


def build_dataset(work: Path) -> Path:
    """A small synthetic experiment through the real builder: careful synth, then careful dataset
    (offline bounds, and the online detector's bounds for --also-evaluate)."""
    exe = careful_bin()
    probe = subprocess.run([str(exe), "dataset", "--help"], capture_output=True, text=True)
    if probe.returncode != 0 and "unrecognized subcommand" in probe.stderr:
        raise unittest.SkipTest(f"{exe} has no `dataset` command yet (the Rust builder of issue 8)")
    sessions, data = work / "sessions", work / "data"
    # 3 subjects, trials 17-48 (10 transports per class and subject), with the camera for the flow.
    for cmd in ([exe, "synth", "--subjects", "3", "--seed", "1", "--trials", "17-48", "--camera",
                 "--camera-format", "jpg", "--out", sessions],
                [exe, "dataset", sessions, "--out", data],
                [exe, "dataset", sessions, "--bounds", "online", "--out", work / "data-online"]):
        r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(map(str, cmd))} failed:\n{r.stderr[-3000:]}")
    return data


class QuickRun(unittest.TestCase):
    """`train.py --quick` end to end: what it writes must follow docs/models.md."""

    @classmethod
    def setUpClass(cls):
        cls.data = dataset_dir()
        cls.out = _WORK / "out"
        r = subprocess.run([sys.executable, str(SCRIPTS / "train.py"), str(cls.data), "--out", str(cls.out),
                            "--quick", "--seed", "3", "--also-evaluate", str(_WORK / "data-online")],
                           capture_output=True, text=True)
        cls.log = r.stderr
        if r.returncode != 0:
            raise RuntimeError(f"train.py --quick failed ({r.returncode}):\n{r.stderr[-4000:]}")
        cls.models = cls.out / "models"
        cls.ds = D.load_dataset(cls.data)

    def card(self, name):
        return json.loads((self.models / f"{name}.json").read_text())

    def names(self):
        return [n for n in NAMES if n.split("-")[1] in self.ds.sources]

    def test_every_model_has_onnx_card_and_parity_and_nothing_half_written(self):
        self.assertTrue(self.names())
        for name in self.names():
            for suffix in (".onnx", ".json", ".parity.json"):
                self.assertTrue((self.models / f"{name}{suffix}").is_file(), f"{name}{suffix}")
        leftovers = [p.name for p in self.out.rglob("*") if p.name.endswith(".tmp")]
        self.assertEqual(leftovers, [])

    def test_cards_follow_the_contract(self):
        for name in self.names():
            task, source, kind = name.split("-")
            c = self.card(name)
            self.assertEqual(c["format"], 2)
            self.assertEqual((c["task"], c["source"], c["kind"]), (task, source, kind))
            self.assertEqual(c["name"], f"{task}-{source}-{kind}")
            self.assertEqual(c["file"], f"{name}.onnx")
            self.assertEqual(c["onnx_sha256"], hashlib.sha256((self.models / c["file"]).read_bytes()).hexdigest())
            self.assertEqual(c["opset"], 17)
            i = c["input"]
            self.assertEqual(i["features"], ["speed", "curvature", "radius", "angular_velocity"])
            self.assertEqual(i["rate_hz"], 22.0)
            if source == "flow":
                self.assertEqual(i["flow_method"], "farneback")
            else:
                self.assertNotIn("flow_method", i)
            if kind == "cnn_lstm":
                self.assertEqual((i["layout"], i["frames"], i["names"], i["dynamic_time"]),
                                 ("fixed32", 32, ["features"], False))
            else:
                self.assertEqual((i["layout"], i["frames"], i["names"], i["dynamic_time"]),
                                 ("padded132", 132, ["features", "mask", "state_h", "state_c"], True))
            self.assertEqual(c["output"]["name"], "probabilities")
            self.assertEqual(c["output"]["positive"], 1)
            self.assertEqual(c["output"]["classes"][1], task)
            nrm = c["normalisation"]
            self.assertTrue(nrm["baked_into_graph"])
            self.assertEqual(len(nrm["transform"]), 4)
            self.assertTrue(set(nrm["transform"]) <= {"identity", "log1p", "signed_log1p"})
            self.assertTrue(all(s > 0 for s in nrm["std"]))
            tr = c["training"]
            self.assertEqual(tr["data"], "synthetic")
            self.assertIn("not a reproduction", tr["note"])
            self.assertEqual(tr["dataset_sha256"], hashlib.sha256((self.data / "dataset.npz").read_bytes()).hexdigest())
            self.assertEqual(tr["subjects"], len(self.ds.subjects()))
            self.assertEqual(tr["seed"], 3)
            self.assertTrue(tr["quick"])
            self.assertEqual(tr["objective"], "every_frame" if kind == "lstm" else "final")
            sc = c["scores"]
            self.assertEqual(sc["folds"], 2)
            self.assertEqual(len(sc["fold_subjects"]), sc["folds"])
            for key in ("loso_test_accuracy", "loso_train_accuracy"):
                self.assertGreaterEqual(sc[key]["mean"], 0.0)
                self.assertLessEqual(sc[key]["mean"], 1.0)
                self.assertGreaterEqual(sc[key]["std"], 0.0)
            if kind == "cnn_lstm" and (task, source, kind) in K.PAPER:
                self.assertEqual(sc["paper"]["test_mean"], K.PAPER[(task, source, kind)][0])
            else:
                self.assertIsNone(sc["paper"])  # the every-moment LSTM is not the paper's
            if kind == "cnn_lstm":
                self.assertIsNone(c["early"])

    def test_one_card_gives_the_finals_and_the_lstm_the_partials(self):
        for task in K.TASKS:
            for source in self.ds.sources:
                cards = {k: self.card(f"{task}-{source}-{k}") for k in K.KINDS}
                finals = [k for k, c in cards.items() if c["role"]["final"]]
                self.assertEqual(len(finals), 1)
                self.assertEqual([k for k, c in cards.items() if c["role"]["partials"]], ["lstm"])
                acc = {k: c["scores"]["loso_test_accuracy"]["mean"] for k, c in cards.items()}
                self.assertEqual(acc[finals[0]], max(acc.values()))
                self.assertIn(f"{100 * acc[finals[0]]:.2f} % ({finals[0]})", cards[finals[0]]["role"]["final_reason"])
                for k, c in cards.items():
                    cal = c["calibration"]
                    if not (c["role"]["final"] or c["role"]["partials"]):
                        self.assertIsNone(cal)
                        continue
                    self.assertEqual(cal["method"], "platt")
                    self.assertEqual("final" in cal, c["role"]["final"])
                    self.assertEqual("partial" in cal, c["role"]["partials"])
                    for split in ("validation", "test"):
                        for frac, e in cal["ece"][split]:
                            self.assertTrue(0.0 < frac <= 1.0)
                            self.assertTrue(e is None or 0.0 <= e <= 1.0)
                    if "partial" in cal:
                        fm = [b["frames_max"] for b in cal["partial"]]
                        self.assertIsNone(fm[-1])
                        self.assertEqual(fm[:-1], sorted(fm[:-1]))
                        self.assertEqual([f for f, _ in cal["ece"]["test"]], [0.1, 0.3, 0.5, 0.7, 0.9, 1.0])

    def test_early_blocks_follow_the_contract(self):
        for name in self.names():
            c = self.card(name)
            if c["kind"] != "lstm":
                continue
            e = c["early"]
            self.assertEqual(e["rule"], "confidence_by_frames")
            self.assertEqual(e["target_precision"], 0.9)
            fm = [t["frames_max"] for t in e["thresholds"]]
            self.assertIsNone(fm[-1])
            self.assertEqual(fm, [b["frames_max"] for b in c["calibration"]["partial"]])
            for t in e["thresholds"]:
                self.assertTrue(t["threshold"] is None or 0.5 <= t["threshold"] <= 1.0)
            for split in ("validation", "test"):
                s = e[split]
                for key in ("precision", "answered", "mean_fraction", "mean_s_after_start", "mean_s_before_end",
                            "transports"):
                    self.assertIn(key, s)
                self.assertTrue(0.0 <= s["answered"] <= 1.0)
                if s["answers"]:
                    self.assertTrue(0.0 < s["mean_fraction"] <= 1.0)
                    self.assertGreaterEqual(s["mean_s_before_end"], 0.0)
            if all(t["threshold"] is None for t in e["thresholds"]):
                self.assertEqual(e["validation"]["answers"], 0)
            else:
                self.assertGreaterEqual(e["validation"]["precision"], 0.9)
            self.assertEqual([f for f, _ in e["accuracy_by_fraction"]], K.EARLY_FRACTIONS)
            ms = [m for m, _ in e["accuracy_by_ms"]]
            self.assertEqual(ms[:3], [100, 200, 300])
            for _, acc in e["accuracy_by_fraction"] + e["accuracy_by_ms"]:
                self.assertTrue(0.0 <= acc <= 1.0)

    def test_calibration_cases_replay_the_cards_calibration(self):
        for name in self.names():
            c = self.card(name)
            par = json.loads((self.models / f"{name}.parity.json").read_text())
            cal = c["calibration"]
            if cal is None:
                self.assertNotIn("calibration", par)
                continue
            cases = par["calibration"]
            # Up to 40 per role; a quick run's validation folds may hold fewer final answers than
            # that (19 in one run), and then every one of them is a case.
            self.assertGreaterEqual(len(cases), 10)
            self.assertEqual(any(k["k"] is None for k in cases), "final" in cal)
            self.assertEqual(any(k["k"] is not None for k in cases), "partial" in cal)
            for case in cases:
                if case["k"] is None:
                    a, b = cal["final"]["a"], cal["final"]["b"]
                else:
                    bucket = next(x for x in cal["partial"] if x["frames_max"] is None or case["k"] <= x["frames_max"])
                    a, b = bucket["a"], bucket["b"]
                q = min(max(case["p_raw"], 1e-6), 1 - 1e-6)
                want = 1 / (1 + math.exp(-(a * math.log(q / (1 - q)) + b)))
                self.assertAlmostEqual(case["p_calibrated"], want, places=12, msg=f"{name} {case}")

    def test_fusion_cards(self):
        for task in K.TASKS:
            c = json.loads((self.models / f"{task}-fused.json").read_text())
            self.assertEqual((c["format"], c["kind"], c["task"], c["rule"]), (2, "fusion", task, "mean"))
            self.assertEqual(c["sources"], ["mocap", "flow"])
            self.assertEqual(c["input"], {"flow_method": "farneback"})
            self.assertEqual(c["early"]["rule"], "confidence_by_frames")
            self.assertIsNone(c["early"]["thresholds"][-1]["frames_max"])
            self.assertTrue(0.0 <= c["scores"]["loso_test_accuracy"]["mean"] <= 1.0)
            self.assertEqual(c["validated_with"], {s: f"{task}-{s}-lstm" for s in K.SOURCES})

    def test_onnx_has_dynamic_batch_and_lstm_dynamic_time(self):
        rng = np.random.default_rng(0)
        for name in self.names():
            kind = name.split("-")[2]
            m = onnx.load(str(self.models / f"{name}.onnx"))
            dims = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim] for i in m.graph.input}
            sess = X.ort_session(self.models / f"{name}.onnx")
            if kind == "cnn_lstm":
                self.assertEqual(dims, {"features": ["batch", 32, 4]})
                for b in (1, 3, 64):
                    x = rng.gamma(2.0, 50.0, (b, 32, 4)).astype(np.float32)
                    p = sess.run(["probabilities"], {"features": x})[0]
                    self.assertEqual(p.shape, (b, 2))
                    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-5)
            else:
                self.assertEqual(dims, {"features": ["batch", "time", 4], "mask": ["batch", "time"],
                                        "state_h": [1, "batch", 64], "state_c": [1, "batch", 64]})
                for b, t in ((1, 1), (1, 17), (5, 60), (2, 132), (1, 200)):
                    x = rng.gamma(2.0, 50.0, (b, t, 4)).astype(np.float32)
                    p = sess.run(["probabilities"], X.with_zero_state(
                        sess, {"features": x, "mask": np.ones((b, t), np.float32)}))[0]
                    self.assertEqual(p.shape, (b, 2))
                    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-5)

    def test_lstm_onnx_gives_the_same_answer_padded_or_not(self):
        for name in self.names():
            if not name.endswith("-lstm"):
                continue
            source = name.split("-")[1]
            sess = X.ort_session(self.models / f"{name}.onnx")
            rows = np.flatnonzero(self.ds[f"{source}_ok"])[:4]
            feats = self.ds[f"{source}_padded"][rows]
            mask = self.ds[f"{source}_mask"][rows].astype(np.float32)
            padded = sess.run(["probabilities"], X.with_zero_state(sess, {"features": feats, "mask": mask}))[0]
            for i, r in enumerate(rows):
                n = int(self.ds[f"{source}_frames"][r])
                alone = sess.run(["probabilities"], X.with_zero_state(
                    sess, {"features": feats[i:i + 1, :n], "mask": np.ones((1, n), np.float32)}))[0]
                np.testing.assert_allclose(alone[0], padded[i], atol=1e-5, rtol=0)
                # Fed in pieces of 4 frames, the state carried from piece to piece: the same answer.
                unit = sess.get_inputs()[2].shape[2]
                h = c = np.zeros((1, 1, unit), np.float32)
                for t in range(0, n, 4):
                    piece = feats[i:i + 1, t:min(n, t + 4)]
                    p, h, c = sess.run(None, {"features": piece, "mask": np.ones(piece.shape[:2], np.float32),
                                              "state_h": h, "state_c": c})
                np.testing.assert_allclose(p[0], padded[i], atol=1e-5, rtol=0)

    def test_parity_vectors_replay_through_onnxruntime(self):
        for name in self.names():
            kind = name.split("-")[2]
            par = json.loads((self.models / f"{name}.parity.json").read_text())
            self.assertEqual(par["model"], f"{name}.onnx")
            self.assertEqual(par["format"], 1)
            self.assertLessEqual(par["tolerance"], 1e-5)
            sess = X.ort_session(self.models / par["model"])
            shapes = []
            for case in par["cases"]:
                inputs = {k: np.array(v["data"], np.float32).reshape(v["shape"]) for k, v in case["inputs"].items()}
                want = np.array(case["probabilities"]["data"], np.float32).reshape(case["probabilities"]["shape"])
                got = sess.run(["probabilities"], X.with_zero_state(sess, inputs))[0]
                np.testing.assert_allclose(got, want, atol=1e-5, rtol=0, err_msg=f"{name} {case['name']}")
                shapes.append(tuple(inputs["features"].shape))
            batches = {s[0] for s in shapes}
            self.assertTrue({1, 64} <= batches, f"{name}: batches {batches}")
            if kind == "lstm":
                unpadded = [s[1] for s, c in zip(shapes, par["cases"]) if "unpadded" in c["name"]]
                self.assertTrue(any(t < 132 for t in unpadded) and len(set(unpadded)) >= 3, unpadded)

    def test_reports_have_every_analysis_and_real_pngs(self):
        rep = self.out / "reports"
        text = (rep / "README.md").read_text()
        for a in D.ANALYSES:
            self.assertIn(a.title, text)
        self.assertIn("91.68 ± 5.00", text)
        self.assertIn("not given here", text)
        self.assertIn("prefix baseline", text)
        self.assertIn("data-online", text)  # --also-evaluate
        pngs = sorted(rep.glob("*.png"))
        self.assertGreaterEqual(len(pngs), 8)
        for name in ("reliability-careful.png", "early-careful.png", "reliability-heavy.png"):
            self.assertIn(name, [p.name for p in pngs])
        for p in pngs:
            head = p.read_bytes()[:24]
            self.assertEqual(head[:8], b"\x89PNG\r\n\x1a\n", p.name)
            w, h = struct.unpack(">II", head[16:24])
            self.assertGreater(w, 200)
            self.assertGreater(h, 150)
            self.assertIn(p.name, text)
        res = json.loads((rep / "results.json").read_text())
        self.assertEqual(res["dataset_sha256"], self.ds.sha256)
        for entry in res["analyses"].values():
            for v in entry.values():
                for split in ("train", "test"):
                    self.assertTrue(0.0 <= v[split]["mean"] <= 1.0)
        self.assertIn("careful-mocap-data-online", res["other"])

    def test_quick_run_never_touches_the_repository(self):
        self.assertNotIn("published", self.log)


class DatasetErrors(unittest.TestCase):
    """A bad dataset names the file and the field."""

    @classmethod
    def setUpClass(cls):
        cls.work = Path(tempfile.mkdtemp(prefix="careful-train-ds-", dir=_WORK))
        src = dataset_dir()
        with np.load(src / "dataset.npz") as z:
            cls.arrays = {k: z[k] for k in z.files}
        cls.meta = json.loads((src / "dataset.json").read_text())

    def write(self, arrays, meta=None, fix_sha=True):
        d = Path(tempfile.mkdtemp(dir=self.work))
        np.savez(d / "dataset.npz", **arrays)
        meta = dict(self.meta if meta is None else meta)
        if fix_sha:
            sha = hashlib.sha256((d / "dataset.npz").read_bytes()).hexdigest()
            for k in list(meta):
                if "sha256" in k:
                    meta[k] = sha
        (d / "dataset.json").write_text(json.dumps(meta))
        return d

    def error(self, d) -> str:
        with self.assertRaises(K.TrainError) as cm:
            D.load_dataset(d)
        return str(cm.exception)

    def test_the_builder_output_loads(self):
        ds = D.load_dataset(self.write(self.arrays))
        self.assertGreater(ds.rows, 0)
        # The builder says which flow its flow rows come from; the default is Farneback's.
        self.assertEqual(self.meta["flow_method"], "farneback")
        self.assertEqual(D.model_name("heavy", "flow", "lstm", ds), "heavy-flow-lstm")
        self.assertEqual(FU.fusion_name("heavy", ds), "heavy-fused")

    def test_the_flow_method_names_the_flow_models(self):
        ds = D.load_dataset(self.write(self.arrays, dict(self.meta, flow_method="dis")))
        self.assertEqual(D.model_name("heavy", "flow", "lstm", ds), "heavy-flow-dis-lstm")
        self.assertEqual(D.model_name("heavy", "mocap", "lstm", ds), "heavy-mocap-lstm")
        self.assertEqual(FU.fusion_name("careful", ds), "careful-fused-dis")
        old = dict(self.meta)
        del old["flow_method"]
        self.assertEqual(D.flow_method(D.load_dataset(self.write(self.arrays, old))), "farneback")

    def test_an_unknown_flow_method_is_refused(self):
        msg = self.error(self.write(self.arrays, dict(self.meta, flow_method="horn_schunck")))
        self.assertIn("`flow_method`", msg)
        self.assertIn("horn_schunck", msg)

    def test_missing_array(self):
        a = dict(self.arrays)
        del a["heavy"]
        self.assertIn("`heavy` missing", self.error(self.write(a)))

    def test_wrong_dtype(self):
        a = dict(self.arrays)
        a["mocap_fixed"] = a["mocap_fixed"].astype(np.float64)
        msg = self.error(self.write(a))
        self.assertIn("`mocap_fixed`", msg)
        self.assertIn("float64", msg)

    def test_checksum_mismatch(self):
        meta = dict(self.meta)
        keys = [k for k in meta if "sha256" in k]
        if not keys:
            self.skipTest("dataset.json has no SHA-256 field")
        d = self.write(self.arrays, fix_sha=False)
        meta[keys[0]] = "0" * 64
        (d / "dataset.json").write_text(json.dumps(meta))
        self.assertIn(f"`{keys[0]}`", self.error(d))

    def test_mask_with_a_hole(self):
        a = dict(self.arrays)
        m = a["mocap_mask"].copy()
        r = int(np.flatnonzero(a["mocap_ok"] & (a["mocap_frames"] > 3))[0])
        m[r, 1] = False
        a["mocap_mask"] = m
        msg = self.error(self.write(a))
        self.assertIn(f"row {r}", msg)
        self.assertIn("mocap_mask", msg)

    def test_absent_rows_must_have_an_empty_mask(self):
        a = dict(self.arrays)
        ok = a["flow_ok"].copy()
        ok[0] = False
        a["flow_ok"] = ok
        msg = self.error(self.write(a))
        self.assertIn("row 0: `flow_ok` is false", msg)

    def test_a_source_without_transports_is_skipped(self):
        a = dict(self.arrays)
        a["flow_ok"] = np.zeros_like(a["flow_ok"])
        for k in ("fixed", "padded", "mask", "frames"):
            a[f"flow_{k}"] = np.zeros_like(a[f"flow_{k}"])
        ds = D.load_dataset(self.write(a))
        self.assertEqual(ds.sources, ["mocap"])


if __name__ == "__main__":
    unittest.main()
