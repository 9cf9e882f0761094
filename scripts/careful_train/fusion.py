"""Late fusion of the MoCap and flow answers: the paper-style fused scores of two models of a kind, and the
service's fused answers (the mean of the two sources' calibrated P) with their own early rule, the
fusion card (docs/models.md, "Fusion"). NumPy only."""
from __future__ import annotations

import numpy as np

from . import calibration as C
from . import early as E
from .common import EARLY_TARGET, RATE_HZ
from .data import Analysis, Dataset, flow_method
from .evaluate import AnswerSet, FinalEvaluation, PartialEvaluation
from .loop import accuracy, mean_std

FUSION_RULES = ("mean", "product")


def fuse(p_mocap: np.ndarray, p_flow: np.ndarray, rule: str) -> np.ndarray:
    """Late fusion of the two sources' P(positive): their mean, or the normalised product."""
    if rule == "mean":
        return (p_mocap + p_flow) / 2
    num = p_mocap * p_flow
    return num / np.maximum(num + (1 - p_mocap) * (1 - p_flow), 1e-12)


def fused_folds(ds: Dataset, a: Analysis, recipe_key: str, results: dict) -> dict:
    """Per-rule fold accuracies of the fusion of MoCap and flow (rows that have both), raw P."""
    y = ds[a.task].astype(np.int64)
    m = {f.subject: f for f in results.get((a.key, "mocap", recipe_key), [])}
    fl = {f.subject: f for f in results.get((a.key, "flow", recipe_key), [])}
    out = {}
    for rule in FUSION_RULES:
        folds = []
        for subj in sorted(set(m) & set(fl)):
            fm, ff = m[subj], fl[subj]

            def common(rows_a, p_a, rows_b, p_b):
                both, ia, ib = np.intersect1d(rows_a, rows_b, return_indices=True)
                return both, fuse(p_a[ia], p_b[ib], rule)

            test_rows, test_p = common(fm.test.rows, fm.test.p, ff.test.rows, ff.test.p)
            fit_rows, fit_p = common(fm.fit.rows, fm.fit.p, ff.fit.rows, ff.fit.p)
            if len(test_rows) == 0:
                continue
            folds.append({"subject": subj, "train_acc": accuracy(fit_p, y[fit_rows]),
                          "test_acc": accuracy(test_p, y[test_rows]), "test_rows": test_rows, "test_p": test_p})
        out[rule] = folds
    return out


def flow_offset(ds: Dataset, rows: np.ndarray) -> np.ndarray:
    """Per row, d such that the flow's newest partial when MoCap's k-th frame comes is its (k + d)-th:
    the two transports' starts apart, in whole 22 Hz frames."""
    d = (ds["mocap_start"][rows] - ds["flow_start"][rows]) * RATE_HZ
    return np.floor(d + 1e-9).astype(np.int64)


def fused_prefixes(m: np.ndarray, f: np.ndarray, n_m: np.ndarray, n_f: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The fused partial after each MoCap frame k (mean of the MoCap answer after k frames and the
    flow's newest, after k + d of its frames, at most n_f); NaN where the flow has no partial yet."""
    out = np.full(m.shape, np.nan)
    k = np.arange(1, m.shape[1] + 1)[None, :]
    j = np.minimum(k + d[:, None], n_f[:, None])
    ok = (j >= 1) & (k <= n_m[:, None])
    r, c = np.nonzero(ok)
    out[r, c] = (m[r, c] + f[r, j[r, c] - 1]) / 2
    return out


def _pairs(a: AnswerSet, b: AnswerSet) -> tuple:
    """Indices into a and b of the entries with the same (fold, row)."""
    key_a = {(int(f), int(r)): i for i, (f, r) in enumerate(zip(a.fold, a.rows))}
    ia, ib = [], []
    for j, (f, r) in enumerate(zip(b.fold, b.rows)):
        i = key_a.get((int(f), int(r)))
        if i is not None:
            ia.append(i)
            ib.append(j)
    return np.array(ia, np.int64), np.array(ib, np.int64)


def _fused_set(ds, m: AnswerSet, m_cal, f: AnswerSet, f_cal) -> tuple:
    """(the MoCap entries that have a flow answer too, their fused partials, their MoCap partials)."""
    im, jf = _pairs(m, f)
    order = np.argsort(im)
    im, jf = im[order], jf[order]
    base = m.where(np.isin(np.arange(len(m)), im))
    fused = fused_prefixes(m_cal[im], f_cal[jf], m.n[im], f.n[jf], flow_offset(ds, m.rows[im]))
    return base, fused, m_cal[im]


def evaluate_fusion(ds: Dataset, a: Analysis, me: PartialEvaluation, fe: PartialEvaluation,
                    mf: FinalEvaluation, ff: FinalEvaluation, target: float = EARLY_TARGET) -> dict:
    """The fusion card's `early` (thresholds by MoCap k on the fused confidence, validated on the
    validation folds; test per held-out subject with everything fitted without it) and `scores`
    (LOSO test of the fused final: the mean of the two final models' calibrated P)."""
    val, val_fused, _ = _fused_set(ds, me.val, me.val_cal, fe.val, fe.val_cal)
    thresholds = E.choose_thresholds(val_fused, val.n, val.y, target)
    vk, vp = E.early_answers(val_fused, val.n, thresholds)
    test, test_fused, test_m = _fused_set(ds, me.test, me.test_cal, fe.test, fe.test_cal)
    k_all = np.zeros(len(test), np.int64)
    p_all = np.full(len(test), np.nan)
    for s in np.unique(test.fold):
        cm, _ = me.fold_calibrations[int(s)]
        cf, _ = fe.fold_calibrations[int(s)]
        keep_m, keep_f = me.val.subject != s, fe.val.subject != s
        vs_m, vs_f = me.val.where(keep_m), fe.val.where(keep_f)
        vs, vs_fused, _ = _fused_set(ds, vs_m, cm.apply_prefixes(vs_m.prefix_p), vs_f, cf.apply_prefixes(vs_f.prefix_p))
        ts = E.choose_thresholds(vs_fused, vs.n, vs.y, target)
        sel = test.fold == s
        k_all[sel], p_all[sel] = E.early_answers(test_fused[sel], test.n[sel], ts)
    # The fused final: mean of each source's calibrated final (nested), where both answered.
    fin_m = {(int(f), int(r)): p for f, r, p in zip(mf.test.fold, mf.test.rows, mf.test_p)}
    fin_f = {(int(f), int(r)): p for f, r, p in zip(ff.test.fold, ff.test.rows, ff.test_p)}
    both = sorted(set(fin_m) & set(fin_f))
    y = ds[a.task].astype(np.int64)
    fold_acc = {}
    for key in both:
        fold_acc.setdefault(key[0], []).append(int(((fin_m[key] + fin_f[key]) / 2 >= 0.5) == y[key[1]]))
    accs = [float(np.mean(v)) for _, v in sorted(fold_acc.items())]
    fused_final = {key: (fin_m[key] + fin_f[key]) / 2 for key in both}
    # Before the flow has a partial, the service says only MoCap's: the curves read that.
    said = np.where(np.isnan(test_fused), test_m, test_fused)
    curves = []
    for s in np.unique(test.fold):
        sel = np.flatnonzero(test.fold == s)
        fin = np.array([fused_final.get((int(s), int(r)), np.nan) for r in test.rows[sel]])
        pp = said[sel]
        own = pp[np.arange(len(sel)), test.n[sel] - 1]
        curves.append((pp, test.n[sel], test.y[sel], np.where(np.isnan(fin), own, fin)))
    early = {
        "rule": "confidence_by_frames",
        "frames_of": "mocap",
        "target_precision": target,
        "thresholds": [{"frames_max": f, "threshold": t} for f, t in zip(C.FRAME_BUCKETS, thresholds)],
        "validation": E.early_stats(vk, vp, val.n, val.y),
        "test": E.early_stats(k_all, p_all, test.n, test.y),
        "accuracy_by_fraction": E.accuracy_by_fraction([c[:3] for c in curves]),
        "accuracy_by_ms": E.accuracy_by_ms(curves, int(test.n.max()) if len(test) else 1),
    }
    scores = {"loso_test_accuracy": mean_std(accs), "folds": len(accs), "transports": len(both),
              "fold_test": accs}
    return {"early": early, "scores": scores, "ece_test": C.ece_by_fraction(said, test.n, test.y)}


def fusion_card(task: str, ds: Dataset, fusion: dict, cards: dict, data_kind: str, note: str | None) -> dict:
    """`models/<task>-fused[-<flow>].json`: the fused answers' rule and scores; `cards`: the names of the
    source models it was validated with."""
    from .cards import CARD_FORMAT, data_note
    method = flow_method(ds)
    return {
        "format": CARD_FORMAT,
        "kind": "fusion",
        "name": fusion_name(task, ds),
        "task": task,
        "rule": "mean",
        "sources": ["mocap", "flow"],
        "input": {"flow_method": method},
        "validated_with": cards,
        "training": {"data": data_kind, "note": data_note(data_kind, note), "dataset": ds.path.name,
                     "dataset_sha256": ds.sha256},
        "early": fusion["early"],
        "scores": fusion["scores"],
        "calibration": {"ece_test": fusion["ece_test"],
                        "note": "the mean of two calibrated P, not recalibrated; its ECE on LOSO test"},
    }


def fusion_name(task: str, ds: Dataset) -> str:
    """`<task>-fused` for Farneback's flow, `<task>-fused-<flow>` for another."""
    method = flow_method(ds)
    return f"{task}-fused" if method == "farneback" else f"{task}-fused-{method}"
