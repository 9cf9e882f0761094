"""The networks (the paper's CNN-LSTM-DNN and LSTM-DNN) with the normalisation baked into their graph.

Importing this module imports PyTorch: `cli` imports it only once the arguments and the dataset
are checked, so `--help` and input errors need no PyTorch.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .common import FIXED_FRAMES, SUBSEQUENCES, TRANSFORMS
from .config import Config

_configured = False


def configure_torch(threads: int):
    """Deterministic, fixed-thread PyTorch (once per process)."""
    global _configured
    if _configured:
        return
    torch.set_num_threads(threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass  # already set in this process
    torch.use_deterministic_algorithms(True)
    _configured = True


def log1p_exact(x):
    """log(1 + x) to a few float32 ulp in operators ONNX has (opset 17 has no Log1p): the exporter
    writes `torch.log1p` as Log(1 + x), which for a small x keeps only the digits of 1 + x (a relative
    error up to 1e-4 at x = 1e-3, which ONNX Runtime then differed from PyTorch by 1-3e-5 in a
    probability). Goldberg's form: with u = 1 + x rounded, log(u) * x / (u - 1) is exact to a few
    ulp; where u rounds to 1, log1p(x) = x to float32 precision."""
    u = 1 + x
    d = u - 1
    return torch.where(d == 0, x, torch.log(u) * (x / d))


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
        """Logits from the LSTM's output at one or more frames."""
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


class LstmEveryMoment(LstmDnn):
    """The LSTM-DNN for every moment: its head reads the LSTM's output and the current frame's
    normalised features, so the first frames' answers need not pass through the recurrent state
    alone. Still one LSTM node whose state is the graph's only memory: the answer after a frame
    depends on the state and that frame, so feeding frames incrementally gives the same answers."""

    def __init__(self, cfg: Config, norm, dropout: float):
        super().__init__(cfg, norm)
        self.dense = nn.Linear(cfg.lstm_units + 4, cfg.lstm_dense_units)
        self.drop = nn.Dropout(dropout)

    def prefix_logits(self, features):
        x = self.norm(features)
        y, _ = self.lstm(x)
        return self.head(torch.cat([y, x], dim=-1))

    def forward(self, features, mask):
        logits = self.prefix_logits(features)
        last = mask - F.pad(mask[:, 1:], (0, 1))  # 1 at the last real frame, as LstmDnn
        return (logits * last.unsqueeze(-1)).sum(dim=1)


class Probabilities(nn.Module):
    """The exported form: logits -> softmax probabilities, column 1 the positive class."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, *inputs):
        return F.softmax(self.model(*inputs), dim=-1)


def normalisation_stats(x: np.ndarray, mask: np.ndarray | None, transforms=TRANSFORMS):
    """Mean and std per feature after the transforms, over real frames only."""
    frames = x[mask] if mask is not None else x.reshape(-1, 4)
    frames = frames.astype(np.float64)
    for j, t in enumerate(transforms):
        if t == "log1p":
            frames[:, j] = np.log1p(frames[:, j])
    mean = frames.mean(axis=0)
    std = frames.std(axis=0)
    std = np.where(std > 1e-6, std, 1.0)
    return mean.tolist(), std.tolist()


def build_model(kind: str, cfg: Config, mean, std, transforms=TRANSFORMS, every_moment: bool = False):
    """A fresh network of the given kind with its normalisation layer (`every_moment`: the LSTM
    whose head also reads the current frame, `LstmEveryMoment`)."""
    norm = Normalise([t == "log1p" for t in transforms], mean, std)
    if kind == "cnn_lstm":
        return CnnLstm(cfg, norm)
    return LstmEveryMoment(cfg, norm, cfg.every_frame_dropout) if every_moment else LstmDnn(cfg, norm)
