"""A training run: LOSO of every recipe, the cards' measurements, the shipped models, the report."""
from __future__ import annotations

import dataclasses
import json
import pickle
import time
from pathlib import Path

import numpy as np

from . import baselines, evaluate as EV
from .cards import calibration_cases, card_for, roles
from .common import KINDS, REPO, SOURCES, TASKS, TrainError, log
from .config import PARTIALS_RECIPE, RECIPE, RECIPES, Config, derived_seed, exported_recipe, quick_config
from .data import ANALYSES, Dataset, inputs_for, load_dataset, model_name, split_by_subjects, split_validation
from .export import (add_lstm_state, atomic_write, check_lstm_steps, check_onnx_graph, export_onnx, parity_cases,
                     parity_json, run_parity)
from .fusion import evaluate_fusion, fused_folds, fusion_card, fusion_name
from .loop import fit_model, loso, mean_std
from .models import configure_torch
from .reports import write_reports


def summarise(folds: list) -> dict:
    """Mean ± std of train and test accuracy over folds."""
    return {"train": mean_std([f.train_acc for f in folds]), "test": mean_std([f.test_acc for f in folds]),
            "folds": len(folds), "fold_test": [f.test_acc for f in folds], "subjects": [f.subject for f in folds]}


def train_final(ds: Dataset, task: str, source: str, recipe, cfg: Config) -> tuple:
    """The shipped model: all subjects, with the recipe's validation split held back for early stopping."""
    inp = inputs_for(ds, source, recipe.kind)
    y = ds[task].astype(np.int64)
    rows = np.flatnonzero(inp.ok)
    if recipe.validation == "subjects":
        seed = derived_seed(cfg, "final", task, "subjects")
        fit_rows, val_rows = split_by_subjects(rows, ds["subject"], cfg.validation_subjects, seed)
    else:
        seed = derived_seed(cfg, "final", task, recipe.seed_key)
        fit_rows, val_rows = split_validation(rows, y, cfg.validation_fraction, seed)
    if cfg.max_train_rows is not None:
        fit_rows = np.sort(np.random.default_rng(seed).permutation(fit_rows)[:cfg.max_train_rows])
    fit = fit_model(recipe, inp, y, fit_rows, val_rows, cfg, derived_seed(cfg, "final", task, source, recipe.seed_key))
    return fit, len(rows)


# Jobs run in this process or in worker processes (--jobs); each is seeded by its own name, so the
# results do not depend on how many run at once or in which order.
_WORKER = {}


def _worker_init(dataset_dir: str, others: list, threads: int):
    _WORKER["ds"] = load_dataset(Path(dataset_dir))
    _WORKER["others"] = [(Path(o).name, load_dataset(Path(o))) for o in others]
    configure_torch(threads)


def _loso_job(job):
    key, source, recipe_key, cfg = job
    a = next(a for a in ANALYSES if a.key == key)
    others = _WORKER["others"] if a.main else []
    return loso(_WORKER["ds"], a, source, RECIPE[recipe_key], cfg, log, others)


def _final_job(job):
    task, source, recipe_key, cfg = job
    ds = _WORKER["ds"]
    recipe = RECIPE[recipe_key]
    kind = recipe.kind
    name = model_name(task, source, kind, ds)
    t0 = time.monotonic()
    fit, train_rows = train_final(ds, task, source, recipe, cfg)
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


def run_jobs(fn, jobs: list, n_workers: int, dataset_dir: str, others: list, threads: int) -> list:
    """fn over jobs, in order; in worker processes when n_workers > 1."""
    if n_workers <= 1 or len(jobs) <= 1:
        if "ds" not in _WORKER:
            _worker_init(dataset_dir, others, threads)
        return [fn(j) for j in jobs]
    import concurrent.futures
    import multiprocessing
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx, initializer=_worker_init,
                                                initargs=(dataset_dir, others, threads)) as pool:
        return list(pool.map(fn, jobs))


@dataclasses.dataclass
class Moments:
    """The main analyses' measurements of the answers during and at the end of the movement."""

    final: dict = dataclasses.field(default_factory=dict)  # (key, source) -> FinalEvaluation
    final_kind: dict = dataclasses.field(default_factory=dict)  # (key, source) -> recipe key of the finals
    roles: dict = dataclasses.field(default_factory=dict)  # (key, source) -> {kind: role}
    partial: dict = dataclasses.field(default_factory=dict)  # (key, source) -> PartialEvaluation
    before: dict = dataclasses.field(default_factory=dict)  # (key, source) -> the paper LSTM's raw curves
    other: dict = dataclasses.field(default_factory=dict)  # (key, source, name) -> evaluate_on(...)
    fusion: dict = dataclasses.field(default_factory=dict)  # key -> evaluate_fusion(...)
    baseline: dict = dataclasses.field(default_factory=dict)  # (key, source) -> prefix baseline curves


def measure_moments(ds: Dataset, others: list, results: dict, summary: dict) -> Moments:
    """Roles, calibrations, early rules and curves of the main analyses (evaluate.py, fusion.py)."""
    mo = Moments()
    for a in ANALYSES:
        if not a.main:
            continue
        for source in ds.sources:
            exported = {k: summary.get((a.key, source, exported_recipe(k).key)) for k in KINDS}
            if any(v is None for v in exported.values()):
                continue
            mo.roles[(a.key, source)] = roles({k: v["test"]["mean"] for k, v in exported.items()})
            final_kind = next(k for k, r in mo.roles[(a.key, source)].items() if r["final"])
            fr = exported_recipe(final_kind).key
            mo.final_kind[(a.key, source)] = fr
            ffolds = results[(a.key, source, fr)]
            fe = EV.evaluate_final(EV.answer_set(ffolds, "val", ds, a.task, source),
                                   EV.answer_set(ffolds, "test", ds, a.task, source))
            mo.final[(a.key, source)] = fe
            final_p = {(int(f), int(r)): p for f, r, p in zip(fe.test.fold, fe.test.rows, fe.test_p)}
            pfolds = results[(a.key, source, PARTIALS_RECIPE)]
            pe = EV.evaluate_partial(EV.answer_set(pfolds, "val", ds, a.task, source),
                                     EV.answer_set(pfolds, "test", ds, a.task, source), final_p)
            mo.partial[(a.key, source)] = pe
            mo.before[(a.key, source)] = before_curves(ds, a, source, results)
            for name, other in others:
                o = EV.other_set(pfolds, name, other, a.task, source)
                of = EV.other_set(ffolds, name, other, a.task, source)
                if len(o) == 0:
                    continue
                o_final = EV.final_answers_to(fe, of)
                mo.other[(a.key, source, name)] = EV.evaluate_on(pe, o, o_final)
            mo.baseline[(a.key, source)] = baselines.prefix_curves(ds, a, source)
        if (a.key, "mocap") in mo.partial and (a.key, "flow") in mo.partial:
            mo.fusion[a.key] = evaluate_fusion(ds, a, mo.partial[(a.key, "mocap")], mo.partial[(a.key, "flow")],
                                               mo.final[(a.key, "mocap")], mo.final[(a.key, "flow")])
    return mo


def before_curves(ds: Dataset, a, source: str, results: dict) -> dict | None:
    """The paper LSTM's (loss at the end only) uncalibrated curves: today's cards' `early` curves."""
    folds = results.get((a.key, source, "lstm_paper"))
    if not folds:
        return None
    from . import early as E
    test = EV.answer_set(folds, "test", ds, a.task, source)
    per = EV.per_fold(test)
    return {"accuracy_by_fraction": E.accuracy_by_fraction([(f.prefix_p, f.n, f.y) for f in per]),
            "accuracy_by_ms": E.accuracy_by_ms([(f.prefix_p, f.n, f.y, f.p) for f in per], int(test.n.max()))}


LOSO_FORMAT = 1


def save_loso(path: Path, ds: Dataset, others: list, cfg: Config, jobs: list, answers: list, seconds: float):
    """Every LOSO fold's answers (and learning curves), so that `--reuse-loso` can measure and export
    again without training the folds again."""
    doc = {"format": LOSO_FORMAT, "dataset_sha256": ds.sha256, "others": {n: o.sha256 for n, o in others},
           "config": dataclasses.asdict(cfg), "jobs": [j[:3] for j in jobs], "answers": answers,
           "loso_s": seconds}
    atomic_write(path, pickle.dumps(doc, protocol=pickle.HIGHEST_PROTOCOL))


def reused_loso(path: Path, ds: Dataset, others: list, cfg: Config, jobs: list) -> list:
    """The fold answers a run saved (`DIR/loso.pickle`), if they are this run's: the same dataset,
    the same other datasets, the same settings and the same jobs; a clear error otherwise. Only
    files this training wrote belong here (a pickle runs code when loaded)."""
    try:
        doc = pickle.loads(path.read_bytes())
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError) as e:
        raise TrainError(f"--reuse-loso {path}: cannot be read ({e})") from e
    if not isinstance(doc, dict) or doc.get("format") != LOSO_FORMAT:
        raise TrainError(f"--reuse-loso {path}: not a loso.pickle written by this train.py")
    want = {"dataset_sha256": ds.sha256, "others": {n: o.sha256 for n, o in others},
            "config": dataclasses.asdict(cfg), "jobs": [j[:3] for j in jobs]}
    for key, value in want.items():
        if doc.get(key) != value:
            raise TrainError(f"--reuse-loso {path}: its `{key}` is not this run's ({doc.get(key)!r:.120} "
                             f"against {value!r:.120}); train the folds again")
    return doc["answers"], doc.get("loso_s")


def partial_calibration_cases(pe, seed: int) -> list:
    """Calibration cases of a partial model: validation answers after k frames, with the card's fit."""
    from .calibration import prefix_rows
    r, k, p = prefix_rows(pe.val.prefix_p, pe.val.n)
    return calibration_cases(p, k, lambda pp, kk: pe.calibration.apply(pp, kk), seed=seed)


def final_calibration_cases(fe, val_p: np.ndarray, seed: int) -> list:
    """Calibration cases of a final model (k null): validation final answers, with the card's fit."""
    return calibration_cases(val_p, None, lambda pp, _: fe.calibration.apply(pp), seed=seed)


def calibration_for(kind: str, key, mo: Moments, results: dict, ds: Dataset, task: str, source: str) -> tuple:
    """(the card's `calibration`, the parity file's calibration cases) of the exported model of `kind`."""
    role = mo.roles[key][kind]
    block, cases = None, []
    seed = derived_seed(Config(), "calibration-cases", task, source, kind)
    if role["partials"]:
        pe = mo.partial[key]
        block = dict(pe.calibration_block)
        cases += partial_calibration_cases(pe, seed)
    if role["final"]:
        fe = mo.final[key]
        folds = results[(key[0], source, mo.final_kind[key])]
        val = EV.answer_set(folds, "val", ds, task, source)
        if block is None:
            block = {"method": "platt",
                     "fitted_on": "validation transports of the LOSO folds (never the held-out subject)",
                     "ece": {"validation": [[1.0, fe.ece_validation]], "test": [[1.0, fe.ece_test]]}}
        block.update(fe.card())
        cases += final_calibration_cases(fe, val.p, seed + 1)
    return block, cases


def run(args) -> int:
    """The whole run (cli.main parses the arguments)."""
    t_start = time.monotonic()
    ds = load_dataset(Path(args.dataset))
    others = [(Path(o).name, load_dataset(Path(o))) for o in args.also_evaluate]
    cfg = quick_config(args.seed, args.threads) if args.quick else Config(seed=args.seed, threads=args.threads)
    if args.folds is not None:
        cfg = dataclasses.replace(cfg, max_folds=min(args.folds, cfg.max_folds or args.folds))
    configure_torch(cfg.threads)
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
    _WORKER.update(ds=ds, others=others)

    results, summary, per_model = {}, {}, {}
    t_loso = time.monotonic()
    n_folds = 0
    jobs = [(a.key, source, r.key, cfg) for a in analyses for r in RECIPES for source in ds.sources]
    other_dirs = [str(o) for o in args.also_evaluate]
    reused = None
    if args.reuse_loso is not None:
        answers, trained_s = reused_loso(Path(args.reuse_loso), ds, others, cfg, jobs)
        reused = {"file": str(args.reuse_loso), "trained_s": trained_s}
    else:
        answers = run_jobs(_loso_job, jobs, args.jobs, args.dataset, other_dirs, cfg.threads)
        save_loso(out / "loso.pickle", ds, others, cfg, jobs, answers, time.monotonic() - t_loso)
    for (key, source, rk, _), folds in zip(jobs, answers):
        if not folds:
            continue
        results[(key, source, rk)] = folds
        summary[(key, source, rk)] = summarise(folds)
        n_folds += len(folds)
        acc = per_model.setdefault((rk, source), [0.0, 0, 0])
        acc[0] += sum(f.seconds for f in folds)
        acc[1] += sum(len(f.history) for f in folds)
        acc[2] += len(folds)
    loso_s = time.monotonic() - t_loso
    fused = {}
    if len(ds.sources) == 2:
        for a in analyses:
            for r in RECIPES:
                for rule, folds in fused_folds(ds, a, r.key, results).items():
                    if folds:
                        fused[(a.key, r.key, rule)] = folds
    t_measure = time.monotonic()
    mo = measure_moments(ds, others, results, summary)
    measure_s = time.monotonic() - t_measure

    t_final = time.monotonic()
    main_of = {a.task: a for a in ANALYSES if a.main}
    final_jobs = [(task, source, exported_recipe(kind).key, cfg) for task in TASKS for source in export_sources
                  for kind in KINDS if (main_of[task].key, source) in mo.roles]
    written = []
    for (task, source, rk, _), r in zip(final_jobs, run_jobs(_final_job, final_jobs, args.jobs, args.dataset,
                                                             other_dirs, cfg.threads)):
        name, fit, kind = r["name"], r["fit"], RECIPE[rk].kind
        key = (main_of[task].key, source)
        calibration, cal_cases = calibration_for(kind, key, mo, results, ds, task, source)
        card = card_for(name, task, source, RECIPE[rk], r["onnx"], fit, ds, cfg, summary[(key[0], source, rk)],
                        mo.roles[key][kind], calibration, mo.partial[key].block if kind == "lstm" else None,
                        args.data, r["train_rows"], args.note)
        # The card last: a card on disk always describes a complete model next to it.
        atomic_write(models_dir / f"{name}.onnx", r["onnx"])
        atomic_write(models_dir / f"{name}.parity.json", parity_json(f"{name}.onnx", r["cases"], cal_cases))
        atomic_write(models_dir / f"{name}.json", (json.dumps(card, indent=1) + "\n").encode())
        written.append(name)
        log(f"[train] {name}: {len(r['onnx'])} bytes, {len(fit.history)} epochs ({r['seconds']:.0f} s), "
            f"ONNX Runtime vs PyTorch max |Δ| {r['worst']:.2g} on {len(r['cases'])} cases")
    if "flow" in export_sources:
        for task in TASKS:
            fu = mo.fusion.get(main_of[task].key)
            if fu is None:
                continue
            names = {s: model_name(task, s, k, ds) for s in SOURCES for k in KINDS
                     if mo.roles[(main_of[task].key, s)][k]["partials"]}
            card = fusion_card(task, ds, fu, names, args.data, args.note)
            atomic_write(models_dir / f"{fusion_name(task, ds)}.json", (json.dumps(card, indent=1) + "\n").encode())
            written.append(fusion_name(task, ds))
    final_s = time.monotonic() - t_final
    timings = {"total_s": time.monotonic() - t_start, "loso_s": loso_s, "measure_s": measure_s, "final_s": final_s,
               "folds": n_folds, "jobs": args.jobs, "reused_loso": reused,
               "per_model": {k: (v[0] / max(v[2], 1), v[1] / max(v[2], 1)) for k, v in per_model.items()}}
    write_reports(out, ds, cfg, summary, results, fused, mo, timings, args.data, args.note, written)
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
            src = out / "models" / f"{name}{suffix}"
            if src.is_file():
                atomic_write(REPO / "models" / f"{name}{suffix}", src.read_bytes())
    for f in sorted((out / "reports").iterdir()):
        if f.is_file() and not f.name.startswith("."):
            atomic_write(reports_to / f.name, f.read_bytes())
