"""The constants every part of the training shares (the contract's names: docs/models.md) and its error."""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent.parent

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


def log(msg: str):
    """A progress line on stderr."""
    import sys
    print(msg, file=sys.stderr, flush=True)


def torch_version() -> str:
    """PyTorch's version (for the cards and the report)."""
    import torch
    return torch.__version__
