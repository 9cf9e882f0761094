#!/usr/bin/env python3
"""Trains the classifiers on a `careful dataset` folder (the command line of the `careful_train`
package next to this file; `train.py --help` and docs/models.md say what it writes).

    scripts/train.py DATASET_DIR --out DIR [--quick] [--seed N] [--threads N] [--jobs N] [--no-publish]
                     [--folds N] [--analyses KEY,...] [--sources SRC,...] [--export SRC,...]
                     [--also-evaluate DIR ...] [--reuse-loso FILE] [--note TEXT]
                     [--reports-subdir NAME]
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from careful_train.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
