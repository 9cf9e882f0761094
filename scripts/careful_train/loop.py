"""The training loop (Adam, the loss of each recipe, early stopping), predictions, and leave-one-subject-out."""
from __future__ import annotations

import copy
import dataclasses
import math
import time

import numpy as np
import torch
import torch.nn.functional as F

from .common import PADDED_FRAMES
from .config import Config, Recipe, derived_seed
from .data import Analysis, Dataset, Inputs, analysis_rows, inputs_for, split_by_subjects, split_validation
from .models import build_model, normalisation_stats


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


def frame_weights(mask, last_weight: float):
    """Per transport and frame, the weight of that frame's answer in the loss: (1 - last_weight) / n
    on each of its n frames, plus last_weight on the last; each transport's weights sum to 1."""
    n = mask.sum(dim=1, keepdim=True)
    last = mask - F.pad(mask[:, 1:], (0, 1))
    return (1 - last_weight) * mask / n + last_weight * last


def every_frame_loss(model, inp: Inputs, y_t, rows: np.ndarray, last_weight: float = 0.0):
    """(loss, frames right, transports) of the answers after every frame of rows: the cross-entropy
    of each frame's answer, weighted by `frame_weights` so that every transport counts once; frames
    right is the mean over each transport's frames, summed over transports."""
    x, mask = batch_tensors(inp, rows)
    logits = model.prefix_logits(x)  # [B, T, 2]
    b, t = mask.shape
    target = y_t[rows].unsqueeze(1).expand(b, t)
    ce = F.cross_entropy(logits.reshape(b * t, 2), target.reshape(-1), reduction="none").reshape(b, t)
    loss = (ce * frame_weights(mask, last_weight)).sum() / b
    right = float(((logits.argmax(-1) == target).float() * mask / mask.sum(dim=1, keepdim=True)).sum())
    return loss, right, b


def every_frame_brier(model, inp: Inputs, y_t, rows: np.ndarray, last_weight: float = 0.0) -> tuple:
    """(Brier score (p - y)^2 of the answers after every frame, weighted as the loss, frames right as
    `every_frame_loss`), both summed over the transports. The Brier score is bounded, so one subject
    unlike the others (subject 8 moves carefully whatever it carries) cannot drive early stopping
    the way its log loss could."""
    x, mask = batch_tensors(inp, rows)
    logits = model.prefix_logits(x)
    y = y_t[rows].unsqueeze(1)
    err = (F.softmax(logits, dim=-1)[..., 1] - y.float()) ** 2
    right = ((logits.argmax(-1) == y).float() * mask / mask.sum(dim=1, keepdim=True)).sum()
    return float((err * frame_weights(mask, last_weight)).sum()), float(right)


@dataclasses.dataclass
class Fit:
    """A trained network with its learning curves."""

    model: object
    history: list  # per epoch: train_loss, val_loss, val_acc, train_acc
    best_epoch: int
    mean: list
    std: list


def _epoch_final(model, inp, y, y_t, order, opt, cfg) -> tuple:
    """One epoch of the paper's loss (the answer after the last frame); (summed loss, right, count)."""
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
    return total, correct, count


def _epoch_every_frame(model, inp, y, y_t, order, opt, cfg) -> tuple:
    """One epoch of the loss after every frame; (summed loss, frames right per transport, count)."""
    total, count, correct = 0.0, 0, 0.0
    for s in range(0, len(order), cfg.batch):
        b = order[s:s + cfg.batch]
        ce, right, n = every_frame_loss(model, inp, y_t, b, cfg.last_frame_weight)
        loss = ce + penalty(model, cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
        total += float(ce.detach()) * n
        count += n
        correct += right
    return total, correct, count


def _validate(recipe: Recipe, model, inp, y, y_t, val_rows, cfg: Config) -> tuple:
    """(what early stopping minimises, validation accuracy) in the recipe's terms: the final answer's
    log loss and accuracy, or the Brier score of every frame's answer and their mean accuracy."""
    if recipe.objective == "final":
        pv = predict(model, inp, val_rows)
        return log_loss(pv, y[val_rows]), accuracy(pv, y[val_rows])
    model.eval()
    total, right = 0.0, 0.0
    with torch.no_grad():
        for s in range(0, len(val_rows), 256):
            brier, r = every_frame_brier(model, inp, y_t, val_rows[s:s + 256], cfg.last_frame_weight)
            total += brier
            right += r
    return total / len(val_rows), right / len(val_rows)


def fit_model(recipe: Recipe, inp: Inputs, y: np.ndarray, fit_rows: np.ndarray, val_rows: np.ndarray,
              cfg: Config, seed: int) -> Fit:
    """Adam + cross-entropy + penalty, batch 16, early stopping on the validation loss."""
    mean, std = normalisation_stats(inp.x[fit_rows], None if inp.mask is None else inp.mask[fit_rows] > 0,
                                    recipe.transforms)
    torch.manual_seed(seed)
    model = build_model(recipe.kind, cfg, mean, std, recipe.transforms, recipe.objective == "every_frame")
    opt = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate_for(recipe))
    gen = np.random.default_rng(seed)
    y_t = torch.from_numpy(y.astype(np.int64))
    epoch_fn = _epoch_final if recipe.objective == "final" else _epoch_every_frame
    patience = cfg.patience_for(recipe)
    best_loss, best_state, best_epoch, wait = math.inf, None, 0, 0
    history = []
    for epoch in range(1, cfg.epochs_max + 1):
        model.train()
        order = fit_rows[gen.permutation(len(fit_rows))]
        total, correct, count = epoch_fn(model, inp, y, y_t, order, opt, cfg)
        val_loss, val_acc = _validate(recipe, model, inp, y, y_t, val_rows, cfg)
        history.append({"epoch": epoch, "train_loss": total / max(count, 1),
                        "train_acc": correct / max(count, 1), "val_loss": val_loss, "val_acc": val_acc})
        if val_loss < best_loss:
            best_loss, best_epoch, wait = val_loss, epoch, 0
            best_state = copy.deepcopy(model.state_dict())
        else:
            wait += 1
            if wait >= patience:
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


def mean_std(values) -> dict:
    """{"mean", "std"} over folds (population std, as numpy's default); NaN-free or null."""
    v = np.array([x for x in values if not (isinstance(x, float) and math.isnan(x))], np.float64)
    if len(v) == 0:
        return {"mean": None, "std": None}
    return {"mean": float(v.mean()), "std": float(v.std())}


@dataclasses.dataclass
class Answers:
    """One model's answers to some rows: the final P(positive) and, for an LSTM, P after every frame."""

    rows: np.ndarray
    p: np.ndarray
    prefix_p: np.ndarray | None = None  # [len(rows), 132], NaN past each row's length


@dataclasses.dataclass
class FoldResult:
    """One LOSO fold of one (analysis, source, recipe)."""

    subject: int
    train_acc: float
    test_acc: float
    test: Answers
    fit: Answers
    val: Answers
    history: list
    best_epoch: int
    seconds: float
    # The fold's model answering the held-out subject's rows of other datasets (--also-evaluate).
    other: dict = dataclasses.field(default_factory=dict)

    @property
    def test_rows(self) -> np.ndarray:
        """The held-out subject's rows."""
        return self.test.rows

    @property
    def test_p(self) -> np.ndarray:
        """P(positive) for the held-out subject's rows."""
        return self.test.p


def answers(model, inp: Inputs, rows: np.ndarray, kind: str) -> Answers:
    """The model's answers to rows (and after every frame for an LSTM)."""
    return Answers(rows=rows, p=predict(model, inp, rows),
                   prefix_p=predict_prefixes(model, inp, rows) if kind == "lstm" else None)


def fold_split(ds: Dataset, a: Analysis, recipe: Recipe, train: np.ndarray, y: np.ndarray, subj: int,
               cfg: Config) -> tuple:
    """(fit rows, validation rows) of one fold. The split is drawn over the rows regardless of source,
    so MoCap and flow models of a fold fit and validate on the same transports (what fusion needs)."""
    if recipe.validation == "subjects":
        seed = derived_seed(cfg, a.key, "subjects", subj)
        fit_rows, val_rows = split_by_subjects(train, ds["subject"], cfg.validation_subjects, seed)
    else:
        seed = derived_seed(cfg, a.key, recipe.seed_key, subj)
        fit_rows, val_rows = split_validation(train, y, cfg.validation_fraction, seed)
    if cfg.max_train_rows is not None:
        fit_rows = np.sort(np.random.default_rng(seed).permutation(fit_rows)[:cfg.max_train_rows])
    return fit_rows, val_rows


def loso(ds: Dataset, a: Analysis, source: str, recipe: Recipe, cfg: Config, log, others=()) -> list:
    """Leave-one-subject-out over the analysis' subjects; one FoldResult per held-out subject.
    `others`: (name, Dataset) pairs whose rows of the held-out subject each fold's model answers too."""
    inp = inputs_for(ds, source, recipe.kind)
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
        fit_rows, val_rows = fold_split(ds, a, recipe, train, y, subj, cfg)
        fit_rows, val_rows, test = (r[inp.ok[r]] for r in (fit_rows, val_rows, test))
        if len(test) == 0 or len(fit_rows) == 0 or len(val_rows) == 0:
            log(f"  {a.key} {source} {recipe.key}: subject {subj} skipped (no {source} transports)")
            continue
        fit = fit_model(recipe, inp, y, fit_rows, val_rows, cfg,
                        derived_seed(cfg, a.key, source, recipe.seed_key, subj))
        test_a = answers(fit.model, inp, test, recipe.kind)
        fit_a = Answers(rows=fit_rows, p=predict(fit.model, inp, fit_rows))
        fr = FoldResult(subject=subj, train_acc=accuracy(fit_a.p, y[fit_rows]), test_acc=accuracy(test_a.p, y[test]),
                        test=test_a, fit=fit_a, val=answers(fit.model, inp, val_rows, recipe.kind),
                        history=fit.history, best_epoch=fit.best_epoch, seconds=0.0)
        for name, other in others:
            o_inp = inputs_for(other, source, recipe.kind)
            o_rows = np.flatnonzero(analysis_rows_mask(other, a) & (other["subject"] == subj) & o_inp.ok)
            if len(o_rows):
                fr.other[name] = answers(fit.model, o_inp, o_rows, recipe.kind)
        fr.seconds = time.monotonic() - t0
        log(f"  {a.key:22s} {source:5s} {recipe.key:10s} subject {subj:2d}: train {fr.train_acc:.3f} "
            f"test {fr.test_acc:.3f} ({len(fr.history)} epochs, best {fr.best_epoch}, {fr.seconds:.1f} s)")
        folds.append(fr)
    return folds


def analysis_rows_mask(ds: Dataset, a: Analysis) -> np.ndarray:
    """The analysis' rows as a boolean mask over the dataset."""
    m = np.zeros(ds.rows, bool)
    m[analysis_rows(ds, a)] = True
    return m
