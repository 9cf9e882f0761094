#!/usr/bin/env python3
"""Brings the models of a models folder to the graph `train.py` exports today, in place.

    scripts/upgrade_models.py models/

No retraining: the weights and every other node are kept. For each `*.json` card it
- gives an LSTM graph without them its recurrent state as inputs and outputs (`export.add_lstm_state`),
- rewrites Log(1 + x) in the normalisation to the exact form of `models.log1p_exact`
  (`export.exact_log1p_graph`; ONNX Runtime then agrees with PyTorch to ~1e-7 instead of ~1e-5),
- checks the result: the contract's inputs and outputs, the card's parity vectors (PyTorch's
  probabilities, zero initial state) within the card's tolerance, and for an LSTM the sequence fed
  in pieces against one call,
- writes the `.onnx` and the card (new `onnx_sha256`, `input.names`), each to a temporary name
  renamed when complete. A model already in today's form is left alone.
Needs the training environment (`scripts/setup.sh --train`; `$CAREFUL_TRAIN_PYTHON`).
"""

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from careful_train import export as X  # noqa: E402
from careful_train.common import TrainError  # noqa: E402


def parity_cases(path: Path) -> tuple:
    doc = json.loads(path.read_text())
    cases = []
    for c in doc["cases"]:
        inputs = {k: np.asarray(v["data"], np.float32).reshape(v["shape"]) for k, v in c["inputs"].items()}
        p = c["probabilities"]
        cases.append((c["name"], inputs, np.asarray(p["data"], np.float32).reshape(p["shape"])))
    return cases, float(doc["tolerance"])


def check_parity(onnx_bytes: bytes, cases: list, tolerance: float, where: Path) -> float:
    sess = X.ort_session(onnx_bytes)
    worst = 0.0
    for name, inputs, want in cases:
        got = sess.run(["probabilities"], X.with_zero_state(sess, inputs))[0]
        diff = float(np.max(np.abs(got - want)))
        if diff > tolerance:
            raise TrainError(f"{where}: case {name}: the upgraded graph differs from PyTorch by {diff:.3g}")
        worst = max(worst, diff)
    return worst


def upgrade(models: Path) -> int:
    done = 0
    for card_path in sorted(models.glob("*.json")):
        if card_path.name.endswith(".parity.json"):
            continue
        card = json.loads(card_path.read_text())
        if card.get("kind") == "fusion":
            continue  # a fusion card has no graph
        onnx_path = card_path.with_name(card["file"])
        data = original = onnx_path.read_bytes()
        what = []
        if card.get("kind") == "lstm" and card["input"]["names"] == ["features", "mask"]:
            data = X.add_lstm_state(data)
            card["input"]["names"] = ["features", "mask"] + X.LSTM_STATE_INPUTS
            what.append("state inputs added")
        data, logs = X.exact_log1p_graph(data)
        if logs:
            what.append(f"{logs} Log(1 + x) made exact")
        if not what:
            continue
        X.check_onnx_graph(data, card["kind"])
        parity = card_path.with_name(card_path.stem + ".parity.json")
        cases, tolerance = parity_cases(parity)
        worst = check_parity(data, cases, tolerance, parity)
        before = check_parity(original, cases, float("inf"), parity)
        pieces = ""
        if card["kind"] == "lstm":
            longest = max((c[1]["features"] for c in cases if c[0].endswith("_unpadded")), key=lambda x: x.shape[1])
            pieces = f", in pieces {X.check_lstm_steps(data, longest):.2g}"
        card["onnx_sha256"] = hashlib.sha256(data).hexdigest()
        X.atomic_write(onnx_path, data)
        X.atomic_write(card_path, (json.dumps(card, indent=1) + "\n").encode())
        print(f"{card_path.name}: {', '.join(what)}; parity {before:.2g} -> {worst:.2g}{pieces}")
        done += 1
    return done


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    try:
        n = upgrade(Path(args[0]))
    except (TrainError, OSError, KeyError, ValueError) as e:
        print(f"upgrade_models: {e}", file=sys.stderr)
        return 1
    print(f"{n} model(s) upgraded")
    return 0


if __name__ == "__main__":
    sys.exit(main())
