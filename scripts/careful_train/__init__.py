"""The training side of `careful` (scripts/train.py is its command line), one module per concern:

- `common`: the contract's names and constants; `config`: the run's knobs and the recipes it trains;
- `data`: the dataset `careful dataset` writes, the paper's analyses, the validation splits;
- `models`: the networks; `loop`: the training loop, predictions, leave-one-subject-out;
- `calibration`: Platt scaling per bucket of frames and the calibration error;
- `early`: the accuracy curves during the movement and the early rule;
- `evaluate`: what a card says about its answers, measured on the LOSO folds (nested for test);
- `fusion`: MoCap and flow together; `baselines`: the prefix baseline of scripts/baseline.py;
- `export`: ONNX export, graph checks, parity vectors; `cards`: the model cards (format 2);
- `reports`: reports/README.md, the figures, results.json; `run`: a whole run; `cli`: its command line.

`models`, `loop`, `export` and `run` import PyTorch; the others need only NumPy.
"""
