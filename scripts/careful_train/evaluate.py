"""What a card says about its answers, measured on the LOSO folds: the calibration fitted on the
validation answers, its error, the early rule and its precision, and the accuracy curves.

Two fits of everything: the card's, on every validation answer of the LOSO folds, and for the test
numbers one per held-out subject, on the validation answers without that subject's transports
(nested), so that no test number has seen its own subject. NumPy only.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from . import calibration as C
from . import early as E
from .common import EARLY_TARGET, PADDED_FRAMES, RATE_HZ
from .data import Dataset


@dataclasses.dataclass
class AnswerSet:
    """Answers of the LOSO fold models to some transports, one entry per (fold, row)."""

    fold: np.ndarray  # the held-out subject of the fold whose model answered
    rows: np.ndarray
    subject: np.ndarray
    n: np.ndarray  # the transport's frames (of the source answered)
    y: np.ndarray
    p: np.ndarray  # P(positive) of the whole transport
    prefix_p: np.ndarray | None  # [len, 132] after every frame (LSTM), NaN past n

    def where(self, keep: np.ndarray) -> "AnswerSet":
        """The entries where keep is true."""
        return AnswerSet(self.fold[keep], self.rows[keep], self.subject[keep], self.n[keep], self.y[keep],
                         self.p[keep], None if self.prefix_p is None else self.prefix_p[keep])

    def __len__(self):
        return len(self.rows)


def answer_set(folds: list, which: str, ds: Dataset, task: str, source: str) -> AnswerSet:
    """The validation (`which="val"`) or test (`"test"`) answers of all folds."""
    parts = [(f.subject, getattr(f, which)) for f in folds]
    rows = np.concatenate([a.rows for _, a in parts]) if parts else np.zeros(0, np.int64)
    fold = np.concatenate([np.full(len(a.rows), s) for s, a in parts]) if parts else np.zeros(0, np.int64)
    p = np.concatenate([a.p for _, a in parts]) if parts else np.zeros(0)
    pp = None
    if parts and parts[0][1].prefix_p is not None:
        pp = np.concatenate([a.prefix_p for _, a in parts]).astype(np.float64)
    return AnswerSet(fold=fold, rows=rows, subject=ds["subject"][rows].astype(np.int64),
                     n=ds[f"{source}_frames"][rows].astype(np.int64), y=ds[task][rows].astype(np.int64),
                     p=p.astype(np.float64), prefix_p=pp)


def other_set(folds: list, name: str, other: Dataset, task: str, source: str) -> AnswerSet:
    """The fold models' answers to another dataset's rows of their held-out subjects (--also-evaluate)."""
    class _F:  # the shape answer_set reads
        def __init__(self, f):
            self.subject = f.subject
            self.test = f.other[name]
    return answer_set([_F(f) for f in folds if name in f.other], "test", other, task, source)


def per_fold(s: AnswerSet) -> list:
    """The set split by fold, in fold order."""
    return [s.where(s.fold == f) for f in np.unique(s.fold)]


# ---------------------------------------------------------------------------------------------
# Final answers (the whole transport)


@dataclasses.dataclass
class FinalEvaluation:
    """The final answers' calibration: the card's fit and the nested test answers, calibrated."""

    calibration: C.FinalCalibration
    test: AnswerSet
    test_p: np.ndarray  # calibrated, nested
    ece_validation: float | None
    ece_test: float | None
    fold_calibrations: dict  # held-out subject -> FinalCalibration fitted without it

    def calibrated_accuracy(self) -> float | None:
        """LOSO test accuracy of the calibrated final answers (mean over folds): what the service says."""
        accs = [float(np.mean((self.test_p[self.test.fold == s] >= 0.5) == self.test.y[self.test.fold == s]))
                for s in np.unique(self.test.fold)]
        return float(np.mean(accs)) if accs else None

    def card(self) -> dict:
        """The card's `calibration.final`, the final answers' ECE and their calibrated accuracy."""
        return {"final": self.calibration.card(), "ece_final": {"validation": self.ece_validation,
                                                                 "test": self.ece_test},
                "final_accuracy_test": self.calibrated_accuracy()}


def evaluate_final(val: AnswerSet, test: AnswerSet) -> FinalEvaluation:
    """Platt on the validation final answers; on test, each subject with the fit without it."""
    cal = C.fit_final(val.p, val.y)
    test_p = np.zeros(len(test))
    fold_cals = {}
    for s in np.unique(test.fold):
        keep = val.subject != s
        fold_cals[int(s)] = cs = C.fit_final(val.p[keep], val.y[keep])
        sel = test.fold == s
        test_p[sel] = cs.apply(test.p[sel])
    return FinalEvaluation(calibration=cal, test=test, test_p=test_p, ece_validation=C.ece(cal.apply(val.p), val.y),
                           ece_test=C.ece(test_p, test.y), fold_calibrations=fold_cals)


def final_answers_to(fe: FinalEvaluation, other: AnswerSet) -> dict:
    """(fold, row) -> the final model's calibrated answer to another dataset's row, each with the
    calibration fitted without its fold's subject."""
    out = {}
    for s in np.unique(other.fold):
        if int(s) not in fe.fold_calibrations:
            continue
        sel = other.fold == s
        for r, p in zip(other.rows[sel], fe.fold_calibrations[int(s)].apply(other.p[sel])):
            out[(int(s), int(r))] = float(p)
    return out


# ---------------------------------------------------------------------------------------------
# Partial answers (after every frame)


@dataclasses.dataclass
class PartialEvaluation:
    """Everything the partial model's card says, and the calibrated answers behind it."""

    calibration: C.PartialCalibration
    thresholds: list
    val: AnswerSet
    val_cal: np.ndarray  # validation answers, calibrated with the card's fit
    test: AnswerSet
    test_cal: np.ndarray  # test answers, calibrated without their subject (nested)
    test_early: tuple  # (k, P) of each test transport's early answer (nested rule)
    fold_calibrations: dict  # held-out subject -> (PartialCalibration, thresholds) fitted without it
    block: dict  # the card's `early`
    calibration_block: dict  # the card's `calibration` (partial part)
    raw_by_fraction: list  # uncalibrated, for the report


def nested_partial(val: AnswerSet, subject: int, target: float) -> tuple:
    """(calibration, thresholds) fitted on the validation answers without `subject`'s transports."""
    keep = val.subject != subject
    pp, n, y = val.prefix_p[keep], val.n[keep], val.y[keep]
    cal = C.fit_partial(pp, n, y)
    return cal, E.choose_thresholds(cal.apply_prefixes(pp), n, y, target)


def evaluate_partial(val: AnswerSet, test: AnswerSet, final_test_p: dict, target: float = EARLY_TARGET) -> PartialEvaluation:
    """The partial model's calibration, early rule and curves. `final_test_p`: (fold, row) -> the
    calibrated final answer the service would give at the transport's end (for the curve by time)."""
    cal = C.fit_partial(val.prefix_p, val.n, val.y)
    val_cal = cal.apply_prefixes(val.prefix_p)
    thresholds = E.choose_thresholds(val_cal, val.n, val.y, target)
    test_cal = np.full_like(test.prefix_p, np.nan)
    k_all = np.zeros(len(test), np.int64)
    p_all = np.full(len(test), np.nan)
    fold_cals = {}
    for s in np.unique(test.fold):
        cs, ts = nested_partial(val, int(s), target)
        fold_cals[int(s)] = (cs, ts)
        sel = test.fold == s
        test_cal[sel] = cs.apply_prefixes(test.prefix_p[sel])
        k_all[sel], p_all[sel] = E.early_answers(test_cal[sel], test.n[sel], ts)
    vk, vp = E.early_answers(val_cal, val.n, thresholds)
    block = {
        "rule": "confidence_by_frames",
        "target_precision": target,
        "thresholds": [{"frames_max": f, "threshold": t} for f, t in zip(C.FRAME_BUCKETS, thresholds)],
        "validation": E.early_stats(vk, vp, val.n, val.y),
        "test": E.early_stats(k_all, p_all, test.n, test.y),
    }
    curves = curves_of(test, test_cal, final_test_p)
    block.update(curves)
    raw = E.accuracy_by_fraction([(f.prefix_p, f.n, f.y) for f in per_fold(test)])
    cal_block = {
        "method": "platt",
        "fitted_on": "validation transports of the LOSO folds (whole training subjects held back from fitting; "
                     "never the held-out subject)",
        "partial": cal.card(),
        "ece": {"validation": C.ece_by_fraction(val_cal, val.n, val.y),
                "test": C.ece_by_fraction(test_cal, test.n, test.y)},
        "confident_partials_test": C.confident_partials(test_cal, test.n, test.y),
        "confident_partials_test_uncalibrated": C.confident_partials(test.prefix_p, test.n, test.y),
    }
    return PartialEvaluation(calibration=cal, thresholds=thresholds, val=val, val_cal=val_cal, test=test,
                             test_cal=test_cal, test_early=(k_all, p_all), fold_calibrations=fold_cals,
                             block=block, calibration_block=cal_block, raw_by_fraction=raw)


def curves_of(test: AnswerSet, test_cal: np.ndarray, final_test_p: dict) -> dict:
    """The card's accuracy curves of calibrated answers (mean over folds): after a fraction of each
    transport, and after a time from its start (an ended transport counts with its final answer)."""
    folds = []
    for s in np.unique(test.fold):
        sel = np.flatnonzero(test.fold == s)
        fin = np.array([final_test_p.get((int(s), int(r)), np.nan) for r in test.rows[sel]])
        # Without the final model's answer to a row (another source's rows), its own last answer.
        own = test_cal[sel, test.n[sel] - 1]
        folds.append((test_cal[sel], test.n[sel], test.y[sel], np.where(np.isnan(fin), own, fin)))
    return {"accuracy_by_fraction": E.accuracy_by_fraction([f[:3] for f in folds]),
            "accuracy_by_ms": E.accuracy_by_ms(folds, int(test.n.max()) if len(test) else 1)}


def evaluate_on(ev: PartialEvaluation, other: AnswerSet, final_other_p: dict) -> dict:
    """The fold models' answers to another dataset's transports (e.g. online bounds), calibrated and
    ruled as the held-out subject's were (the nested fits): curves, ECE and the early answers."""
    cal = np.full_like(other.prefix_p, np.nan)
    k = np.zeros(len(other), np.int64)
    p = np.full(len(other), np.nan)
    for s in np.unique(other.fold):
        if int(s) not in ev.fold_calibrations:
            continue
        cs, ts = ev.fold_calibrations[int(s)]
        sel = other.fold == s
        cal[sel] = cs.apply_prefixes(other.prefix_p[sel])
        k[sel], p[sel] = E.early_answers(cal[sel], other.n[sel], ts)
    out = curves_of(other, cal, final_other_p)
    out["ece"] = C.ece_by_fraction(cal, other.n, other.y)
    out["early"] = E.early_stats(k, p, other.n, other.y)
    out["confident_partials"] = C.confident_partials(cal, other.n, other.y)
    return out


def seconds(frames) -> float:
    """Frames of 22 Hz as seconds."""
    return float(frames) / RATE_HZ


def empty_prefix(rows: int) -> np.ndarray:
    """[rows, 132] of NaN."""
    return np.full((rows, PADDED_FRAMES), np.nan)
