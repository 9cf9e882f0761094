"""The training set: `careful dataset`'s arrays checked against docs/models.md, the paper's analyses
(which rows each uses), one source's inputs for one kind of model, and the validation splits."""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from .common import FIXED_FRAMES, PADDED_FRAMES, SOURCES, TrainError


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
# Analyses (the paper's)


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


def split_by_subjects(rows: np.ndarray, subjects: np.ndarray, count: int, seed: int):
    """(fit rows, validation rows): the rows of `count` whole subjects (seeded) validate, so that the
    validation answers, and what is fitted on them (calibration, early thresholds), are answers to
    people the network never saw, as the held-out subject's are. With fewer than two subjects the
    split falls back to one row in five (there is no one else to validate on)."""
    present = np.unique(subjects[rows])
    if len(present) < 2:
        order = rows[np.random.default_rng(seed).permutation(len(rows))]
        k = max(1, len(rows) // 5) if len(rows) >= 2 else 0
        return np.sort(order[k:]), np.sort(order[:k])
    count = min(max(count, 1), len(present) - 1)
    chosen = np.random.default_rng(seed).choice(present, size=count, replace=False)
    val = np.isin(subjects[rows], chosen)
    return rows[~val], rows[val]


def flow_method(ds: Dataset) -> str:
    """The optical flow the dataset's flow rows come from (`careful dataset --flow`); datasets
    written before the field were all Farneback's."""
    return ds.meta.get("flow_method", "farneback")


# The synthetic iCub camera every dataset so far was rendered with (`careful synth --camera`:
# 320x240, grabbed at 30 Hz of which about 22 a second arrive): what a dataset without a
# `camera` field had.
PAPER_CAMERA = {"width": 320, "height": 240, "rate_hz": 22.0}


def camera(ds: Dataset) -> dict:
    """The image size and rate the dataset's flow was computed at (the card's `input.camera`)."""
    cam = ds.meta.get("camera") or PAPER_CAMERA
    return {"width": int(cam["width"]), "height": int(cam["height"]), "rate_hz": float(cam["rate_hz"])}


def model_name(task: str, source: str, kind: str, ds: Dataset) -> str:
    """`<task>-<source>-<kind>`; flow models of a flow other than Farneback carry its name
    (`heavy-flow-dis-cnn_lstm`), so both sets can sit in one models/ folder."""
    if source == "flow" and flow_method(ds) != "farneback":
        return f"{task}-{source}-{flow_method(ds)}-{kind}"
    return f"{task}-{source}-{kind}"
