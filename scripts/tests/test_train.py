"""Tests of scripts/train.py: its pure parts, and a `--quick` run on a dataset the Rust builder wrote.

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

import train as T  # noqa: E402

T.import_torch(1)
import onnx  # noqa: E402
import torch  # noqa: E402

NAMES = [f"{task}-{source}-{kind}" for task in T.TASKS for source in T.SOURCES for kind in T.KINDS]


class PureParts(unittest.TestCase):
    """Functions whose answers are known by hand."""

    def test_frames_after_ms_counts_whole_22hz_frames(self):
        self.assertEqual(T.frames_after_ms(100), 2)  # 2.2 frames
        self.assertEqual(T.frames_after_ms(40), 1)  # less than one frame: at least 1
        self.assertEqual(T.frames_after_ms(1000), 22)
        self.assertEqual(T.frames_after_ms(500), 11)

    def test_frames_after_fraction_rounds_up_and_keeps_one(self):
        n = np.array([33, 10, 1])
        self.assertEqual(T.frames_after_fraction(0.1, n).tolist(), [4, 1, 1])
        self.assertEqual(T.frames_after_fraction(0.5, n).tolist(), [17, 5, 1])
        self.assertEqual(T.frames_after_fraction(1.0, n).tolist(), [33, 10, 1])

    def test_split_validation_is_stratified_disjoint_and_seeded(self):
        rows = np.arange(100, 200)
        y = np.zeros(300, np.int64)
        y[150:200] = 1
        fit, val = T.split_validation(rows, y, 0.2, seed=7)
        self.assertEqual(len(np.intersect1d(fit, val)), 0)
        self.assertEqual(sorted(np.concatenate([fit, val]).tolist()), rows.tolist())
        self.assertEqual(int((y[val] == 0).sum()), 10)
        self.assertEqual(int((y[val] == 1).sum()), 10)
        fit2, val2 = T.split_validation(rows, y, 0.2, seed=7)
        self.assertEqual(val.tolist(), val2.tolist())
        _, val3 = T.split_validation(rows, y, 0.2, seed=8)
        self.assertNotEqual(val.tolist(), val3.tolist())

    def test_first_crossing_finds_the_first_confident_frame(self):
        p = np.full((2, T.PADDED_FRAMES), np.nan, np.float32)
        p[0, :5] = [0.5, 0.6, 0.2, 0.05, 0.9]  # confidence 0.5, 0.6, 0.8, 0.95, 0.9
        p[1, :3] = [0.5, 0.55, 0.6]
        k, q = T.first_crossing(p, np.array([5, 3]), 0.8)
        self.assertEqual(k.tolist(), [3, 0])
        self.assertAlmostEqual(float(q[0]), 0.2, places=6)
        self.assertTrue(np.isnan(q[1]))

    def test_threshold_is_the_lowest_that_keeps_ninety_percent(self):
        # 40 rows; each row's confidence climbs to its final value. Rows whose answer is wrong
        # only ever reach 0.7 confidence, so thresholds above 0.7 are always right.
        rng = np.random.default_rng(3)
        n = np.full(40, 10)
        y = rng.integers(0, 2, 40)
        p = np.full((40, T.PADDED_FRAMES), np.nan, np.float32)
        for i in range(40):
            wrong = i < 8
            final_conf = 0.7 if wrong else 0.97
            conf = np.linspace(0.5, final_conf, 10)
            side = (1 - y[i]) if wrong else y[i]
            p[i, :10] = np.where(side == 1, conf, 1 - conf)
        chosen = T.choose_threshold(p, n, y)
        self.assertIsNotNone(chosen)
        t, stats = chosen
        self.assertGreaterEqual(stats["precision"], 0.9)
        self.assertLessEqual(t, 0.71)  # 8 wrong of 40 at most -> 0.8 precision: below 0.7 it fails
        lower = T.early_stats(p, n, y, round(t - 0.01, 2))
        self.assertLess(lower["precision"], 0.9)

    def test_threshold_is_none_when_nothing_is_right_often_enough(self):
        n = np.full(30, 6)
        y = np.zeros(30, np.int64)
        p = np.full((30, T.PADDED_FRAMES), np.nan, np.float32)
        p[:, :6] = 0.9  # confident and always wrong
        self.assertIsNone(T.choose_threshold(p, n, y))

    def test_fusion_rules(self):
        a, b = np.array([0.9, 0.2]), np.array([0.6, 0.4])
        np.testing.assert_allclose(T.fuse(a, b, "mean"), [0.75, 0.3])
        np.testing.assert_allclose(T.fuse(a, b, "product"), [0.54 / (0.54 + 0.04), 0.08 / (0.08 + 0.48)])

    def test_name_lists_accept_known_names_only(self):
        parse = T._names(["careful", "heavy"])
        self.assertEqual(parse("careful, heavy"), ["careful", "heavy"])
        for bad in ("careful,weight", "", ","):
            with self.assertRaises(Exception):
                parse(bad)

    def test_the_note_never_claims_a_calibration_by_default(self):
        self.assertNotIn("calibrated", T.data_note("synthetic", None))
        self.assertIn("not a reproduction", T.data_note("synthetic", None))
        self.assertTrue(T.data_note("synthetic", "NOT yet calibrated").endswith(". NOT yet calibrated"))
        self.assertEqual(T.data_note("recorded", None), "recorded data")

    def test_bad_options_are_refused_before_any_work(self):
        for argv in (["x", "--out", "y", "--folds", "0"], ["x", "--out", "y", "--analyses", "nope"],
                     ["x", "--out", "y", "--sources", "camera"], ["x", "--out", "y", "--reports-subdir", "../z"]):
            with self.assertRaises(SystemExit, msg=argv):
                with open(os.devnull, "w") as null, contextlib.redirect_stderr(null):
                    T.main(argv)


class Networks(unittest.TestCase):
    """Properties of the networks that the ONNX contract relies on."""

    def lstm(self):
        torch.manual_seed(0)
        m = T.build_model("lstm", T.Config(), [100.0, 0.1, 5.0, 0.2], [50.0, 0.2, 2.0, 0.3])
        return m.eval()

    def test_lstm_reads_the_last_real_frame_whatever_the_padding(self):
        m = self.lstm()
        x = torch.rand(3, 20, 4) * torch.tensor([500.0, 0.5, 1e3, 2.0])
        lengths = [20, 7, 1]
        pad = torch.zeros(3, T.PADDED_FRAMES, 4)
        mask = torch.zeros(3, T.PADDED_FRAMES)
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

    def test_normalisation_is_the_logs_then_standardisation(self):
        norm = T.Normalise([False, True, True, True], [1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 5.0, 0.5])
        x = torch.tensor([[[5.0, 9.0, 99.0, 0.0]]])
        want = torch.tensor([[[(5 - 1) / 2, (np.log(10) - 2) / 4, (np.log(100) - 3) / 5, (0 - 4) / 0.5]]])
        torch.testing.assert_close(norm(x), want.float())

    def test_log1p_exact_keeps_the_digits_that_log_of_one_plus_x_loses(self):
        x = torch.tensor([0.0, 1e-9, 3e-8, 1e-6, 1.234e-3, 0.05, 0.7, 3.0, 250.0, 1e4], dtype=torch.float32)
        want = np.log1p(x.double().numpy())
        exact = T.log1p_exact(x).double().numpy()
        naive = torch.log(1 + x).double().numpy()
        rel = lambda a: np.abs(a - want)[1:] / want[1:]
        self.assertLess(rel(exact).max(), 4 * 2.0 ** -24)
        self.assertGreater(rel(naive).max(), 1e-3)  # what the exporter's Log(1 + x) gave
        self.assertEqual(float(T.log1p_exact(x)[0]), 0.0)

    def test_exact_log1p_graph_rewrites_an_old_export_once(self):
        class Old(torch.nn.Module):
            def forward(self, x):
                return torch.log1p(x)

        buf = io.BytesIO()
        torch.onnx.export(Old(), (torch.zeros(2, 5),), buf, input_names=["x"], output_names=["y"],
                          dynamic_axes={"x": {0: "b"}}, opset_version=T.OPSET, dynamo=False)
        new, n = T.exact_log1p_graph(buf.getvalue())
        self.assertEqual(n, 1)
        onnx.checker.check_model(onnx.load_from_string(new))
        again, n2 = T.exact_log1p_graph(new)
        self.assertEqual((n2, again), (0, new))
        x = np.array([[0.0, 1e-7, 2e-4, 0.3, 900.0]] * 2, np.float32)
        run = lambda b: T.ort_session(b).run(None, {"x": x})[0]
        want = np.log1p(x.astype(np.float64))
        self.assertGreater(np.abs(run(buf.getvalue()) - want)[:, 1:].max() / want[0, 1], 1e-2)
        np.testing.assert_allclose(run(new), want, rtol=4 * 2.0 ** -24, atol=0)

    def test_cnn_lstm_reads_four_subsequences_of_eight_frames(self):
        # Changing frames 8..31 must leave the convolution output of sub-sequence 0 alone.
        torch.manual_seed(1)
        m = T.build_model("cnn_lstm", T.Config(), [0.0] * 4, [1.0] * 4).eval()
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
        x = rng.gamma(2.0, 1.0, (n, T.PADDED_FRAMES, 4)).astype(np.float32)
        frames = rng.integers(5, 30, n)
        mask = (np.arange(T.PADDED_FRAMES)[None, :] < frames[:, None]).astype(np.float32)
        inp = T.Inputs(x=x, mask=mask, frames=frames, ok=np.ones(n, bool))
        y = rng.integers(0, 2, n)
        cfg = T.Config(epochs_max=2)
        rows = np.arange(n)
        a = T.fit_model("lstm", inp, y, rows[:36], rows[36:], cfg, seed=5)
        b = T.fit_model("lstm", inp, y, rows[:36], rows[36:], cfg, seed=5)
        for k, v in a.model.state_dict().items():
            torch.testing.assert_close(v, b.model.state_dict()[k], rtol=0, atol=0)
        self.assertEqual(a.history, b.history)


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
    """A small synthetic experiment through the real builder: careful synth, then careful dataset."""
    exe = careful_bin()
    probe = subprocess.run([str(exe), "dataset", "--help"], capture_output=True, text=True)
    if probe.returncode != 0 and "unrecognized subcommand" in probe.stderr:
        raise unittest.SkipTest(f"{exe} has no `dataset` command yet (the Rust builder of issue 8)")
    sessions, data = work / "sessions", work / "data"
    # 3 subjects, trials 17-48 (10 transports per class and subject), with the camera for the flow.
    for cmd in ([exe, "synth", "--subjects", "3", "--seed", "1", "--trials", "17-48", "--camera",
                 "--camera-format", "jpg", "--out", sessions],
                [exe, "dataset", sessions, "--out", data]):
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
                            "--quick", "--seed", "3"], capture_output=True, text=True)
        cls.log = r.stderr
        if r.returncode != 0:
            raise RuntimeError(f"train.py --quick failed ({r.returncode}):\n{r.stderr[-4000:]}")
        cls.models = cls.out / "models"
        cls.ds = T.load_dataset(cls.data)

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
            self.assertEqual(c["format"], 1)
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
            sc = c["scores"]
            self.assertEqual(sc["folds"], 2)
            self.assertEqual(len(sc["fold_subjects"]), sc["folds"])
            for key in ("loso_test_accuracy", "loso_train_accuracy"):
                self.assertGreaterEqual(sc[key]["mean"], 0.0)
                self.assertLessEqual(sc[key]["mean"], 1.0)
                self.assertGreaterEqual(sc[key]["std"], 0.0)
            if (task, source, kind) in T.PAPER:
                self.assertEqual(sc["paper"]["test_mean"], T.PAPER[(task, source, kind)][0])
            else:
                self.assertIsNone(sc["paper"])
            if kind == "cnn_lstm":
                self.assertIsNone(c["early"])
                continue
            e = c["early"]
            self.assertEqual([f for f, _ in e["accuracy_by_fraction"]], T.EARLY_FRACTIONS)
            ms = [m for m, _ in e["accuracy_by_ms"]]
            self.assertEqual(ms[:3], [100, 200, 300])
            for _, acc in e["accuracy_by_fraction"] + e["accuracy_by_ms"]:
                self.assertTrue(0.0 <= acc <= 1.0)
            if e["threshold"] is not None:
                self.assertTrue(0.5 <= e["threshold"] <= 1.0)
                self.assertGreaterEqual(e["precision_at_threshold"], 0.9)
                self.assertTrue(0.0 < e["reached_fraction"] <= 1.0)
                self.assertGreater(e["mean_time_to_threshold_s"], 0.0)
                self.assertTrue(0.0 < e["mean_fraction_to_threshold"] <= 1.0)

    def test_full_transport_early_answer_is_the_final_answer(self):
        # 100 % of the transport is the whole transport: the same accuracy as the LOSO test score.
        for name in self.names():
            c = self.card(name)
            if c["kind"] == "lstm":
                self.assertAlmostEqual(c["early"]["accuracy_by_fraction"][-1][1],
                                       c["scores"]["loso_test_accuracy"]["mean"], places=6)

    def test_onnx_has_dynamic_batch_and_lstm_dynamic_time(self):
        rng = np.random.default_rng(0)
        for name in self.names():
            kind = name.split("-")[2]
            m = onnx.load(str(self.models / f"{name}.onnx"))
            dims = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim] for i in m.graph.input}
            sess = T.ort_session(self.models / f"{name}.onnx")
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
                    p = sess.run(["probabilities"], T.with_zero_state(
                        sess, {"features": x, "mask": np.ones((b, t), np.float32)}))[0]
                    self.assertEqual(p.shape, (b, 2))
                    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-5)

    def test_lstm_onnx_gives_the_same_answer_padded_or_not(self):
        for name in self.names():
            if not name.endswith("-lstm"):
                continue
            source = name.split("-")[1]
            sess = T.ort_session(self.models / f"{name}.onnx")
            rows = np.flatnonzero(self.ds[f"{source}_ok"])[:4]
            feats = self.ds[f"{source}_padded"][rows]
            mask = self.ds[f"{source}_mask"][rows].astype(np.float32)
            padded = sess.run(["probabilities"], T.with_zero_state(sess, {"features": feats, "mask": mask}))[0]
            for i, r in enumerate(rows):
                n = int(self.ds[f"{source}_frames"][r])
                alone = sess.run(["probabilities"], T.with_zero_state(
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
            self.assertLessEqual(par["tolerance"], 1e-5)
            sess = T.ort_session(self.models / par["model"])
            shapes = []
            for case in par["cases"]:
                inputs = {k: np.array(v["data"], np.float32).reshape(v["shape"]) for k, v in case["inputs"].items()}
                want = np.array(case["probabilities"]["data"], np.float32).reshape(case["probabilities"]["shape"])
                got = sess.run(["probabilities"], T.with_zero_state(sess, inputs))[0]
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
        for a in T.ANALYSES:
            self.assertIn(a.title, text)
        self.assertIn("91.68 ± 5.00", text)
        self.assertIn("not given here", text)
        pngs = sorted(rep.glob("*.png"))
        self.assertGreaterEqual(len(pngs), 6)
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
        with self.assertRaises(T.TrainError) as cm:
            T.load_dataset(d)
        return str(cm.exception)

    def test_the_builder_output_loads(self):
        ds = T.load_dataset(self.write(self.arrays))
        self.assertGreater(ds.rows, 0)
        # The builder says which flow its flow rows come from; the default is Farneback's.
        self.assertEqual(self.meta["flow_method"], "farneback")
        self.assertEqual(T.model_name("heavy", "flow", "lstm", ds), "heavy-flow-lstm")

    def test_the_flow_method_names_the_flow_models(self):
        ds = T.load_dataset(self.write(self.arrays, dict(self.meta, flow_method="dis")))
        self.assertEqual(T.model_name("heavy", "flow", "lstm", ds), "heavy-flow-dis-lstm")
        self.assertEqual(T.model_name("heavy", "mocap", "lstm", ds), "heavy-mocap-lstm")
        old = dict(self.meta)
        del old["flow_method"]
        self.assertEqual(T.flow_method(T.load_dataset(self.write(self.arrays, old))), "farneback")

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
        ds = T.load_dataset(self.write(a))
        self.assertEqual(ds.sources, ["mocap"])


if __name__ == "__main__":
    unittest.main()
