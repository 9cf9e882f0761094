#!/usr/bin/env python3
"""Trains the paper's classifiers on a `careful dataset` folder, evaluates them leave-one-subject-out,
and exports the final models to ONNX with their cards (docs/models.md is the contract).

    scripts/train.py DATASET_DIR --out DIR [--quick] [--seed N] [--threads N] [--jobs N] [--no-publish]
                     [--folds N] [--analyses KEY,...] [--sources SRC,...] [--export SRC,...]
                     [--note TEXT] [--reports-subdir NAME]

DATASET_DIR holds `dataset.npz` and `dataset.json` as `careful dataset` writes them. Into DIR go
`models/` (per task, source and kind: `NAME.onnx`, its card `NAME.json`, and `NAME.parity.json`, the
inputs and PyTorch outputs a Rust test replays through ONNX Runtime) and `reports/` (Markdown, PNG,
`results.json`). A full run (without `--quick`) also publishes both into the repository's `models/` and
`reports/` unless `--no-publish` is given. `--quick` is a smoke run of a minute or two: two folds, few
epochs, a subset of the rows; it still exports, checks and writes everything (never publishes).

PyTorch is for training only: install it with `scripts/setup.sh --train` (the service and the demo run
the exported models through ONNX Runtime and never need it).

Method (the paper's, Lastrico et al. 2020; where it gives no number, the choice is ours and the card
records it): CNN-LSTM-DNN on the 32-frame form (4 sub-sequences of 8 frames, two time-distributed 1-D
convolutions with L1/L2, max-pool, LSTM 100, dense 100 with L2, dropout 0.5) and LSTM-DNN on the masked
variable-length form (LSTM 64, dense 32, dropout 0.5); Adam, batch 16, cross-entropy, 20 % of each
training fold (stratified by class) for validation, early stopping on the validation loss with patience 5
(best weights kept), leave-one-subject-out over all subjects.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import io
import json
import math
import os
import shutil
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent

FEATURES = ["speed", "curvature", "radius", "angular_velocity"]
# Curvature, radius and angular velocity span many decades (curvature is capped at 1e6, the radius at
# 1e4): a log keeps their standardised values in a range the networks can use. All four are >= 0.
TRANSFORMS = ["identity", "log1p", "log1p", "log1p"]
RATE_HZ = 22.0
FIXED_FRAMES = 32
PADDED_FRAMES = 132
SUBSEQUENCES = 4  # the CNN-LSTM reads the 32 frames as 4 sub-sequences of 8
TASKS = ("careful", "heavy")
SOURCES = ("mocap", "flow")
KINDS = ("cnn_lstm", "lstm")
CLASSES = {"careful": ["not_careful", "careful"], "heavy": ["light", "heavy"]}
KIND_LAYOUT = {"cnn_lstm": "fixed32", "lstm": "padded132"}
KIND_TITLE = {"cnn_lstm": "CNN-LSTM", "lstm": "LSTM"}
SOURCE_TITLE = {"mocap": "MoCap", "flow": "Optical flow", "fused": "Fused"}
OPSET = 17
PARITY_TOLERANCE = 1e-5
EARLY_TARGET = 0.9
EARLY_FRACTIONS = [round(0.1 * i, 1) for i in range(1, 11)]
# Whether the synthetic experiment matches the paper's difficulty is measured, not assumed: a run says
# so with --note (the card's and the report's note), never this default.
SYNTHETIC_NOTE = "synthetic experiment (careful synth); not a reproduction of the paper's result"

# The paper's test accuracy (LOSO, %), as far as we have it. Everything else: "not given here".
PAPER = {
    ("careful", "mocap", "cnn_lstm"): (91.68, 5.00, "Table 3"),
    ("careful", "flow", "cnn_lstm"): (90.54, 6.56, "Table 3"),
    ("careful", "mocap", "lstm"): (95.17, 5.56, "Table 3"),
    ("careful", "flow", "lstm"): (88.38, 8.68, "Table 3"),
    ("heavy", "mocap", "cnn_lstm"): (61.83, 7.16, "Table 5"),
    ("heavy", "flow", "cnn_lstm"): (54.47, 4.29, "Table 5"),
}


class TrainError(Exception):
    """A problem with the input or the environment, reported as one clear line."""


# ---------------------------------------------------------------------------------------------
# Configuration


@dataclasses.dataclass(frozen=True)
class Config:
    """Every knob of a run; the card records the ones that shape a model."""

    seed: int = 1
    threads: int = 1
    quick: bool = False
    epochs_max: int = 100
    patience: int = 5
    batch: int = 16
    learning_rate: float = 1e-3
    validation_fraction: float = 0.2
    conv_filters: int = 64
    conv_kernel: int = 3
    conv_l1: float = 1e-4
    conv_l2: float = 1e-3
    dense_l2: float = 1e-3
    dropout: float = 0.5
    cnn_lstm_units: int = 100
    cnn_dense_units: int = 100
    lstm_units: int = 64
    lstm_dense_units: int = 32
    max_folds: int | None = None  # quick or --folds: only the first this many LOSO folds
    max_train_rows: int | None = None  # quick: a subset of each training fold

    def hyperparameters(self) -> dict:
        """The settings that define the networks and their training (for the card)."""
        keys = ["epochs_max", "patience", "batch", "learning_rate", "validation_fraction", "conv_filters",
                "conv_kernel", "conv_l1", "conv_l2", "dense_l2", "dropout", "cnn_lstm_units",
                "cnn_dense_units", "lstm_units", "lstm_dense_units"]
        return {k: getattr(self, k) for k in keys}


def quick_config(seed: int, threads: int) -> Config:
    """The smoke run: two folds, a few epochs on a subset, all code paths."""
    return Config(seed=seed, threads=threads, quick=True, epochs_max=3, patience=2, max_folds=2,
                  max_train_rows=96)


# ---------------------------------------------------------------------------------------------
# Dataset


# array name -> (dtype, shape with N for the rows)
_PER_SOURCE = {
    "fixed": (np.float32, ("N", FIXED_FRAMES, 4)),
    "padded": (np.float32, ("N", PADDED_FRAMES, 4)),
    "mask": (np.bool_, ("N", PADDED_FRAMES)),
    "frames": (np.int32, ("N",)),
    "ok": (np.bool_, ("N",)),
    "start": (np.float64, ("N",)),
    "end": (np.float64, ("N",)),
}
_COMMON = {
    "careful": (np.int8, ("N",)),
    "heavy": (np.int8, ("N",)),
    "subject": (np.int32, ("N",)),
    "trial": (np.int32, ("N",)),
    "direction": (np.int8, ("N",)),
    "shelf_level": (np.int8, ("N",)),
    "shelf_position": (np.int8, ("N",)),
}


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


FLOW_METHODS = ("farneback", "dis")  # `careful dataset --flow`, src/flow.rs FlowMethod


@dataclasses.dataclass
class Dataset:
    """The arrays of `dataset.npz`, checked against docs/models.md."""

    path: Path
    sha256: str
    arrays: dict
    meta: dict
    sources: list  # sources with at least one transport

    @property
    def rows(self) -> int:
        """Number of transports (rows)."""
        return len(self.arrays["subject"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def subjects(self) -> list:
        """The subject numbers present, ascending."""
        return sorted(int(s) for s in np.unique(self.arrays["subject"]))


def load_dataset(folder: Path) -> Dataset:
    """Opens DATASET_DIR/dataset.npz and dataset.json and checks every array against the contract."""
    npz_path = folder / "dataset.npz"
    json_path = folder / "dataset.json"
    for p in (npz_path, json_path):
        if not p.is_file():
            raise TrainError(f"{p}: not found (write it with `careful dataset SESSIONS --out {folder}`)")
    try:
        meta = json.loads(json_path.read_text())
    except (OSError, ValueError) as e:
        raise TrainError(f"{json_path}: not valid JSON: {e}") from e
    if not isinstance(meta, dict):
        raise TrainError(f"{json_path}: expected a JSON object at the top")
    if meta.get("flow_method", "farneback") not in FLOW_METHODS:
        raise TrainError(f"{json_path}: field `flow_method` is {meta['flow_method']!r}, "
                         f"expected one of {', '.join(FLOW_METHODS)}")
    sha = sha256_file(npz_path)
    for key, value in meta.items():
        if "sha256" in key and isinstance(value, str) and value.lower() != sha:
            raise TrainError(f"{json_path}: field `{key}` is {value} but {npz_path} has SHA-256 {sha}")
    try:
        with np.load(npz_path, allow_pickle=False) as z:
            raw = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise TrainError(f"{npz_path}: cannot be read by numpy.load: {e}") from e
    if "subject" not in raw:
        raise TrainError(f"{npz_path}: array `subject` missing")
    n = len(raw["subject"])
    if n == 0:
        raise TrainError(f"{npz_path}: no rows")

    def check(name, dtype, shape):
        if name not in raw:
            raise TrainError(f"{npz_path}: array `{name}` missing")
        a = raw[name]
        want = tuple(n if s == "N" else s for s in shape)
        if a.dtype != np.dtype(dtype):
            raise TrainError(f"{npz_path}: array `{name}` has dtype {a.dtype}, expected {np.dtype(dtype)}")
        if a.shape != want:
            raise TrainError(f"{npz_path}: array `{name}` has shape {a.shape}, expected {want}")

    for name, (dtype, shape) in _COMMON.items():
        check(name, dtype, shape)
    sources = []
    for src in SOURCES:
        names = [f"{src}_{k}" for k in _PER_SOURCE]
        present = [nm for nm in names if nm in raw]
        if not present:
            continue
        for k, (dtype, shape) in _PER_SOURCE.items():
            check(f"{src}_{k}", dtype, shape)
        ok = raw[f"{src}_ok"]
        frames = raw[f"{src}_frames"]
        mask = raw[f"{src}_mask"]
        if np.any(frames[ok] < 1) or np.any(frames[ok] > PADDED_FRAMES):
            bad = int(np.flatnonzero(ok & ((frames < 1) | (frames > PADDED_FRAMES)))[0])
            raise TrainError(f"{npz_path}: row {bad}: `{src}_frames` = {frames[bad]}, expected 1..{PADDED_FRAMES}")
        counts = mask.sum(axis=1)
        expected_mask = np.arange(PADDED_FRAMES)[None, :] < np.where(ok, frames, 0)[:, None]
        if not np.array_equal(mask, expected_mask):
            bad = int(np.flatnonzero(np.any(mask != expected_mask, axis=1))[0])
            if not ok[bad]:
                raise TrainError(f"{npz_path}: row {bad}: `{src}_ok` is false but `{src}_mask` marks "
                                 f"{counts[bad]} real frames")
            raise TrainError(f"{npz_path}: row {bad}: `{src}_mask` is not {frames[bad]} ones (`{src}_frames`) "
                             f"then zeros (it marks {counts[bad]} frames; padding only at the end)")
        for k in ("fixed", "padded"):
            a = raw[f"{src}_{k}"][ok]
            if not np.all(np.isfinite(a)):
                bad = int(np.flatnonzero(ok)[np.flatnonzero(~np.isfinite(a).all(axis=(1, 2)))[0]])
                raise TrainError(f"{npz_path}: row {bad}: `{src}_{k}` holds a non-finite value")
            if np.any(a < 0):
                bad = int(np.flatnonzero(ok)[np.flatnonzero((a < 0).any(axis=(1, 2)))[0]])
                raise TrainError(f"{npz_path}: row {bad}: `{src}_{k}` holds a negative feature "
                                 "(all four are magnitudes)")
        if ok.any():
            sources.append(src)
    for name in ("careful", "heavy", "direction", "shelf_level"):
        vals = set(np.unique(raw[name]).tolist())
        if not vals <= {0, 1}:
            raise TrainError(f"{npz_path}: array `{name}` holds {sorted(vals)}, expected 0 and 1")
    if not sources:
        raise TrainError(f"{npz_path}: neither MoCap nor flow arrays with a transport")
    return Dataset(path=npz_path, sha256=sha, arrays=raw, meta=meta, sources=sources)


# ---------------------------------------------------------------------------------------------
# Models (torch imported lazily so that `--help` and input errors need no PyTorch)

torch = None
nn = None
F = None


def import_torch(threads: int):
    """Imports PyTorch with deterministic, fixed-thread settings, or says how to install it."""
    global torch, nn, F
    if torch is not None:
        return
    try:
        import torch as _torch
        import torch.nn as _nn
        import torch.nn.functional as _F
    except ImportError as e:
        raise TrainError(f"PyTorch is not installed in {sys.executable} ({e}); run `scripts/setup.sh --train` "
                         "and use the Python it prints (CAREFUL_TRAIN_PYTHON in the env file)") from e
    torch, nn, F = _torch, _nn, _F
    torch.set_num_threads(threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass  # already set in this process
    torch.use_deterministic_algorithms(True)
    _define_models()


def log1p_exact(x):
    """log(1 + x) to a few float32 ulp in operators ONNX has (opset 17 has no Log1p): the exporter
    writes `torch.log1p` as Log(1 + x), which for a small x keeps only the digits of 1 + x (a relative
    error up to 1e-4 at x = 1e-3, which ONNX Runtime then differed from PyTorch by 1-3e-5 in a
    probability). Goldberg's form: with u = 1 + x rounded, log(u) * x / (u - 1) is exact to a few
    ulp; where u rounds to 1, log1p(x) = x to float32 precision."""
    u = 1 + x
    d = u - 1
    return torch.where(d == 0, x, torch.log(u) * (x / d))


def _define_models():
    global Normalise, CnnLstm, LstmDnn, Probabilities

    class Normalise(nn.Module):
        """Per-feature transform then standardisation, part of the exported graph."""

        def __init__(self, log_features, mean, std):
            super().__init__()
            self.register_buffer("use_log", torch.tensor(log_features, dtype=torch.bool))
            self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32))
            self.register_buffer("std", torch.tensor(std, dtype=torch.float32))

        def forward(self, x):
            x = torch.where(self.use_log, log1p_exact(x), x)
            return (x - self.mean) / self.std

    class CnnLstm(nn.Module):
        """CNN-LSTM-DNN on `fixed32`: 4 sub-sequences of 8 frames, time-distributed convolutions."""

        def __init__(self, cfg: Config, norm):
            super().__init__()
            self.norm = norm
            k = cfg.conv_kernel
            self.conv1 = nn.Conv1d(4, cfg.conv_filters, k)
            self.conv2 = nn.Conv1d(cfg.conv_filters, cfg.conv_filters, k)
            self.pool = nn.MaxPool1d(2)
            sub = FIXED_FRAMES // SUBSEQUENCES
            flat = cfg.conv_filters * ((sub - 2 * (k - 1)) // 2)
            self.flat = flat
            self.lstm = nn.LSTM(flat, cfg.cnn_lstm_units, batch_first=True)
            self.dense = nn.Linear(cfg.cnn_lstm_units, cfg.cnn_dense_units)
            self.drop = nn.Dropout(cfg.dropout)
            self.out = nn.Linear(cfg.cnn_dense_units, 2)

        def regularised(self):
            """(L1/L2 weights, L2-only weights) for the penalty."""
            return [self.conv1.weight, self.conv2.weight], [self.dense.weight]

        def forward(self, features):
            x = self.norm(features)  # [B, 32, 4]
            x = x.reshape(-1, FIXED_FRAMES // SUBSEQUENCES, 4).transpose(1, 2)  # [B*4, 4, 8]
            x = self.pool(F.relu(self.conv2(F.relu(self.conv1(x)))))  # [B*4, filters, 2]
            x = x.reshape(-1, SUBSEQUENCES, self.flat)  # [B, 4, flat]
            y, _ = self.lstm(x)
            h = y[:, -1]
            return self.out(self.drop(F.relu(self.dense(h))))

    class LstmDnn(nn.Module):
        """LSTM-DNN on the masked variable-length form; the answer is read at the last real frame."""

        def __init__(self, cfg: Config, norm):
            super().__init__()
            self.norm = norm
            self.lstm = nn.LSTM(4, cfg.lstm_units, batch_first=True)
            self.dense = nn.Linear(cfg.lstm_units, cfg.lstm_dense_units)
            self.drop = nn.Dropout(cfg.dropout)
            self.out = nn.Linear(cfg.lstm_dense_units, 2)

        def regularised(self):
            """(L1/L2 weights, L2-only weights) for the penalty."""
            return [], [self.dense.weight]

        def head(self, h):
            return self.out(self.drop(F.relu(self.dense(h))))

        def forward(self, features, mask):
            y, _ = self.lstm(self.norm(features))  # [B, T, H]
            # Padding only at the end: mask[t] - mask[t+1] is 1 at the last real frame, 0 elsewhere.
            # An elementwise pick (no gather) keeps batch and time dynamic in the exported graph.
            last = mask - F.pad(mask[:, 1:], (0, 1))
            h = (y * last.unsqueeze(-1)).sum(dim=1)
            return self.head(h)

        def prefix_logits(self, features):
            """Logits after each frame: entry k-1 is the answer to the first k frames."""
            y, _ = self.lstm(self.norm(features))
            return self.head(y)

    class Probabilities(nn.Module):
        """The exported form: logits -> softmax probabilities, column 1 the positive class."""

        def __init__(self, model):
            super().__init__()
            self.model = model

        def forward(self, *inputs):
            return F.softmax(self.model(*inputs), dim=-1)

    globals().update(Normalise=Normalise, CnnLstm=CnnLstm, LstmDnn=LstmDnn, Probabilities=Probabilities)


def normalisation_stats(x: np.ndarray, mask: np.ndarray | None):
    """Mean and std per feature after the transforms, over real frames only."""
    frames = x[mask] if mask is not None else x.reshape(-1, 4)
    frames = frames.astype(np.float64)
    for j, t in enumerate(TRANSFORMS):
        if t == "log1p":
            frames[:, j] = np.log1p(frames[:, j])
    mean = frames.mean(axis=0)
    std = frames.std(axis=0)
    std = np.where(std > 1e-6, std, 1.0)
    return mean.tolist(), std.tolist()


def build_model(kind: str, cfg: Config, mean, std):
    """A fresh network of the given kind with its normalisation layer."""
    norm = Normalise([t == "log1p" for t in TRANSFORMS], mean, std)
    return CnnLstm(cfg, norm) if kind == "cnn_lstm" else LstmDnn(cfg, norm)


def derived_seed(cfg: Config, *parts) -> int:
    """A seed per training job from the run seed and the job's name, independent of run order."""
    return zlib.crc32(("/".join(str(p) for p in (cfg.seed,) + parts)).encode()) & 0x7FFFFFFF


# ---------------------------------------------------------------------------------------------
# Training


@dataclasses.dataclass
class Inputs:
    """One source's inputs for one kind, all rows."""

    x: np.ndarray  # [N, 32, 4] or [N, 132, 4]
    mask: np.ndarray | None  # [N, 132] float32 for the LSTM
    frames: np.ndarray  # [N] real frames (32 for fixed32)
    ok: np.ndarray  # [N] row has this source


def inputs_for(ds: Dataset, source: str, kind: str) -> Inputs:
    """The arrays a model of this kind reads for this source."""
    ok = ds[f"{source}_ok"].astype(bool)
    if kind == "cnn_lstm":
        x = ds[f"{source}_fixed"]
        return Inputs(x=x, mask=None, frames=np.full(len(x), FIXED_FRAMES, np.int64), ok=ok)
    return Inputs(x=ds[f"{source}_padded"], mask=ds[f"{source}_mask"].astype(np.float32),
                  frames=ds[f"{source}_frames"].astype(np.int64), ok=ok)


def batch_tensors(inp: Inputs, idx: np.ndarray):
    """Torch inputs for rows idx; the LSTM's padding is trimmed to the longest row (same answer)."""
    if inp.mask is None:
        return (torch.from_numpy(inp.x[idx]),)
    t = int(max(1, inp.frames[idx].max()))
    return (torch.from_numpy(np.ascontiguousarray(inp.x[idx, :t])),
            torch.from_numpy(np.ascontiguousarray(inp.mask[idx, :t])))


def penalty(model, cfg: Config):
    """The L1/L2 weight penalty added to the loss (Keras-style kernel regularisers)."""
    l1l2, l2 = model.regularised()
    total = 0.0
    for w in l1l2:
        total = total + cfg.conv_l1 * w.abs().sum() + cfg.conv_l2 * (w * w).sum()
    for w in l2:
        total = total + cfg.dense_l2 * (w * w).sum()
    return total


def predict(model, inp: Inputs, idx: np.ndarray, chunk: int = 256) -> np.ndarray:
    """P(positive) for rows idx (eval mode)."""
    model.eval()
    out = []
    with torch.no_grad():
        for s in range(0, len(idx), chunk):
            logits = model(*batch_tensors(inp, idx[s:s + chunk]))
            out.append(F.softmax(logits, dim=-1)[:, 1].numpy())
    return np.concatenate(out) if out else np.zeros(0, np.float32)


def predict_prefixes(model, inp: Inputs, idx: np.ndarray, chunk: int = 256) -> np.ndarray:
    """P(positive) after each frame, [len(idx), 132] (entries past a row's length are NaN)."""
    model.eval()
    res = np.full((len(idx), PADDED_FRAMES), np.nan, np.float32)
    with torch.no_grad():
        for s in range(0, len(idx), chunk):
            rows = idx[s:s + chunk]
            x, _ = batch_tensors(inp, rows)
            p = F.softmax(model.prefix_logits(x), dim=-1)[..., 1].numpy()
            for i, r in enumerate(rows):
                n = int(inp.frames[r])
                res[s + i, :n] = p[i, :n]
    return res


def split_validation(rows: np.ndarray, labels: np.ndarray, fraction: float, seed: int):
    """(fit rows, validation rows): `fraction` of each class, seeded."""
    rng = np.random.default_rng(seed)
    fit, val = [], []
    for c in (0, 1):
        r = rows[labels[rows] == c]
        r = r[rng.permutation(len(r))]
        k = int(round(fraction * len(r)))
        if len(r) >= 2:
            k = min(max(k, 1), len(r) - 1)
        val.append(r[:k])
        fit.append(r[k:])
    return np.sort(np.concatenate(fit)), np.sort(np.concatenate(val))


@dataclasses.dataclass
class Fit:
    """A trained network with its learning curves."""

    model: object
    history: list  # per epoch: train_loss, val_loss, val_acc, train_acc
    best_epoch: int
    mean: list
    std: list


def fit_model(kind: str, inp: Inputs, y: np.ndarray, fit_rows: np.ndarray, val_rows: np.ndarray,
              cfg: Config, seed: int) -> Fit:
    """Adam + cross-entropy + penalty, batch 16, early stopping on the validation loss."""
    mean, std = normalisation_stats(inp.x[fit_rows], None if inp.mask is None else inp.mask[fit_rows] > 0)
    torch.manual_seed(seed)
    model = build_model(kind, cfg, mean, std)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
    gen = np.random.default_rng(seed)
    y_t = torch.from_numpy(y.astype(np.int64))
    best_loss, best_state, best_epoch, wait = math.inf, None, 0, 0
    history = []
    for epoch in range(1, cfg.epochs_max + 1):
        model.train()
        order = fit_rows[gen.permutation(len(fit_rows))]
        total, count, correct = 0.0, 0, 0
        for s in range(0, len(order), cfg.batch):
            b = order[s:s + cfg.batch]
            logits = model(*batch_tensors(inp, b))
            target = y_t[b]
            ce = F.cross_entropy(logits, target)
            loss = ce + penalty(model, cfg)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(ce.detach()) * len(b)
            count += len(b)
            correct += int((logits.argmax(1) == target).sum())
        pv = predict(model, inp, val_rows)
        val_loss = log_loss(pv, y[val_rows])
        val_acc = accuracy(pv, y[val_rows])
        history.append({"epoch": epoch, "train_loss": total / max(count, 1),
                        "train_acc": correct / max(count, 1), "val_loss": val_loss, "val_acc": val_acc})
        if val_loss < best_loss:
            best_loss, best_epoch, wait = val_loss, epoch, 0
            best_state = copy.deepcopy(model.state_dict())
        else:
            wait += 1
            if wait >= cfg.patience:
                break
    model.load_state_dict(best_state)
    model.eval()
    return Fit(model=model, history=history, best_epoch=best_epoch, mean=mean, std=std)


def log_loss(p: np.ndarray, y: np.ndarray) -> float:
    """Mean binary cross-entropy of P(positive) p against labels y."""
    if len(p) == 0:
        return math.nan
    p = np.clip(p.astype(np.float64), 1e-7, 1 - 1e-7)
    return float(-np.mean(y * np.log(p) + (1 - y) * np.log(1 - p)))


def accuracy(p: np.ndarray, y: np.ndarray) -> float:
    """Share of rows where P(positive) >= 0.5 matches the label."""
    if len(p) == 0:
        return math.nan
    return float(np.mean((p >= 0.5).astype(int) == y))


# ---------------------------------------------------------------------------------------------
# Analyses (the paper's) and LOSO


@dataclasses.dataclass(frozen=True)
class Analysis:
    """One LOSO experiment: a task on a subset of the rows."""

    key: str
    title: str
    task: str
    rows: str  # "all", "scale_to_shelf", "not_careful", "careful"
    exclude_subject: int | None = None
    main: bool = False  # the analysis the cards report


ANALYSES = [
    Analysis("careful", "Carefulness, all subjects", "careful", "all", main=True),
    Analysis("careful_without_8", "Carefulness, subject 8 left out (moves carefully even with empty glasses)",
             "careful", "all", exclude_subject=8),
    Analysis("heavy", "Weight, all transports", "heavy", "all", main=True),
    Analysis("heavy_scale_to_shelf", "Weight, scale → shelf transports only (direction 0)", "heavy",
             "scale_to_shelf"),
    Analysis("heavy_not_careful", "Weight within not-careful transports (empty glasses)", "heavy", "not_careful"),
    Analysis("heavy_careful", "Weight within careful transports (full glasses)", "heavy", "careful"),
]


def analysis_rows(ds: Dataset, a: Analysis) -> np.ndarray:
    """The rows an analysis uses (before each source's availability)."""
    keep = np.ones(ds.rows, bool)
    if a.rows == "scale_to_shelf":
        keep &= ds["direction"] == 0
    elif a.rows == "not_careful":
        keep &= ds["careful"] == 0
    elif a.rows == "careful":
        keep &= ds["careful"] == 1
    if a.exclude_subject is not None:
        keep &= ds["subject"] != a.exclude_subject
    return np.flatnonzero(keep)


@dataclasses.dataclass
class FoldResult:
    """One LOSO fold of one (analysis, source, kind)."""

    subject: int
    train_acc: float
    test_acc: float
    test_rows: np.ndarray
    test_p: np.ndarray
    fit_rows: np.ndarray
    fit_p: np.ndarray
    history: list
    best_epoch: int
    seconds: float
    val_rows: np.ndarray | None = None
    val_prefix_p: np.ndarray | None = None  # LSTM: [len(val_rows), 132]
    test_prefix_p: np.ndarray | None = None  # LSTM: [len(test_rows), 132]


def loso(ds: Dataset, a: Analysis, source: str, kind: str, cfg: Config, log) -> list:
    """Leave-one-subject-out over the analysis' subjects; one FoldResult per held-out subject."""
    inp = inputs_for(ds, source, kind)
    y = ds[a.task].astype(np.int64)
    rows = analysis_rows(ds, a)
    subjects = sorted(int(s) for s in np.unique(ds["subject"][rows]))
    if cfg.max_folds is not None:
        subjects = subjects[:cfg.max_folds]
    folds = []
    for subj in subjects:
        t0 = time.monotonic()
        test = rows[(ds["subject"][rows] == subj)]
        train = rows[(ds["subject"][rows] != subj)]
        # The split is drawn over the rows regardless of source, so MoCap and flow models of a fold
        # fit and validate on the same transports (what the fusion rule needs).
        seed = derived_seed(cfg, a.key, kind, subj)
        fit_rows, val_rows = split_validation(train, y, cfg.validation_fraction, seed)
        if cfg.max_train_rows is not None:
            fit_rows = np.sort(np.random.default_rng(seed).permutation(fit_rows)[:cfg.max_train_rows])
        fit_rows, val_rows, test = (r[inp.ok[r]] for r in (fit_rows, val_rows, test))
        if len(test) == 0 or len(fit_rows) == 0 or len(val_rows) == 0:
            log(f"  {a.key} {source} {kind}: subject {subj} skipped (no {source} transports)")
            continue
        fit = fit_model(kind, inp, y, fit_rows, val_rows, cfg, derived_seed(cfg, a.key, source, kind, subj))
        test_p = predict(fit.model, inp, test)
        fit_p = predict(fit.model, inp, fit_rows)
        fr = FoldResult(subject=subj, train_acc=accuracy(fit_p, y[fit_rows]), test_acc=accuracy(test_p, y[test]),
                        test_rows=test, test_p=test_p, fit_rows=fit_rows, fit_p=fit_p, history=fit.history,
                        best_epoch=fit.best_epoch, seconds=0.0)
        if kind == "lstm":
            fr.val_rows = val_rows
            fr.val_prefix_p = predict_prefixes(fit.model, inp, val_rows)
            fr.test_prefix_p = predict_prefixes(fit.model, inp, test)
        fr.seconds = time.monotonic() - t0
        log(f"  {a.key:22s} {source:5s} {kind:8s} subject {subj:2d}: train {fr.train_acc:.3f} "
            f"test {fr.test_acc:.3f} ({len(fr.history)} epochs, best {fr.best_epoch}, {fr.seconds:.1f} s)")
        folds.append(fr)
    return folds


def mean_std(values) -> dict:
    """{"mean", "std"} over folds (population std, as numpy's default); NaN-free or null."""
    v = np.array([x for x in values if not (isinstance(x, float) and math.isnan(x))], np.float64)
    if len(v) == 0:
        return {"mean": None, "std": None}
    return {"mean": float(v.mean()), "std": float(v.std())}


def fuse(p_mocap: np.ndarray, p_flow: np.ndarray, rule: str) -> np.ndarray:
    """Late fusion of the two sources' P(positive): their mean, or the normalised product."""
    if rule == "mean":
        return (p_mocap + p_flow) / 2
    num = p_mocap * p_flow
    return num / np.maximum(num + (1 - p_mocap) * (1 - p_flow), 1e-12)


FUSION_RULES = ("mean", "product")


def fused_folds(ds: Dataset, a: Analysis, kind: str, results: dict) -> dict:
    """Per-rule fold accuracies of the fusion of MoCap and flow (rows that have both)."""
    y = ds[a.task].astype(np.int64)
    m = {f.subject: f for f in results.get((a.key, "mocap", kind), [])}
    fl = {f.subject: f for f in results.get((a.key, "flow", kind), [])}
    out = {}
    for rule in FUSION_RULES:
        folds = []
        for subj in sorted(set(m) & set(fl)):
            fm, ff = m[subj], fl[subj]

            def common(rows_a, p_a, rows_b, p_b):
                both, ia, ib = np.intersect1d(rows_a, rows_b, return_indices=True)
                return both, fuse(p_a[ia], p_b[ib], rule)

            test_rows, test_p = common(fm.test_rows, fm.test_p, ff.test_rows, ff.test_p)
            fit_rows, fit_p = common(fm.fit_rows, fm.fit_p, ff.fit_rows, ff.fit_p)
            if len(test_rows) == 0:
                continue
            folds.append({"subject": subj, "train_acc": accuracy(fit_p, y[fit_rows]),
                          "test_acc": accuracy(test_p, y[test_rows]), "test_rows": test_rows, "test_p": test_p})
        out[rule] = folds
    return out


# ---------------------------------------------------------------------------------------------
# Early answers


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


def first_crossing(prefix_p: np.ndarray, n: np.ndarray, threshold: float):
    """Per row: the first k whose confidence max(p, 1-p) >= threshold (0 if never) and P there."""
    conf = np.maximum(prefix_p, 1 - prefix_p)
    valid = np.arange(prefix_p.shape[1])[None, :] < n[:, None]
    hit = (conf >= threshold) & valid
    any_hit = hit.any(axis=1)
    k = np.where(any_hit, hit.argmax(axis=1) + 1, 0)
    p = np.where(any_hit, prefix_p[np.arange(len(n)), np.maximum(k - 1, 0)], np.nan)
    return k, p


THRESHOLD_GRID = [round(0.5 + 0.01 * i, 2) for i in range(50)] + [0.995, 0.999]


def early_stats(prefix_p: np.ndarray, n: np.ndarray, y: np.ndarray, threshold: float) -> dict:
    """Precision of the first partial answer at or above the threshold, how often and how early."""
    k, p = first_crossing(prefix_p, n, threshold)
    reached = k > 0
    if not reached.any():
        return {"precision": None, "reached_fraction": 0.0, "mean_time_s": None, "mean_fraction": None,
                "reached": 0}
    correct = ((p[reached] >= 0.5).astype(int) == y[reached])
    return {"precision": float(correct.mean()), "reached_fraction": float(reached.mean()),
            "mean_time_s": float(np.mean(k[reached] / RATE_HZ)),
            "mean_fraction": float(np.mean(k[reached] / n[reached])), "reached": int(reached.sum())}


def choose_threshold(prefix_p: np.ndarray, n: np.ndarray, y: np.ndarray, target: float = EARLY_TARGET):
    """The lowest grid confidence from which every higher grid point (with support) keeps the first
    partial answer right at least `target` of the time; None when no point qualifies."""
    min_support = max(5, int(math.ceil(0.05 * len(n))))
    stats = [(t, early_stats(prefix_p, n, y, t)) for t in THRESHOLD_GRID]
    chosen = None
    for t, s in reversed(stats):
        if s["reached"] < min_support:
            continue
        if s["precision"] >= target:
            chosen = (t, s)
        else:
            break
    return chosen


def early_block(ds: Dataset, a: Analysis, source: str, folds: list) -> dict:
    """The card's `early` entry: LOSO test curves, the validation threshold and its test behaviour."""
    y = ds[a.task].astype(np.int64)
    frames = ds[f"{source}_frames"].astype(np.int64)
    test_rows = np.concatenate([f.test_rows for f in folds])
    test_pp = np.concatenate([f.test_prefix_p for f in folds])
    n_test = frames[test_rows]
    by_fraction = []
    for fr in EARLY_FRACTIONS:
        accs = [accuracy(prefix_answers(f.test_prefix_p, frames[f.test_rows], frames_after_fraction(fr, frames[f.test_rows])),
                         y[f.test_rows]) for f in folds]
        by_fraction.append([fr, mean_std(accs)["mean"]])
    by_ms = []
    for ms in ms_grid(int(n_test.max())):
        k = frames_after_ms(ms)
        accs = [accuracy(prefix_answers(f.test_prefix_p, frames[f.test_rows], np.full(len(f.test_rows), k)),
                         y[f.test_rows]) for f in folds]
        by_ms.append([ms, mean_std(accs)["mean"]])
    val_rows = np.concatenate([f.val_rows for f in folds])
    val_pp = np.concatenate([f.val_prefix_p for f in folds])
    chosen = choose_threshold(val_pp, frames[val_rows], y[val_rows])
    block = {"target_precision": EARLY_TARGET, "accuracy_by_fraction": by_fraction, "accuracy_by_ms": by_ms,
             "validation_answers": int(len(val_rows))}
    if chosen is None:
        block.update(threshold=None, precision_at_threshold=None, reached_fraction=0.0,
                     mean_time_to_threshold_s=None, mean_fraction_to_threshold=None, test=None)
    else:
        t, s = chosen
        ts = early_stats(test_pp, n_test, y[test_rows], t)
        block.update(threshold=t, precision_at_threshold=s["precision"], reached_fraction=s["reached_fraction"],
                     mean_time_to_threshold_s=s["mean_time_s"], mean_fraction_to_threshold=s["mean_fraction"],
                     test={"precision": ts["precision"], "reached_fraction": ts["reached_fraction"],
                           "mean_time_to_threshold_s": ts["mean_time_s"],
                           "mean_fraction_to_threshold": ts["mean_fraction"]})
    return block


# ---------------------------------------------------------------------------------------------
# Export, parity vectors, cards


_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write(path: Path, data: bytes):
    """Writes to a temporary name in the same folder, then renames: never a half-written file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the usual permissions
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def export_onnx(model, kind: str) -> bytes:
    """The legacy (TorchScript) exporter at opset 17: dynamic batch, and dynamic time for the LSTM."""
    wrapped = Probabilities(model).eval()
    if kind == "cnn_lstm":
        args = (torch.zeros(2, FIXED_FRAMES, 4),)
        names = ["features"]
        axes = {"features": {0: "batch"}, "probabilities": {0: "batch"}}
    else:
        args = (torch.zeros(2, 9, 4), torch.ones(2, 9))
        names = ["features", "mask"]
        axes = {"features": {0: "batch", 1: "time"}, "mask": {0: "batch", 1: "time"},
                "probabilities": {0: "batch"}}
    buf = io.BytesIO()
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the LSTM-with-batch_first note is expected
        torch.onnx.export(wrapped, args, buf, input_names=names, output_names=["probabilities"],
                          dynamic_axes=axes, opset_version=OPSET, do_constant_folding=True, dynamo=False)
    return buf.getvalue()


LSTM_STATE_INPUTS = ["state_h", "state_c"]
LSTM_STATE_OUTPUTS = ["state_h_out", "state_c_out"]


def add_lstm_state(data: bytes) -> bytes:
    """The LSTM graph with its recurrent state as inputs and outputs, so the service can answer a
    partial by feeding only the frames since its last call: `state_h`/`state_c` ([1, batch, H],
    zeros for a fresh transport) become the LSTM's initial state, and `state_h_out`/`state_c_out`
    are the state after the last frame given (padding included: use them with unpadded input).
    The weights and every other node stay as exported, so the probabilities are unchanged."""
    import onnx
    from onnx import helper, TensorProto
    m = onnx.load_from_string(data)
    g = m.graph
    if any(i.name in LSTM_STATE_INPUTS for i in g.input):
        return data
    lstms = [n for n in g.node if n.op_type == "LSTM"]
    if len(lstms) != 1:
        raise TrainError(f"expected one LSTM node in the graph, found {len(lstms)}")
    lstm = lstms[0]
    hidden = next(a.i for a in lstm.attribute if a.name == "hidden_size")
    while len(lstm.input) < 7:
        lstm.input.append("")
    lstm.input[5], lstm.input[6] = LSTM_STATE_INPUTS
    while len(lstm.output) < 3:
        lstm.output.append("")
    for k, (out, name) in enumerate(zip(lstm.output[1:3], LSTM_STATE_OUTPUTS)):
        if not out:
            lstm.output[k + 1] = out = f"{name}_raw"
        g.node.append(helper.make_node("Identity", [out], [name], name=f"/state/{name}"))
    for name in LSTM_STATE_INPUTS:
        g.input.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, "batch", hidden]))
    for name in LSTM_STATE_OUTPUTS:
        g.output.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, "batch", hidden]))
    # The zero initial state the exporter built is now unused: drop dead nodes until none are left.
    while True:
        used = {i for n in g.node for i in n.input} | {o.name for o in g.output}
        dead = [n for n in g.node if not any(o in used for o in n.output if o)]
        if not dead:
            break
        for n in dead:
            g.node.remove(n)
    return m.SerializeToString()


def exact_log1p_graph(data: bytes) -> tuple:
    """A graph exported before `log1p_exact` with its Log(1 + x) nodes rewritten to the same form
    (log(u) * x / (u - 1), x where u = 1 + x rounds to 1), and how many it rewrote. The weights
    and every other node stay; the probabilities move towards PyTorch's (`torch.log1p`)."""
    import onnx
    from onnx import helper, numpy_helper
    m = onnx.load_from_string(data)
    g = m.graph
    consts = {n.output[0]: numpy_helper.to_array(n.attribute[0].t) for n in g.node
              if n.op_type == "Constant" and n.attribute and n.attribute[0].name == "value"}
    consts.update({i.name: numpy_helper.to_array(i) for i in g.initializer})
    producer = {o: n for n in g.node for o in n.output}
    rewritten = 0
    nodes = list(g.node)
    for log in nodes:
        add = producer.get(log.input[0]) if log.op_type == "Log" else None
        if add is None or add.op_type != "Add":
            continue
        if any(n.op_type == "Sub" and n.input[0] == add.output[0] for n in nodes):
            continue  # already the exact form (exported from `log1p_exact`)
        one = [k for k, name in enumerate(add.input) if name in consts and np.all(consts[name] == 1)]
        if len(one) != 1:
            continue
        x, one_name, u = add.input[1 - one[0]], add.input[one[0]], add.output[0]
        p = f"{log.name}/exact"
        zero = helper.make_tensor(f"{p}/zero", onnx.TensorProto.FLOAT, [], [0.0])
        g.initializer.append(zero)
        extra = [
            helper.make_node("Sub", [u, one_name], [f"{p}/d"], name=f"{p}/Sub"),
            helper.make_node("Equal", [f"{p}/d", zero.name], [f"{p}/exact1"], name=f"{p}/Equal"),
            helper.make_node("Log", [u], [f"{p}/log"], name=f"{p}/Log"),
            helper.make_node("Div", [x, f"{p}/d"], [f"{p}/ratio"], name=f"{p}/Div"),
            helper.make_node("Mul", [f"{p}/log", f"{p}/ratio"], [f"{p}/scaled"], name=f"{p}/Mul"),
            helper.make_node("Where", [f"{p}/exact1", x, f"{p}/scaled"], [log.output[0]], name=f"{p}/Where"),
        ]
        at = list(g.node).index(log)
        g.node.remove(log)
        for k, n in enumerate(extra):
            g.node.insert(at + k, n)
        rewritten += 1
    return (m.SerializeToString() if rewritten else data), rewritten


def check_onnx_graph(data: bytes, kind: str):
    """The graph is valid ONNX with the contract's names and symbolic batch (and time) axes."""
    import onnx
    m = onnx.load_from_string(data)
    onnx.checker.check_model(m)
    ins = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim] for i in m.graph.input}
    outs = {o.name: [d.dim_param or d.dim_value for d in o.type.tensor_type.shape.dim] for o in m.graph.output}
    if kind == "cnn_lstm":
        want_in = {"features": ["batch", FIXED_FRAMES, 4]}
        want_out = {"probabilities": ["batch", 2]}
    else:
        units = {d for k in LSTM_STATE_INPUTS for d in ins.get(k, [None, None, None])[2:]}
        unit = units.pop() if len(units) == 1 else None
        want_in = {"features": ["batch", "time", 4], "mask": ["batch", "time"],
                   **{k: [1, "batch", unit] for k in LSTM_STATE_INPUTS}}
        want_out = {"probabilities": ["batch", 2], **{k: [1, "batch", unit] for k in LSTM_STATE_OUTPUTS}}
    if ins != want_in:
        raise TrainError(f"exported {kind} inputs are {ins}, expected {want_in}")
    if outs != want_out:
        raise TrainError(f"exported {kind} outputs are {outs}, expected {want_out}")


def with_zero_state(sess, feeds: dict) -> dict:
    """The feeds plus a zero LSTM state for a graph that takes it (a transport from its start)."""
    out = dict(feeds)
    batch = feeds["features"].shape[0]
    for i in sess.get_inputs():
        if i.name in LSTM_STATE_INPUTS:
            out[i.name] = np.zeros((1, batch, i.shape[2]), np.float32)
    return out


def ort_session(model):
    """An ONNX Runtime session as the service runs one (CPU, one thread); `model`: the graph's
    bytes or its path."""
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    return ort.InferenceSession(model if isinstance(model, bytes) else str(model), sess_options=so,
                                providers=["CPUExecutionProvider"])


def check_lstm_steps(onnx_bytes: bytes, x: np.ndarray, steps=(1, 2, 5)) -> float:
    """Feeding a sequence in pieces, the state carried from piece to piece, gives the answer of
    one call on the whole prefix; the largest difference over the pieces' ends."""
    sess = ort_session(onnx_bytes)
    unit = sess.get_inputs()[2].shape[2]
    worst = 0.0
    t_all = x.shape[1]
    for step in steps:
        h = np.zeros((1, 1, unit), np.float32)
        c = np.zeros((1, 1, unit), np.float32)
        t = 0
        while t < t_all:
            piece = x[:, t:t + step]
            t += piece.shape[1]
            p, h, c = sess.run(None, {"features": piece, "mask": np.ones(piece.shape[:2], np.float32),
                                      "state_h": h, "state_c": c})
            zero = np.zeros((1, 1, unit), np.float32)
            whole = sess.run(["probabilities"], {"features": x[:, :t], "mask": np.ones((1, t), np.float32),
                                                 "state_h": zero, "state_c": zero})[0]
            worst = max(worst, float(np.max(np.abs(p - whole))))
    if worst > PARITY_TOLERANCE:
        raise TrainError(f"the LSTM fed in pieces differs from one call by {worst:.3g} (> {PARITY_TOLERANCE})")
    return worst


def parity_cases(ds: Dataset, source: str, kind: str, seed: int) -> list:
    """Inputs for the parity vectors: real rows of the dataset, batch 1 and batch 64, and for the
    LSTM several unpadded lengths below 132 plus padded batches."""
    inp = inputs_for(ds, source, kind)
    ok_rows = np.flatnonzero(inp.ok)
    rng = np.random.default_rng(seed)
    pick = lambda k: ok_rows[rng.choice(len(ok_rows), size=k, replace=len(ok_rows) < k)]
    cases = []
    if kind == "cnn_lstm":
        r1 = pick(1)
        cases.append(("batch1", inp.x[r1]))
        r64 = pick(64)
        cases.append(("batch64", inp.x[r64]))
        return [(name, {"features": x.astype(np.float32)}) for name, x in cases]
    r = pick(1)[0]
    n = int(inp.frames[r])
    for t in sorted({1, 5, max(1, n // 2), n}):
        x = inp.x[r:r + 1, :t]
        cases.append((f"batch1_time{t}_unpadded", {"features": x, "mask": np.ones((1, t), np.float32)}))
    r3 = pick(3)
    cases.append(("batch3_padded132", {"features": inp.x[r3], "mask": inp.mask[r3]}))
    r64 = pick(64)
    t = int(inp.frames[r64].max())
    cases.append((f"batch64_padded{t}", {"features": inp.x[r64, :t], "mask": inp.mask[r64, :t]}))
    return [(name, {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in d.items()}) for name, d in cases]


def _floats(a: np.ndarray) -> str:
    # 9 significant digits round-trip every float32 exactly
    return "[" + ",".join(f"{float(v):.9g}" for v in np.asarray(a, np.float32).ravel()) + "]"


def parity_json(file: str, cases: list) -> bytes:
    """The parity vectors as JSON: per case its named inputs and PyTorch's probabilities, flat, row-major."""
    parts = []
    for c in cases:
        ins = ",".join(f'"{k}":{{"shape":{json.dumps(list(v.shape))},"data":{_floats(v)}}}'
                       for k, v in c["inputs"].items())
        out = c["probabilities"]
        parts.append(f'{{"name":{json.dumps(c["name"])},"inputs":{{{ins}}},'
                     f'"probabilities":{{"shape":{json.dumps(list(out.shape))},"data":{_floats(out)}}}}}')
    head = {"format": 1, "model": file, "tolerance": PARITY_TOLERANCE,
            "note": "inputs are raw features (docs/models.md); probabilities are PyTorch's, float32"}
    text = json.dumps(head)[:-1] + ',"cases":[\n' + ",\n".join(parts) + "\n]}\n"
    return text.encode()


def run_parity(model, onnx_bytes: bytes, cases: list) -> tuple:
    """PyTorch and ONNX Runtime on each case; raises when they differ by more than the tolerance."""
    sess = ort_session(onnx_bytes)
    wrapped = Probabilities(model).eval()
    out_cases, worst = [], 0.0
    for name, inputs in cases:
        with torch.no_grad():
            ref = wrapped(*[torch.from_numpy(v) for v in inputs.values()]).numpy()
        got = sess.run(["probabilities"], with_zero_state(sess, inputs))[0]
        if got.shape != ref.shape:
            raise TrainError(f"parity case {name}: ONNX Runtime gave shape {got.shape}, PyTorch {ref.shape}")
        diff = float(np.max(np.abs(got - ref)))
        worst = max(worst, diff)
        if diff > PARITY_TOLERANCE:
            raise TrainError(f"parity case {name}: ONNX Runtime and PyTorch differ by {diff:.3g} "
                             f"(> {PARITY_TOLERANCE})")
        out_cases.append({"name": name, "inputs": inputs, "probabilities": ref.astype(np.float32)})
    return out_cases, worst


def data_note(data_kind: str, note: str | None) -> str:
    """The card's `training.note`: what the data is, then the run's --note (e.g. its calibration status)."""
    base = SYNTHETIC_NOTE if data_kind == "synthetic" else "recorded data"
    return base if not note else f"{base}. {note}"


def flow_method(ds: Dataset) -> str:
    """The optical flow the dataset's flow rows come from (`careful dataset --flow`); datasets
    written before the field were all Farneback's."""
    return ds.meta.get("flow_method", "farneback")


def model_name(task: str, source: str, kind: str, ds: Dataset) -> str:
    """`<task>-<source>-<kind>`; flow models of a flow other than Farneback carry its name
    (`heavy-flow-dis-cnn_lstm`), so both sets can sit in one models/ folder."""
    if source == "flow" and flow_method(ds) != "farneback":
        return f"{task}-{source}-{flow_method(ds)}-{kind}"
    return f"{task}-{source}-{kind}"


def card_for(name: str, task: str, source: str, kind: str, onnx_bytes: bytes, fit: Fit, ds: Dataset,
             cfg: Config, scores: dict, early: dict | None, data_kind: str, train_rows: int,
             note: str | None = None) -> dict:
    """The model card (docs/models.md, "Model card")."""
    layout = KIND_LAYOUT[kind]
    paper = PAPER.get((task, source, kind))
    card = {
        "format": 1,
        "name": name,
        "task": task,
        "source": source,
        "kind": kind,
        "file": f"{name}.onnx",
        "onnx_sha256": hashlib.sha256(onnx_bytes).hexdigest(),
        "opset": OPSET,
        "input": {
            "layout": layout,
            "frames": FIXED_FRAMES if kind == "cnn_lstm" else PADDED_FRAMES,
            "features": FEATURES,
            "rate_hz": RATE_HZ,
            "names": ["features"] if kind == "cnn_lstm" else ["features", "mask"] + LSTM_STATE_INPUTS,
            "dynamic_time": kind == "lstm",
            **({"flow_method": flow_method(ds)} if source == "flow" else {}),
        },
        "output": {"name": "probabilities", "classes": CLASSES[task], "positive": 1},
        "normalisation": {"baked_into_graph": True, "transform": TRANSFORMS, "mean": fit.mean, "std": fit.std},
        "training": {
            "data": data_kind,
            "note": data_note(data_kind, note),
            "dataset": ds.path.name,
            "dataset_sha256": ds.sha256,
            "subjects": len(ds.subjects()),
            "rows": int(train_rows),
            "seed": cfg.seed,
            "epochs_max": cfg.epochs_max,
            "epochs_trained": len(fit.history),
            "best_epoch": fit.best_epoch,
            "quick": cfg.quick,
            "threads": cfg.threads,
            "torch": torch.__version__,
            "hyperparameters": cfg.hyperparameters(),
        },
        "scores": {
            "loso_test_accuracy": scores["test"],
            "loso_train_accuracy": scores["train"],
            "folds": scores["folds"],
            "fold_subjects": scores["subjects"],
            "paper": None if paper is None else {"test_mean": paper[0], "test_std": paper[1], "table": paper[2]},
        },
        "early": early,
    }
    return card


# ---------------------------------------------------------------------------------------------
# Reports


def pct(x) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.2f}"


def pm(ms: dict) -> str:
    if ms is None or ms.get("mean") is None:
        return "–"
    return f"{100 * ms['mean']:.2f} ± {100 * ms['std']:.2f}"


def paper_cell(task, source, kind, analysis: Analysis) -> str:
    p = PAPER.get((task, source, kind)) if analysis.main else None
    return f"{p[0]:.2f} ± {p[1]:.2f} ({p[2]})" if p else "not given here"


def write_reports(out: Path, ds: Dataset, cfg: Config, summary: dict, results: dict, fused: dict,
                  early: dict, timings: dict, data_kind: str, note: str | None = None,
                  exported: list | None = None):
    """reports/README.md, the PNG figures and results.json."""
    rep = out / "reports"
    rep.mkdir(parents=True, exist_ok=True)
    figures = write_figures(rep, ds, results, fused, early)
    L = []
    L.append("# Training report\n")
    L.append(f"Written by `scripts/train.py` ({'quick smoke run' if cfg.quick else 'full run'}), "
             f"PyTorch {torch.__version__}, seed {cfg.seed}, {cfg.threads} thread(s).\n")
    L.append(f"Dataset `{ds.path.name}` (SHA-256 `{ds.sha256}`): {ds.rows} transports, "
             f"{len(ds.subjects())} subjects, sources: {', '.join(ds.sources)}.\n")
    if data_kind == "synthetic":
        L.append(f"**The data is synthetic**: a {SYNTHETIC_NOTE}. The paper's numbers beside ours are "
                 "its results on the real recordings.\n")
    if note:
        L.append(f"**Note**: {note}\n")
    if cfg.max_folds is not None and not cfg.quick:
        L.append(f"**Partial LOSO**: each analysis held out only its first {cfg.max_folds} subjects (one fold "
                 "each; the `folds` column says how many ran), not every subject.\n")
    if exported is not None:
        L.append("Models exported by this run: " + (", ".join(f"`{n}`" for n in exported) or "none") + ".\n")
    if cfg.quick:
        L.append("**Quick run**: only the first folds, few epochs and a subset of each training fold; the "
                 "numbers below only show that every path works.\n")
    L.append("Protocol: leave-one-subject-out; in each fold 20 % of the training subjects' transports "
             "(stratified by class) validate for early stopping (patience 5, best weights kept); train "
             "accuracy is on the transports the network fitted, test on the held-out subject. "
             "Mean ± std over folds, in %. Fused: the late fusion of the MoCap and flow models of the same "
             "kind on the transports that have both (mean of the two P, or their normalised product).\n")
    for a in ANALYSES:
        L.append(f"## {a.title}\n")
        if not any((a.key, source, kind) in summary for source in SOURCES for kind in KINDS):
            L.append("Not run (`--analyses`).\n")
            continue
        L.append("| model | source | folds | train | test | paper (test) |")
        L.append("|---|---|---|---|---|---|")
        for kind in KINDS:
            for source in SOURCES:
                s = summary.get((a.key, source, kind))
                if s is None:
                    continue
                L.append(f"| {KIND_TITLE[kind]} | {SOURCE_TITLE[source]} | {s['folds']} | {pm(s['train'])} | "
                         f"{pm(s['test'])} | {paper_cell(a.task, source, kind, a)} |")
            for rule in FUSION_RULES:
                fs = fused.get((a.key, kind, rule))
                if fs:
                    L.append(f"| {KIND_TITLE[kind]} | Fused ({rule}) | {len(fs)} | "
                             f"{pm(mean_std([f['train_acc'] for f in fs]))} | "
                             f"{pm(mean_std([f['test_acc'] for f in fs]))} | not given here |")
        L.append("")
        if a.key in figures["confusion"]:
            L.append(f"![confusion matrices]({figures['confusion'][a.key]})\n")
    L.append("## Validation curves (as the paper's Fig. 5)\n")
    L.append("Validation accuracy per epoch, one line per LOSO fold; a dot marks the epoch whose weights "
             "were kept.\n")
    for key, f in figures["validation"].items():
        L.append(f"![validation curves {key}]({f})\n")
    L.append("## Early answers (LSTM)\n")
    L.append("LOSO test accuracy of the variable-length model on the first part of each transport: after a "
             "fraction of its frames (ceil(f · n), at least 1), and after a time from its start (the first "
             "floor(ms · 22 / 1000) frames, at least 1; a transport that has already ended gives its final "
             "answer). Threshold: the lowest confidence max(p, 1 − p) from which, on the validation folds, "
             "the first partial answer reaching it was right at least 90 % of the time (null: none does).\n")
    for a in ANALYSES:
        if not a.main:
            continue
        L.append(f"### {a.title}\n")
        L.append("| source | " + " | ".join(f"{int(f * 100)} %" for f in EARLY_FRACTIONS) + " |")
        L.append("|---|" + "---|" * len(EARLY_FRACTIONS))
        for source in SOURCES:
            e = early.get((a.key, source))
            if e:
                L.append(f"| {SOURCE_TITLE[source]} | " + " | ".join(pct(v) for _, v in e["accuracy_by_fraction"]) + " |")
        L.append("")
        for source in SOURCES:
            e = early.get((a.key, source))
            if not e:
                continue
            ms = e["accuracy_by_ms"][:30]
            L.append(f"{SOURCE_TITLE[source]} by time: " + ", ".join(f"{m} ms {pct(v)}" for m, v in ms) + "\n")
        L.append("| source | threshold | validation precision | reached | mean time | mean fraction | "
                 "test precision | test reached | test mean time |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for source in SOURCES:
            e = early.get((a.key, source))
            if not e:
                continue
            if e["threshold"] is None:
                L.append(f"| {SOURCE_TITLE[source]} | none reaches 90 % | – | – | – | – | – | – | – |")
                continue
            t = e["test"]
            L.append(f"| {SOURCE_TITLE[source]} | {e['threshold']:.3f} | {pct(e['precision_at_threshold'])} % | "
                     f"{pct(e['reached_fraction'])} % | {e['mean_time_to_threshold_s']:.2f} s | "
                     f"{pct(e['mean_fraction_to_threshold'])} % | {pct(t['precision'])} % | "
                     f"{pct(t['reached_fraction'])} % | "
                     f"{'–' if t['mean_time_to_threshold_s'] is None else format(t['mean_time_to_threshold_s'], '.2f') + ' s'} |")
        L.append("")
        if a.key in figures["early"]:
            L.append(f"![early answers]({figures['early'][a.key]})\n")
    L.append("## Run time\n")
    L.append(f"Total {timings['total_s']:.0f} s on this machine ({os.cpu_count()} cores, {cfg.threads} "
             f"thread(s)); LOSO {timings['loso_s']:.0f} s over {timings['folds']} fold trainings "
             f"(mean {timings['loso_s'] / max(timings['folds'], 1):.1f} s per fold); final models and export "
             f"{timings['final_s']:.0f} s.\n")
    L.append("| model | mean s per fold | mean epochs |")
    L.append("|---|---|---|")
    for (kind, source), (secs, epochs) in sorted(timings["per_model"].items()):
        L.append(f"| {KIND_TITLE[kind]} {SOURCE_TITLE[source]} | {secs:.1f} | {epochs:.1f} |")
    L.append("")
    atomic_write(rep / "README.md", ("\n".join(L) + "\n").encode())
    # machine-readable numbers
    res = {"dataset_sha256": ds.sha256, "quick": cfg.quick, "seed": cfg.seed, "analyses": {}, "early": {},
           "timings": {k: v for k, v in timings.items() if k != "per_model"}}
    for a in ANALYSES:
        entry = {}
        for kind in KINDS:
            for source in SOURCES:
                s = summary.get((a.key, source, kind))
                if s is not None:
                    entry[f"{source}-{kind}"] = {"train": s["train"], "test": s["test"], "folds": s["folds"],
                                                 "fold_test": s["fold_test"], "subjects": s["subjects"]}
            for rule in FUSION_RULES:
                fs = fused.get((a.key, kind, rule))
                if fs:
                    entry[f"fused_{rule}-{kind}"] = {"train": mean_std([f["train_acc"] for f in fs]),
                                                     "test": mean_std([f["test_acc"] for f in fs]),
                                                     "folds": len(fs)}
        res["analyses"][a.key] = entry
    for (key, source), e in early.items():
        res["early"][f"{key}-{source}"] = e
    atomic_write(rep / "results.json", (json.dumps(res, indent=1) + "\n").encode())


def write_figures(rep: Path, ds: Dataset, results: dict, fused: dict, early: dict) -> dict:
    """Validation curves, confusion matrices and early-answer curves as PNG; returns their names."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    figs = {"validation": {}, "confusion": {}, "early": {}}

    def save(fig, name):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=90)
        plt.close(fig)
        atomic_write(rep / name, buf.getvalue())
        return name

    for a in ANALYSES:
        if not a.main or not any(results.get((a.key, s, k)) for s in SOURCES for k in KINDS):
            continue
        fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharey=True)
        for i, kind in enumerate(KINDS):
            for j, source in enumerate(SOURCES):
                ax = axes[i][j]
                for f in results.get((a.key, source, kind), []):
                    ep = [h["epoch"] for h in f.history]
                    acc = [h["val_acc"] for h in f.history]
                    line, = ax.plot(ep, acc, lw=1)
                    ax.plot([f.best_epoch], [f.history[f.best_epoch - 1]["val_acc"]], "o", ms=3,
                            color=line.get_color())
                ax.set_title(f"{KIND_TITLE[kind]}, {SOURCE_TITLE[source]}")
                ax.set_xlabel("epoch")
                ax.set_ylabel("validation accuracy")
                ax.grid(alpha=0.3)
        fig.suptitle(f"{a.title}: validation accuracy per LOSO fold")
        fig.tight_layout()
        figs["validation"][a.key] = save(fig, f"validation-{a.key}.png")

    for a in ANALYSES:
        y = ds[a.task].astype(np.int64)
        panels = []
        for kind in KINDS:
            for source in SOURCES:
                folds = results.get((a.key, source, kind), [])
                if folds:
                    rows = np.concatenate([f.test_rows for f in folds])
                    p = np.concatenate([f.test_p for f in folds])
                    panels.append((f"{KIND_TITLE[kind]}, {SOURCE_TITLE[source]}", y[rows], p))
            fs = fused.get((a.key, kind, "mean"))
            if fs:
                rows = np.concatenate([f["test_rows"] for f in fs])
                p = np.concatenate([f["test_p"] for f in fs])
                panels.append((f"{KIND_TITLE[kind]}, fused (mean)", y[rows], p))
        if not panels:
            continue
        cols = 3 if len(panels) > 4 else 2
        nrows = int(math.ceil(len(panels) / cols))
        fig, axes = plt.subplots(nrows, cols, figsize=(3.6 * cols, 3.3 * nrows), squeeze=False)
        for ax in axes.ravel():
            ax.axis("off")
        for ax, (title, yy, p) in zip(axes.ravel(), panels):
            ax.axis("on")
            cm = np.zeros((2, 2), int)
            for t, q in zip(yy, (p >= 0.5).astype(int)):
                cm[t, q] += 1
            ax.imshow(cm, cmap="Blues", vmin=0)
            for r in range(2):
                for c in range(2):
                    ax.text(c, r, str(cm[r, c]), ha="center", va="center",
                            color="white" if cm[r, c] > cm.max() / 2 else "black")
            ax.set_xticks([0, 1], CLASSES[a.task], fontsize=8)
            ax.set_yticks([0, 1], CLASSES[a.task], fontsize=8)
            ax.set_xlabel("predicted")
            ax.set_ylabel("true")
            ax.set_title(title, fontsize=9)
        fig.suptitle(f"{a.title}: LOSO test confusion", fontsize=10)
        fig.tight_layout()
        figs["confusion"][a.key] = save(fig, f"confusion-{a.key}.png")

    for a in ANALYSES:
        if not a.main:
            continue
        entries = [(s, early[(a.key, s)]) for s in SOURCES if (a.key, s) in early]
        if not entries:
            continue
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
        for source, e in entries:
            fx = [100 * f for f, _ in e["accuracy_by_fraction"]]
            fy = [v for _, v in e["accuracy_by_fraction"]]
            ax1.plot(fx, fy, "o-", label=SOURCE_TITLE[source])
            mx = [m for m, _ in e["accuracy_by_ms"]]
            my = [v for _, v in e["accuracy_by_ms"]]
            ax2.plot(mx, my, ".-", label=SOURCE_TITLE[source])
            if e.get("mean_time_to_threshold_s") is not None:
                ax2.axvline(1000 * e["mean_time_to_threshold_s"], ls=":", color=ax2.lines[-1].get_color())
        ax1.set_xlabel("% of the transport seen")
        ax2.set_xlabel("ms from the transport's start (dotted: mean time to threshold)")
        ax1.set_ylabel("LOSO test accuracy")
        for ax in (ax1, ax2):
            ax.set_ylim(0.3, 1.02)
            ax.axhline(0.5, color="grey", lw=0.8)
            ax.grid(alpha=0.3)
            ax.legend()
        fig.suptitle(f"{a.title}: early answers of the LSTM")
        fig.tight_layout()
        figs["early"][a.key] = save(fig, f"early-{a.key}.png")
    return figs


# ---------------------------------------------------------------------------------------------
# The run


def summarise(folds: list) -> dict:
    """Mean ± std of train and test accuracy over folds."""
    return {"train": mean_std([f.train_acc for f in folds]), "test": mean_std([f.test_acc for f in folds]),
            "folds": len(folds), "fold_test": [f.test_acc for f in folds], "subjects": [f.subject for f in folds]}


def train_final(ds: Dataset, task: str, source: str, kind: str, cfg: Config) -> tuple:
    """The shipped model: all subjects, 20 % of them (stratified) for early stopping."""
    inp = inputs_for(ds, source, kind)
    y = ds[task].astype(np.int64)
    rows = np.flatnonzero(inp.ok)
    seed = derived_seed(cfg, "final", task, kind)
    fit_rows, val_rows = split_validation(rows, y, cfg.validation_fraction, seed)
    if cfg.max_train_rows is not None:
        fit_rows = np.sort(np.random.default_rng(seed).permutation(fit_rows)[:cfg.max_train_rows])
    return fit_model(kind, inp, y, fit_rows, val_rows, cfg, derived_seed(cfg, "final", task, source, kind)), len(rows)


# Jobs run in this process or in worker processes (--jobs); each is seeded by its own name, so the
# results do not depend on how many run at once or in which order.
_WORKER_DS = None


def _worker_init(dataset_dir: str, threads: int):
    global _WORKER_DS
    _WORKER_DS = load_dataset(Path(dataset_dir))
    import_torch(threads)


def _log(msg: str):
    print(msg, file=sys.stderr, flush=True)


def _loso_job(job):
    key, source, kind, cfg = job
    a = next(a for a in ANALYSES if a.key == key)
    return loso(_WORKER_DS, a, source, kind, cfg, _log)


def _final_job(job):
    task, source, kind, cfg = job
    ds = _WORKER_DS
    name = model_name(task, source, kind, ds)
    t0 = time.monotonic()
    fit, train_rows = train_final(ds, task, source, kind, cfg)
    onnx_bytes = export_onnx(fit.model, kind)
    if kind == "lstm":
        onnx_bytes = add_lstm_state(onnx_bytes)
    check_onnx_graph(onnx_bytes, kind)
    cases, worst = run_parity(fit.model, onnx_bytes, parity_cases(ds, source, kind, derived_seed(cfg, "parity", name)))
    if kind == "lstm":
        longest = max((c["inputs"]["features"] for c in cases if c["name"].endswith("_unpadded")),
                      key=lambda x: x.shape[1])
        worst = max(worst, check_lstm_steps(onnx_bytes, longest))
    fit.model = None  # not sent back; the ONNX bytes are the model now
    return {"name": name, "fit": fit, "train_rows": train_rows, "onnx": onnx_bytes, "cases": cases,
            "worst": worst, "seconds": time.monotonic() - t0}


def run_jobs(fn, jobs: list, n_workers: int, dataset_dir: str, threads: int) -> list:
    """fn over jobs, in order; in worker processes when n_workers > 1."""
    if n_workers <= 1 or len(jobs) <= 1:
        _worker_init(dataset_dir, threads)
        return [fn(j) for j in jobs]
    import concurrent.futures
    import multiprocessing
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx, initializer=_worker_init,
                                                initargs=(dataset_dir, threads)) as pool:
        return list(pool.map(fn, jobs))


def run(args) -> int:
    t_start = time.monotonic()
    log = _log
    ds = load_dataset(Path(args.dataset))
    cfg = quick_config(args.seed, args.threads) if args.quick else Config(seed=args.seed, threads=args.threads)
    if args.folds is not None:
        cfg = dataclasses.replace(cfg, max_folds=min(args.folds, cfg.max_folds or args.folds))
    import_torch(cfg.threads)
    out = Path(args.out)
    models_dir = out / "models"
    for src in SOURCES:
        if src not in ds.sources:
            log(f"[train] {src}: no transports in {ds.path}; its models are skipped")
    if args.sources is not None:
        for src in args.sources:
            if src not in ds.sources:
                raise TrainError(f"--sources {src}: {ds.path} has no {src} transports")
        ds.sources = [s for s in ds.sources if s in args.sources]
    export_sources = ds.sources if args.export is None else [s for s in ds.sources if s in args.export]
    if args.export is not None and set(args.export) - set(ds.sources):
        raise TrainError(f"--export {','.join(args.export)}: only {','.join(ds.sources)} are trained")
    analyses = [a for a in ANALYSES if args.analyses is None or a.key in args.analyses]
    for a in ANALYSES:
        if a.main and a not in analyses:
            log(f"[train] analysis {a.key} not run: its {a.task} models are not exported")
    log(f"[train] {ds.rows} transports, {len(ds.subjects())} subjects, sources {ds.sources}; "
        f"{'quick' if cfg.quick else 'full'} run, seed {cfg.seed}, {cfg.threads} thread(s), {args.jobs} job(s)")

    results, summary = {}, {}
    per_model = {}
    t_loso = time.monotonic()
    n_folds = 0
    jobs = [(a.key, source, kind, cfg) for a in analyses for kind in KINDS for source in ds.sources]
    for (key, source, kind, _), folds in zip(jobs, run_jobs(_loso_job, jobs, args.jobs, args.dataset, cfg.threads)):
        if not folds:
            continue
        results[(key, source, kind)] = folds
        summary[(key, source, kind)] = summarise(folds)
        n_folds += len(folds)
        acc = per_model.setdefault((kind, source), [0.0, 0, 0])
        acc[0] += sum(f.seconds for f in folds)
        acc[1] += sum(len(f.history) for f in folds)
        acc[2] += len(folds)
    loso_s = time.monotonic() - t_loso
    fused = {}
    if len(ds.sources) == 2:
        for a in ANALYSES:
            for kind in KINDS:
                for rule, folds in fused_folds(ds, a, kind, results).items():
                    if folds:
                        fused[(a.key, kind, rule)] = folds
    early = {}
    for a in ANALYSES:
        if a.main:
            for source in ds.sources:
                folds = results.get((a.key, source, "lstm"))
                if folds:
                    early[(a.key, source)] = early_block(ds, a, source, folds)

    t_final = time.monotonic()
    main_of = {a.task: a for a in ANALYSES if a.main}
    final_jobs = [(task, source, kind, cfg) for task in TASKS for source in export_sources for kind in KINDS
                  if (main_of[task].key, source, kind) in summary]
    written = []
    for (task, source, kind, _), r in zip(final_jobs, run_jobs(_final_job, final_jobs, args.jobs, args.dataset,
                                                                 cfg.threads)):
        name = r["name"]
        fit = r["fit"]
        card = card_for(name, task, source, kind, r["onnx"], fit, ds, cfg, summary[(main_of[task].key, source, kind)],
                        early.get((main_of[task].key, source)) if kind == "lstm" else None, args.data,
                        r["train_rows"], args.note)
        # The card last: a card on disk always describes a complete model next to it.
        atomic_write(models_dir / f"{name}.onnx", r["onnx"])
        atomic_write(models_dir / f"{name}.parity.json", parity_json(f"{name}.onnx", r["cases"]))
        atomic_write(models_dir / f"{name}.json", (json.dumps(card, indent=1) + "\n").encode())
        written.append(name)
        log(f"[train] {name}: {len(r['onnx'])} bytes, {len(fit.history)} epochs ({r['seconds']:.0f} s), "
            f"ONNX Runtime vs PyTorch max |Δ| {r['worst']:.2g} on {len(r['cases'])} cases")
    final_s = time.monotonic() - t_final
    timings = {"total_s": time.monotonic() - t_start, "loso_s": loso_s, "final_s": final_s, "folds": n_folds,
               "jobs": args.jobs,
               "per_model": {k: (v[0] / max(v[2], 1), v[1] / max(v[2], 1)) for k, v in per_model.items()}}
    write_reports(out, ds, cfg, summary, results, fused, early, timings, args.data, args.note, written)
    log(f"[train] wrote {len(written)} models to {models_dir} and the report to {out / 'reports'} "
        f"in {timings['total_s']:.0f} s")
    if not cfg.quick and not args.no_publish:
        reports_to = REPO / "reports" / (args.reports_subdir or "")
        publish(out, written, reports_to)
        log(f"[train] published models and reports into {REPO / 'models'} and {reports_to}")
    return 0


def publish(out: Path, names: list, reports_to: Path):
    """Copies the run's models and reports into the repository (each file renamed into place)."""
    if out.resolve() == REPO.resolve():
        return
    for name in names:
        for suffix in (".onnx", ".parity.json", ".json"):
            atomic_write(REPO / "models" / f"{name}{suffix}", (out / "models" / f"{name}{suffix}").read_bytes())
    for f in sorted((out / "reports").iterdir()):
        if f.is_file() and not f.name.startswith("."):
            atomic_write(reports_to / f.name, f.read_bytes())


def _names(allowed: list):
    """An argparse type: a comma-separated list of names from `allowed`."""
    def parse(text: str) -> list:
        names = [n.strip() for n in text.split(",") if n.strip()]
        bad = [n for n in names if n not in allowed]
        if bad or not names:
            raise argparse.ArgumentTypeError(f"{text!r}: expected names from {', '.join(allowed)}")
        return names
    return parse


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset", metavar="DATASET_DIR", help="folder with dataset.npz and dataset.json")
    p.add_argument("--out", required=True, metavar="DIR", help="writes DIR/models and DIR/reports")
    p.add_argument("--quick", action="store_true", help="smoke run: 2 folds, 3 epochs, a subset; never publishes")
    p.add_argument("--seed", type=int, default=1, help="run seed (default 1)")
    p.add_argument("--threads", type=int, default=1, help="PyTorch intra-op threads per job (default 1)")
    p.add_argument("--jobs", type=int, default=1,
                   help="trainings run at once in worker processes (default 1; same results for any value)")
    p.add_argument("--data", choices=["synthetic", "recorded"], default="synthetic",
                   help="what the dataset holds, for the cards (default synthetic)")
    p.add_argument("--no-publish", action="store_true",
                   help="full run: do not copy the models and reports into the repository")
    p.add_argument("--folds", type=int, metavar="N",
                   help="hold out only the first N subjects of each analysis (a partial LOSO; the cards' "
                        "scores.folds and the report say so); default: every subject")
    p.add_argument("--analyses", type=_names([a.key for a in ANALYSES]), metavar="KEY,...",
                   help="run only these analyses (" + ", ".join(a.key for a in ANALYSES) + "); default: all. "
                        "A task's models are exported only when its main analysis runs")
    p.add_argument("--sources", type=_names(list(SOURCES)), metavar="SRC,...",
                   help="train only these sources (mocap, flow); default: every source the dataset has")
    p.add_argument("--export", type=_names(list(SOURCES)), metavar="SRC,...",
                   help="export and publish the final models of only these sources (the others still run "
                        "LOSO, e.g. for the fusion); default: every trained source")
    p.add_argument("--note", help="added to the cards' training.note and the report (e.g. the data's "
                                  "calibration status)")
    p.add_argument("--reports-subdir", metavar="NAME",
                   help="publish the report into reports/NAME/ instead of reports/")
    args = p.parse_args(argv)
    if args.threads < 1 or args.jobs < 1:
        p.error("--threads and --jobs must be at least 1")
    if args.folds is not None and args.folds < 1:
        p.error("--folds must be at least 1")
    if args.reports_subdir is not None and (not args.reports_subdir or "/" in args.reports_subdir
                                            or args.reports_subdir.startswith(".")):
        p.error("--reports-subdir: one plain folder name")
    try:
        return run(args)
    except TrainError as e:
        print(f"train.py: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
