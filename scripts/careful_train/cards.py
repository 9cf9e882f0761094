"""Model cards, format 2 (docs/models.md, "Model card"): what a model is, how it was trained, its scores,
which answers it gives (`role`), how its probabilities are calibrated and when it answers early."""
from __future__ import annotations

import hashlib

import numpy as np

from . import calibration as C
from .common import (CLASSES, FEATURES, FIXED_FRAMES, KIND_LAYOUT, OPSET, PADDED_FRAMES, PAPER, RATE_HZ,
                     SYNTHETIC_NOTE, torch_version)
from .config import Config, Recipe
from .data import Dataset, camera, flow_method
from .export import LSTM_STATE_INPUTS

CARD_FORMAT = 2


def data_note(data_kind: str, note: str | None) -> str:
    """The card's `training.note`: what the data is, then the run's --note (e.g. its calibration status)."""
    base = SYNTHETIC_NOTE if data_kind == "synthetic" else "recorded data"
    return base if not note else f"{base}. {note}"


def roles(scores: dict) -> dict:
    """`role` per kind from the LOSO test accuracy of each exported kind ({kind: mean}): the more
    accurate kind gives the finals (the LSTM on a tie: it is the one trained for every moment), the
    LSTM the partials."""
    acc = {k: v for k, v in scores.items() if v is not None}
    final = max(acc, key=lambda k: (acc[k], k == "lstm")) if acc else "lstm"
    others = [k for k in acc if k != final]
    reason = f"LOSO test {100 * acc[final]:.2f} % ({final})" if final in acc else "no LOSO score"
    if others:
        reason += " against " + ", ".join(f"{100 * acc[k]:.2f} % ({k})" for k in others)
    return {k: {"partials": k == "lstm", "final": k == final, "final_reason": reason} for k in scores}


def calibration_cases(val_p: np.ndarray, val_k: np.ndarray | None, apply, count: int = 40, seed: int = 0) -> list:
    """Cases for the service's check of the calibration arithmetic: real validation answers (p_raw, as
    float32 gives it) with the calibrated P computed here in float64. `val_k`: the k of each answer
    (None: final answers, written with k null). Spread over the buckets of k, plus the answers
    closest to 0 and 1 (where the clip to [1e-6, 1 - 1e-6] acts)."""
    rng = np.random.default_rng(seed)
    p32 = np.asarray(val_p, np.float32)
    idx = []
    if val_k is not None:
        b = C.bucket_of(val_k)
        for bi in np.unique(b):
            where = np.flatnonzero(b == bi)
            idx.extend(rng.choice(where, size=min(3, len(where)), replace=False).tolist())
    rest = max(0, count - len(idx) - 2)
    idx.extend(rng.choice(len(p32), size=min(rest, len(p32)), replace=False).tolist())
    idx.extend([int(np.argmin(p32)), int(np.argmax(p32))])
    cases = []
    for i in dict.fromkeys(idx):
        p = float(p32[i])
        k = None if val_k is None else int(val_k[i])
        cal = float(apply(np.array([p], np.float64), None if k is None else np.array([k]))[0])
        cases.append({"k": k, "p_raw": p, "p_calibrated": cal})
    return cases


def card_for(name: str, task: str, source: str, recipe: Recipe, onnx_bytes: bytes, fit, ds: Dataset,
             cfg: Config, scores: dict, role: dict, calibration: dict | None, early: dict | None,
             data_kind: str, train_rows: int, note: str | None = None) -> dict:
    """The model card (docs/models.md, "Model card")."""
    kind = recipe.kind
    paper = PAPER.get((task, source, kind)) if recipe.objective == "final" else None
    return {
        "format": CARD_FORMAT,
        "name": name,
        "task": task,
        "source": source,
        "kind": kind,
        "file": f"{name}.onnx",
        "onnx_sha256": hashlib.sha256(onnx_bytes).hexdigest(),
        "opset": OPSET,
        "input": {
            "layout": KIND_LAYOUT[kind],
            "frames": FIXED_FRAMES if kind == "cnn_lstm" else PADDED_FRAMES,
            "features": FEATURES,
            "rate_hz": RATE_HZ,
            "names": ["features"] if kind == "cnn_lstm" else ["features", "mask"] + LSTM_STATE_INPUTS,
            "dynamic_time": kind == "lstm",
            **({"flow_method": flow_method(ds), "camera": camera(ds)} if source == "flow" else {}),
        },
        "output": {"name": "probabilities", "classes": CLASSES[task], "positive": 1},
        "normalisation": {"baked_into_graph": True, "transform": list(recipe.transforms), "mean": fit.mean,
                          "std": fit.std},
        "training": {
            "data": data_kind,
            "note": data_note(data_kind, note),
            "dataset": ds.path.name,
            "dataset_sha256": ds.sha256,
            "subjects": len(ds.subjects()),
            "rows": int(train_rows),
            "seed": cfg.seed,
            "recipe": recipe.key,
            "objective": recipe.objective,
            "validation": recipe.validation,
            "epochs_max": cfg.epochs_max,
            "epochs_trained": len(fit.history),
            "best_epoch": fit.best_epoch,
            "quick": cfg.quick,
            "threads": cfg.threads,
            "torch": torch_version(),
            "hyperparameters": cfg.hyperparameters(recipe),
        },
        "scores": {
            "loso_test_accuracy": scores["test"],
            "loso_train_accuracy": scores["train"],
            "folds": scores["folds"],
            "fold_subjects": scores["subjects"],
            "paper": None if paper is None else {"test_mean": paper[0], "test_std": paper[1], "table": paper[2]},
        },
        "role": role,
        "calibration": calibration,
        "early": early,
    }
