"""The run's report: reports/README.md (the paper's tables, the answers during the movement), its PNG
figures and results.json."""
from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import numpy as np

from .calibration import ECE_FRACTIONS, FRAME_BUCKETS, at_fraction, reliability
from .common import CLASSES, EARLY_FRACTIONS, PAPER, SOURCE_TITLE, SOURCES, SYNTHETIC_NOTE, torch_version
from .config import RECIPES, Config
from .data import ANALYSES, Analysis, Dataset
from .export import atomic_write
from .fusion import FUSION_RULES
from .loop import mean_std

MS_COLUMNS = [100, 200, 300, 400, 500, 600, 700, 800, 900, 1000, 1200, 1400, 1600, 1800, 2000, 2500]


def pct(x) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.2f}"


def pct1(x) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}"


def pm(ms: dict) -> str:
    if ms is None or ms.get("mean") is None:
        return "–"
    return f"{100 * ms['mean']:.2f} ± {100 * ms['std']:.2f}"


def paper_cell(task, source, recipe, analysis: Analysis) -> str:
    p = PAPER.get((task, source, recipe.kind)) if analysis.main and recipe.objective == "final" else None
    return f"{p[0]:.2f} ± {p[1]:.2f} ({p[2]})" if p else "not given here"


def _at(curve: list, x) -> float | None:
    """The curve's value at x (None when absent)."""
    for cx, v in curve or []:
        if cx == x:
            return v
    return None


def largest_drop(curve: list) -> float:
    """The largest fall from one point of a curve to the next (0 if it never falls)."""
    vals = [v for _, v in curve if v is not None]
    return max([0.0] + [a - b for a, b in zip(vals, vals[1:])])


def margin(net: list, base: list) -> float | None:
    """The smallest (network − baseline) over the points both curves have."""
    b = dict((x, v) for x, v in base)
    d = [v - b[x] for x, v in net if x in b and v is not None and b[x] is not None]
    return min(d) if d else None


def _curve_rows(mo, a: Analysis, which: str, xs: list) -> list:
    """Table rows: per source the network (calibrated), the paper LSTM before, the baseline; fused."""
    out = []
    for source in SOURCES:
        pe = mo.partial.get((a.key, source))
        if pe is None:
            continue
        t = SOURCE_TITLE[source]
        rows = [(f"{t}: LSTM, every moment", pe.block[which])]
        if mo.before.get((a.key, source)):
            rows.append((f"{t}: LSTM, paper (before)", mo.before[(a.key, source)][which]))
        if mo.baseline.get((a.key, source)):
            rows.append((f"{t}: prefix baseline", mo.baseline[(a.key, source)][which]))
        for label, curve in rows:
            out.append(f"| {label} | " + " | ".join(pct1(_at(curve, x)) for x in xs) + " |")
    fu = mo.fusion.get(a.key)
    if fu:
        out.append("| Fused (mean of calibrated P) | " + " | ".join(pct1(_at(fu["early"][which], x)) for x in xs) + " |")
    return out


def _early_row(label: str, e: dict) -> str:
    v, t = e["validation"], e["test"]
    thr = ", ".join(f"≤{b['frames_max']}: {b['threshold']}" if b["frames_max"] is not None else f"rest: {b['threshold']}"
                    for b in e["thresholds"] if b["threshold"] is not None) or "none (never answers early)"

    def cells(s):
        sec = lambda x: "–" if x is None else f"{x:.2f}"
        return (f"{pct1(s['precision'])} | {pct1(s['answered'])} | {pct1(s['mean_fraction'])} | "
                f"{sec(s['mean_s_after_start'])} | {sec(s['mean_s_before_end'])}")
    return f"| {label} | {thr} | {cells(v)} | {cells(t)} |"


def moments_section(L: list, mo, a: Analysis, figures: dict):
    """The answers during the movement of one main analysis."""
    L.append(f"### {a.title}\n")
    for source in SOURCES:
        r = mo.roles.get((a.key, source))
        if r:
            fin = next(k for k, v in r.items() if v["final"])
            L.append(f"- {SOURCE_TITLE[source]}: partials from the `lstm` (every moment), finals from the `{fin}` "
                     f"({r[fin]['final_reason']}; calibrated, as the service publishes them: "
                     f"{pct(mo.final[(a.key, source)].calibrated_accuracy())} %).")
    L.append("")
    L.append("LOSO test accuracy (%) after a fraction of each transport:\n")
    L.append("| model | " + " | ".join(f"{int(f * 100)} %" for f in EARLY_FRACTIONS) + " |")
    L.append("|---|" + "---|" * len(EARLY_FRACTIONS))
    L.extend(_curve_rows(mo, a, "accuracy_by_fraction", EARLY_FRACTIONS))
    L.append("")
    L.append("LOSO test accuracy (%) after a time from the transport's start (an ended transport counts with "
             "its final answer):\n")
    L.append("| model | " + " | ".join(f"{m} ms" for m in MS_COLUMNS) + " |")
    L.append("|---|" + "---|" * len(MS_COLUMNS))
    L.extend(_curve_rows(mo, a, "accuracy_by_ms", MS_COLUMNS))
    L.append("")
    L.append("| source | network − baseline, smallest (by fraction) | (by time) | largest fall between steps "
             "(by fraction) | (by time) |")
    L.append("|---|---|---|---|---|")
    for source in SOURCES:
        pe, b = mo.partial.get((a.key, source)), mo.baseline.get((a.key, source))
        if pe is None or b is None:
            continue
        e = pe.block
        L.append(f"| {SOURCE_TITLE[source]} | {pct1(margin(e['accuracy_by_fraction'], b['accuracy_by_fraction']))} | "
                 f"{pct1(margin(e['accuracy_by_ms'], b['accuracy_by_ms']))} | {pct1(largest_drop(e['accuracy_by_fraction']))} | "
                 f"{pct1(largest_drop(e['accuracy_by_ms']))} |")
    L.append("")
    if a.key in figures["early"]:
        L.append(f"![answers during the movement]({figures['early'][a.key]})\n")
    L.append("Calibration error (ECE, 10 bins) of the calibrated partials after a fraction of the transport, "
             "validation / test; the final answers' on the last line:\n")
    L.append("| source | " + " | ".join(f"{int(f * 100)} %" for f in ECE_FRACTIONS) + " | final model |")
    L.append("|---|" + "---|" * (len(ECE_FRACTIONS) + 1))
    for source in SOURCES:
        pe, fe = mo.partial.get((a.key, source)), mo.final.get((a.key, source))
        if pe is None:
            continue
        ece = pe.calibration_block["ece"]
        cells = [f"{v[1]:.3f} / {t[1]:.3f}" for v, t in zip(ece["validation"], ece["test"])]
        L.append(f"| {SOURCE_TITLE[source]} | " + " | ".join(cells) +
                 f" | {fe.ece_validation:.3f} / {fe.ece_test:.3f} |")
    L.append("")
    L.append("Partials (every frame of every test transport) by calibrated confidence, and before calibration:\n")
    L.append("| source | share ≥ 0.9 | wrong among them | share ≥ 0.95 | wrong among them | uncalibrated: wrong "
             "≥ 0.9 | wrong ≥ 0.95 |")
    L.append("|---|---|---|---|---|---|---|")
    for source in SOURCES:
        pe = mo.partial.get((a.key, source))
        if pe is None:
            continue
        c, u = pe.calibration_block["confident_partials_test"], pe.calibration_block["confident_partials_test_uncalibrated"]
        L.append(f"| {SOURCE_TITLE[source]} | {pct1(c['0.9']['share'])} | {pct1(c['0.9']['wrong'])} | "
                 f"{pct1(c['0.95']['share'])} | {pct1(c['0.95']['wrong'])} | {pct1(u['0.9']['wrong'])} | "
                 f"{pct1(u['0.95']['wrong'])} |")
    L.append("")
    if a.key in figures["reliability"]:
        L.append(f"![reliability diagrams]({figures['reliability'][a.key]})\n")
    L.append("Early answers (the first partial whose calibrated confidence reaches its bucket's threshold; "
             "thresholds by bucket of k frames, chosen on the validation folds; test: each held-out subject "
             "with the calibration and thresholds fitted without it). Precision, answered share and mean "
             "fraction in %, times in s:\n")
    L.append("| answers | thresholds (k ≤ frames_max: threshold) | val. precision | val. answered | val. mean "
             "fraction | val. s after start | val. s before end | test precision | test answered | test mean "
             "fraction | test s after start | test s before end |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for source in SOURCES:
        pe = mo.partial.get((a.key, source))
        if pe is not None:
            L.append(_early_row(SOURCE_TITLE[source], pe.block))
    if mo.fusion.get(a.key):
        L.append(_early_row("Fused (thresholds by MoCap k)", mo.fusion[a.key]["early"]))
        sc = mo.fusion[a.key]["scores"]
        L.append("")
        L.append(f"Fused final (mean of the two final models' calibrated P): LOSO test "
                 f"{pm(sc['loso_test_accuracy'])} % over {sc['folds']} folds ({sc['transports']} transports).")
    L.append("")
    others = sorted({name for (k, _, name) in mo.other if k == a.key})
    for name in others:
        L.append(f"The same fold models, calibrations and thresholds on the held-out subjects' transports of "
                 f"`{name}` (e.g. the online detector's bounds):\n")
        L.append("| source | " + " | ".join(f"{int(f * 100)} %" for f in (0.1, 0.3, 0.5, 0.7, 1.0)) +
                 " | 700 ms | ECE 10/50/100 % | early test precision / answered / mean fraction |")
        L.append("|---|" + "---|" * 8)
        for source in SOURCES:
            o = mo.other.get((a.key, source, name))
            if o is None:
                continue
            ece = dict((f, v) for f, v in o["ece"])
            fmt = lambda v: "–" if v is None else f"{v:.3f}"
            L.append(f"| {SOURCE_TITLE[source]} | " + " | ".join(pct1(_at(o["accuracy_by_fraction"], f))
                                                             for f in (0.1, 0.3, 0.5, 0.7, 1.0)) +
                     f" | {pct1(_at(o['accuracy_by_ms'], 700))} | {fmt(ece.get(0.1))} / {fmt(ece.get(0.5))} / "
                     f"{fmt(ece.get(1.0))} | {pct1(o['early']['precision'])} / {pct1(o['early']['answered'])} / "
                     f"{pct1(o['early']['mean_fraction'])} |")
        L.append("")


def write_reports(out: Path, ds: Dataset, cfg: Config, summary: dict, results: dict, fused: dict, mo,
                  timings: dict, data_kind: str, note: str | None = None, exported: list | None = None):
    """reports/README.md, the PNG figures and results.json."""
    rep = out / "reports"
    rep.mkdir(parents=True, exist_ok=True)
    figures = write_figures(rep, ds, results, fused, mo)
    L = []
    L.append("# Training report\n")
    L.append(f"Written by `scripts/train.py` ({'quick smoke run' if cfg.quick else 'full run'}), "
             f"PyTorch {torch_version()}, seed {cfg.seed}, {cfg.threads} thread(s).\n")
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
    L.append("Protocol: leave-one-subject-out. CNN-LSTM and LSTM (paper) as the paper: the loss of the answer "
             "to the whole transport; 20 % of the training subjects' transports (stratified by class) validate "
             "for early stopping (patience 5, best weights kept). LSTM (every moment), the model that gives the "
             "partial answers: the loss of the answer after every frame (each transport's frames weighted "
             f"1/n), {cfg.validation_subjects} whole training subjects validate (patience "
             f"{cfg.every_frame_patience}), and its validation answers also fit the calibration and the early "
             "thresholds. Train accuracy is on the transports the network fitted, test on the held-out subject. "
             "Mean ± std over folds, in %. Fused: the late fusion of the MoCap and flow models of the same "
             "kind on the transports that have both (mean of the two P, or their normalised product).\n")
    for a in ANALYSES:
        L.append(f"## {a.title}\n")
        if not any((a.key, source, r.key) in summary for source in SOURCES for r in RECIPES):
            L.append("Not in this run (`--analyses`); `reports/mocap-other-analyses/` holds the paper's other "
                     "analyses of the MoCap experiment.\n")
            continue
        L.append("| model | source | folds | train | test | paper (test) |")
        L.append("|---|---|---|---|---|---|")
        for r in RECIPES:
            for source in SOURCES:
                s = summary.get((a.key, source, r.key))
                if s is None:
                    continue
                L.append(f"| {r.title} | {SOURCE_TITLE[source]} | {s['folds']} | {pm(s['train'])} | "
                         f"{pm(s['test'])} | {paper_cell(a.task, source, r, a)} |")
            for rule in FUSION_RULES:
                fs = fused.get((a.key, r.key, rule))
                if fs:
                    L.append(f"| {r.title} | Fused ({rule}) | {len(fs)} | "
                             f"{pm(mean_std([f['train_acc'] for f in fs]))} | "
                             f"{pm(mean_std([f['test_acc'] for f in fs]))} | not given here |")
        L.append("")
        if a.key in figures["confusion"]:
            L.append(f"![confusion matrices]({figures['confusion'][a.key]})\n")
    L.append("## Validation curves (as the paper's Fig. 5)\n")
    L.append("Validation accuracy per epoch, one line per LOSO fold; a dot marks the epoch whose weights "
             "were kept (LSTM, every moment: the mean accuracy over every frame's answer).\n")
    for key, f in figures["validation"].items():
        L.append(f"![validation curves {key}]({f})\n")
    if mo.partial:
        L.append("## Answers during the movement\n")
        L.append("The partial answers are the LSTM's (every moment) after each frame, calibrated per bucket of k "
                 f"(frames_max {', '.join(str(b) for b in FRAME_BUCKETS[:-1])} and the rest) with Platt scaling fitted on the "
                 "validation folds; on test each held-out subject is calibrated with a fit without it. "
                 "Baseline: `scripts/baseline.py --prefix`, a logistic regression per k on twelve summaries of "
                 "the frames so far, LOSO. Before: the paper's LSTM (loss at the end only), uncalibrated, as "
                 "the previous cards' curves.\n")
        for a in ANALYSES:
            if a.main and any(k == a.key for k, _ in mo.partial):
                moments_section(L, mo, a, figures)
    L.append("## Run time\n")
    reused = timings.get("reused_loso")
    loso_s = timings["loso_s"] if reused is None else (reused["trained_s"] or math.nan)
    loso = (f"LOSO {loso_s:.0f} s over {timings['folds']} fold trainings (mean "
            f"{loso_s / max(timings['folds'], 1):.1f} s per fold)")
    if reused is not None:
        loso = (f"the LOSO folds' answers reused from `{Path(reused['file']).name}` (`--reuse-loso`; their "
                f"training took {loso_s:.0f} s, {timings['folds']} fold trainings)")
    L.append(f"Total {timings['total_s']:.0f} s on this machine ({os.cpu_count()} cores, {cfg.threads} "
             f"thread(s), {timings['jobs']} job(s)); {loso}; calibration, early rules, baselines "
             f"{timings['measure_s']:.0f} s; final models and export {timings['final_s']:.0f} s.\n")
    L.append("| model | mean s per fold | mean epochs |")
    L.append("|---|---|---|")
    titles = {r.key: r.title for r in RECIPES}
    for (rk, source), (secs, epochs) in sorted(timings["per_model"].items()):
        L.append(f"| {titles[rk]} {SOURCE_TITLE[source]} | {secs:.1f} | {epochs:.1f} |")
    L.append("")
    atomic_write(rep / "README.md", ("\n".join(L) + "\n").encode())
    atomic_write(rep / "results.json", (json.dumps(results_json(ds, cfg, summary, fused, mo, timings), indent=1)
                                        + "\n").encode())


def results_json(ds: Dataset, cfg: Config, summary: dict, fused: dict, mo, timings: dict) -> dict:
    """The report's numbers, machine-readable."""
    res = {"dataset_sha256": ds.sha256, "quick": cfg.quick, "seed": cfg.seed, "analyses": {}, "early": {},
           "before": {}, "baseline": {}, "calibration": {}, "final_calibration": {}, "roles": {}, "fusion": {},
           "other": {}, "timings": {k: v for k, v in timings.items() if k != "per_model"}}
    for a in ANALYSES:
        entry = {}
        for r in RECIPES:
            for source in SOURCES:
                s = summary.get((a.key, source, r.key))
                if s is not None:
                    entry[f"{source}-{r.key}"] = {"train": s["train"], "test": s["test"], "folds": s["folds"],
                                                  "fold_test": s["fold_test"], "subjects": s["subjects"]}
            for rule in FUSION_RULES:
                fs = fused.get((a.key, r.key, rule))
                if fs:
                    entry[f"fused_{rule}-{r.key}"] = {"train": mean_std([f["train_acc"] for f in fs]),
                                                      "test": mean_std([f["test_acc"] for f in fs]),
                                                      "folds": len(fs)}
        res["analyses"][a.key] = entry
    for (key, source), pe in mo.partial.items():
        res["early"][f"{key}-{source}"] = pe.block
        res["calibration"][f"{key}-{source}"] = pe.calibration_block
        res["before"][f"{key}-{source}"] = mo.before.get((key, source))
        res["baseline"][f"{key}-{source}"] = mo.baseline.get((key, source))
    for (key, source), fe in mo.final.items():
        res["final_calibration"][f"{key}-{source}"] = dict(fe.card(), kind=mo.final_kind[(key, source)])
    for (key, source), r in mo.roles.items():
        res["roles"][f"{key}-{source}"] = r
    for key, fu in mo.fusion.items():
        res["fusion"][key] = fu
    for (key, source, name), o in mo.other.items():
        res["other"][f"{key}-{source}-{name}"] = o
    return res


def write_figures(rep: Path, ds: Dataset, results: dict, fused: dict, mo) -> dict:
    """Validation curves, confusion matrices, the curves during the movement and reliability diagrams
    as PNG; returns their names."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    figs = {"validation": {}, "confusion": {}, "early": {}, "reliability": {}}

    def save(fig, name):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=90)
        plt.close(fig)
        atomic_write(rep / name, buf.getvalue())
        return name

    for a in ANALYSES:
        if not a.main or not any(results.get((a.key, s, r.key)) for s in SOURCES for r in RECIPES):
            continue
        fig, axes = plt.subplots(len(RECIPES), 2, figsize=(10, 3.4 * len(RECIPES)), sharey=True, squeeze=False)
        for i, r in enumerate(RECIPES):
            for j, source in enumerate(SOURCES):
                ax = axes[i][j]
                for f in results.get((a.key, source, r.key), []):
                    ep = [h["epoch"] for h in f.history]
                    acc = [h["val_acc"] for h in f.history]
                    line, = ax.plot(ep, acc, lw=1)
                    ax.plot([f.best_epoch], [f.history[f.best_epoch - 1]["val_acc"]], "o", ms=3,
                            color=line.get_color())
                ax.set_title(f"{r.title}, {SOURCE_TITLE[source]}", fontsize=9)
                ax.set_xlabel("epoch")
                ax.set_ylabel("validation accuracy")
                ax.grid(alpha=0.3)
        fig.suptitle(f"{a.title}: validation accuracy per LOSO fold")
        fig.tight_layout()
        figs["validation"][a.key] = save(fig, f"validation-{a.key}.png")

    for a in ANALYSES:
        y = ds[a.task].astype(np.int64)
        panels = []
        for r in RECIPES:
            for source in SOURCES:
                folds = results.get((a.key, source, r.key), [])
                if folds:
                    rows = np.concatenate([f.test.rows for f in folds])
                    p = np.concatenate([f.test.p for f in folds])
                    panels.append((f"{r.title}, {SOURCE_TITLE[source]}", y[rows], p))
            fs = fused.get((a.key, r.key, "mean"))
            if fs:
                rows = np.concatenate([f["test_rows"] for f in fs])
                p = np.concatenate([f["test_p"] for f in fs])
                panels.append((f"{r.title}, fused (mean)", y[rows], p))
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
            for rr in range(2):
                for c in range(2):
                    ax.text(c, rr, str(cm[rr, c]), ha="center", va="center",
                            color="white" if cm[rr, c] > cm.max() / 2 else "black")
            ax.set_xticks([0, 1], CLASSES[a.task], fontsize=8)
            ax.set_yticks([0, 1], CLASSES[a.task], fontsize=8)
            ax.set_xlabel("predicted")
            ax.set_ylabel("true")
            ax.set_title(title, fontsize=8)
        fig.suptitle(f"{a.title}: LOSO test confusion", fontsize=10)
        fig.tight_layout()
        figs["confusion"][a.key] = save(fig, f"confusion-{a.key}.png")

    for a in ANALYSES:
        if a.main and any(k == a.key for k, _ in mo.partial):
            figs["early"][a.key] = save(_early_figure(plt, a, mo), f"early-{a.key}.png")
            figs["reliability"][a.key] = save(_reliability_figure(plt, a, mo), f"reliability-{a.key}.png")
    return figs


def _early_figure(plt, a: Analysis, mo):
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    colours = {"mocap": "tab:blue", "flow": "tab:orange", "fused": "tab:green"}
    for source in SOURCES:
        pe = mo.partial.get((a.key, source))
        if pe is None:
            continue
        c = colours[source]
        series = [("-", f"{SOURCE_TITLE[source]}: LSTM, every moment", pe.block)]
        if mo.before.get((a.key, source)):
            series.append((":", f"{SOURCE_TITLE[source]}: paper LSTM (before)", mo.before[(a.key, source)]))
        if mo.baseline.get((a.key, source)):
            series.append(("--", f"{SOURCE_TITLE[source]}: prefix baseline", mo.baseline[(a.key, source)]))
        for style, label, e in series:
            ax1.plot([100 * f for f, _ in e["accuracy_by_fraction"]], [v for _, v in e["accuracy_by_fraction"]],
                     style, color=c, marker="o" if style == "-" else None, ms=3, label=label)
            ax2.plot([m for m, _ in e["accuracy_by_ms"]], [v for _, v in e["accuracy_by_ms"]], style, color=c,
                     label=label)
    fu = mo.fusion.get(a.key)
    if fu:
        e = fu["early"]
        ax1.plot([100 * f for f, _ in e["accuracy_by_fraction"]], [v for _, v in e["accuracy_by_fraction"]], "-",
                 color=colours["fused"], marker="o", ms=3, label="Fused (mean)")
        ax2.plot([m for m, _ in e["accuracy_by_ms"]], [v for _, v in e["accuracy_by_ms"]], "-",
                 color=colours["fused"], label="Fused (mean)")
    ax1.set_xlabel("% of the transport seen")
    ax2.set_xlabel("ms from the transport's start (ended transports: their final answer)")
    ax2.set_xlim(0, 3000)
    ax1.set_ylabel("LOSO test accuracy")
    for ax in (ax1, ax2):
        ax.set_ylim(0.3, 1.02)
        ax.axhline(0.5, color="grey", lw=0.8)
        ax.grid(alpha=0.3)
    ax1.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{a.title}: answers during the movement")
    fig.tight_layout()
    return fig


def _reliability_figure(plt, a: Analysis, mo):
    sources = [s for s in SOURCES if (a.key, s) in mo.partial]
    fig, axes = plt.subplots(1, len(sources) + 1, figsize=(4.2 * (len(sources) + 1), 4.0), squeeze=False)
    for ax, source in zip(axes[0], sources):
        pe = mo.partial[(a.key, source)]
        for f in ECE_FRACTIONS:
            pts = reliability(at_fraction(pe.test_cal, pe.test.n, f), pe.test.y)
            ax.plot([p for p, _, _ in pts], [q for _, q, _ in pts], "o-", ms=3, label=f"{int(100 * f)} %")
        ax.plot([0, 1], [0, 1], color="grey", lw=0.8)
        ax.set_title(f"{SOURCE_TITLE[source]} partials (LOSO test, calibrated)", fontsize=9)
        ax.set_xlabel("mean calibrated P(positive) in bin")
        ax.set_ylabel("share positive")
        ax.legend(fontsize=7, title="of the transport", title_fontsize=7)
        ax.grid(alpha=0.3)
    ax = axes[0][-1]
    for source in sources:
        fe = mo.final[(a.key, source)]
        pts = reliability(fe.test_p, fe.test.y)
        ax.plot([p for p, _, _ in pts], [q for _, q, _ in pts], "o-", ms=3,
                label=f"{SOURCE_TITLE[source]} ({mo.final_kind[(a.key, source)]})")
    ax.plot([0, 1], [0, 1], color="grey", lw=0.8)
    ax.set_title("final answers (LOSO test, calibrated)", fontsize=9)
    ax.set_xlabel("mean calibrated P(positive) in bin")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.suptitle(f"{a.title}: reliability diagrams")
    fig.tight_layout()
    return fig
