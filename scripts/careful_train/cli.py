"""Trains the paper's classifiers and the models for every moment on a `careful dataset` folder, evaluates
them leave-one-subject-out, and exports the shipped models to ONNX with their cards (docs/models.md is
the contract).

    scripts/train.py DATASET_DIR --out DIR [--quick] [--seed N] [--threads N] [--jobs N] [--no-publish]
                     [--folds N] [--analyses KEY,...] [--sources SRC,...] [--export SRC,...]
                     [--also-evaluate DIR ...] [--reuse-loso FILE] [--note TEXT] [--reports-subdir NAME]

DATASET_DIR holds `dataset.npz` and `dataset.json` as `careful dataset` writes them. Into DIR go
`models/` (per task, source and kind: `NAME.onnx`, its card `NAME.json`, and `NAME.parity.json`, the
inputs and PyTorch outputs a Rust test replays through ONNX Runtime, and the calibration cases; with
both sources, the fusion cards `<task>-fused[-<flow>].json`) and `reports/` (Markdown, PNG,
`results.json`). A full run (without `--quick`) also publishes both into the repository's `models/` and
`reports/` unless `--no-publish` is given. `--quick` is a smoke run of a minute or two: two folds, few
epochs, a subset of the rows; it still exports, checks and writes everything (never publishes).
`--also-evaluate DIR` has each LOSO fold's model answer the held-out subject's transports of another
dataset of the same sessions too (e.g. `careful dataset --bounds online`, the bounds the service sees),
and the report says how its answers hold there. Every run saves its folds' answers in `DIR/loso.pickle`;
`--reuse-loso DIR/loso.pickle` measures, exports and reports from them again without training the
folds (the final models are trained again).

PyTorch is for training only: install it with `scripts/setup.sh --train` (the service and the demo run
the exported models through ONNX Runtime and never need it).

Method (the paper's, Lastrico et al. 2020; where it gives no number, the choice is ours and the card
records it): CNN-LSTM-DNN on the 32-frame form (4 sub-sequences of 8 frames, two time-distributed 1-D
convolutions with L1/L2, max-pool, LSTM 100, dense 100 with L2, dropout 0.5) and LSTM-DNN on the masked
variable-length form (LSTM 64, dense 32, dropout 0.5); Adam, batch 16, cross-entropy, 20 % of each
training fold (stratified by class) for validation, early stopping on the validation loss with patience 5
(best weights kept), leave-one-subject-out over all subjects. The shipped `lstm` is the same network
trained for every moment (`config.RECIPES`): the loss of its answer after every frame, whole training
subjects for validation; its answers are calibrated per bucket of frames and give the early answers
(docs/models.md). The paper's LSTM still runs in every LOSO for its tables (not exported).
"""
from __future__ import annotations

import argparse
import sys

from .common import SOURCES, TrainError
from .data import ANALYSES


def _names(allowed: list):
    """An argparse type: a comma-separated list of names from `allowed`."""
    def parse(text: str) -> list:
        names = [n.strip() for n in text.split(",") if n.strip()]
        bad = [n for n in names if n not in allowed]
        if bad or not names:
            raise argparse.ArgumentTypeError(f"{text!r}: expected names from {', '.join(allowed)}")
        return names
    return parse


def parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(prog="train.py", description=__doc__.split("\n\n")[0],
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
    p.add_argument("--also-evaluate", action="append", default=[], metavar="DATASET_DIR",
                   help="another dataset of the same sessions (e.g. `careful dataset --bounds online`) whose "
                        "held-out transports each LOSO fold model answers too, for the report; repeatable")
    p.add_argument("--reuse-loso", metavar="FILE",
                   help="measure and export from the fold answers an earlier run saved (its DIR/loso.pickle: "
                        "same dataset, options and code settings) instead of training the folds again")
    p.add_argument("--note", help="added to the cards' training.note and the report (e.g. the data's "
                                  "calibration status)")
    p.add_argument("--reports-subdir", metavar="NAME",
                   help="publish the report into reports/NAME/ instead of reports/")
    return p


def main(argv=None) -> int:
    """Parses the command line and runs; a TrainError is one line on stderr and exit status 1."""
    p = parser()
    args = p.parse_args(argv)
    if args.threads < 1 or args.jobs < 1:
        p.error("--threads and --jobs must be at least 1")
    if args.folds is not None and args.folds < 1:
        p.error("--folds must be at least 1")
    if args.reports_subdir is not None and (not args.reports_subdir or "/" in args.reports_subdir
                                            or args.reports_subdir.startswith(".")):
        p.error("--reports-subdir: one plain folder name")
    try:
        from .data import load_dataset
        load_dataset(__import__("pathlib").Path(args.dataset))  # input errors before PyTorch is needed
        for other in args.also_evaluate:
            load_dataset(__import__("pathlib").Path(other))
        run = _import_run()
        return run(args)
    except TrainError as e:
        print(f"train.py: error: {e}", file=sys.stderr)
        return 1


def _import_run():
    """The run (it imports PyTorch), or how to install PyTorch."""
    try:
        import torch  # noqa: F401
    except ImportError as e:
        raise TrainError(f"PyTorch is not installed in {sys.executable} ({e}); run `scripts/setup.sh --train` "
                         "and use the Python it prints (CAREFUL_TRAIN_PYTHON in the env file)") from e
    from .run import run
    return run
