#!/usr/bin/env bash
# Rebuilds the shipped models from the published Multi-modal Objects Manipulation Dataset, once it
# has been downloaded:
#
#   scripts/rebuild-models-from-dataset.sh MOCAP_DIR DATA_DIR [WORK_DIR [train.py options...]]
#
#   MOCAP_DIR  the dataset's mocap folder: <participant>/<trial>.csv
#   DATA_DIR   the dataset's data folder:  cam_<K>/<participant>/<trial>/*.jpg + data.txt
#   WORK_DIR   where the sessions, the training set and the training run go
#              (default target/real-dataset)
#
# The chain: careful import (the iCub camera, cam_0, only: the models' flow source) → careful
# dataset, with Farneback flow and with DIS flow → scripts/train.py --data recorded on each, which
# publish models/ and reports/ (the DIS run only its flow models, and reports/dis/). Every piece is
# checked before the long steps start; a piece that has not landed yet stops the script with a
# message saying which. An import already completed in WORK_DIR is reused.
set -euo pipefail
cd "$(dirname "$0")/.."

die() { echo "rebuild-models-from-dataset: $*" >&2; exit 1; }
say() { echo "[rebuild] $*" >&2; }

[ $# -ge 2 ] || die "usage: $0 MOCAP_DIR DATA_DIR [WORK_DIR [train.py options...]]"
mocap=$1
data=$2
work=${3:-target/real-dataset}
shift $(( $# >= 3 ? 3 : 2 ))
[ -d "$mocap" ] || die "$mocap: no such folder (the dataset's mocap folder)"
[ -d "$data" ] || die "$data: no such folder (the dataset's data folder, holding cam_0, cam_1, cam_2)"

# What the chain needs, checked before anything long runs.
[ -f scripts/train.py ] \
  || die "scripts/train.py is not in this checkout yet (the training pipeline of issue 8); update and retry"
grep -q -- '--train)' scripts/setup.sh \
  || die "scripts/setup.sh cannot install the training venv yet (--train, issue 8); update and retry"

say "set-up (with the training venv: PyTorch, once ~2.8 GB)"
env_file=$(scripts/setup.sh --train)
# shellcheck disable=SC1090
. "$env_file"
[ -n "${CAREFUL_TRAIN_PYTHON:-}" ] && [ -x "$CAREFUL_TRAIN_PYTHON" ] \
  || die "$env_file does not name CAREFUL_TRAIN_PYTHON (the training venv's python)"

say "building careful (release)"
cargo build --quiet --release
careful=target/release/careful
"$careful" dataset --help >/dev/null 2>&1 \
  || die "this build of careful has no 'dataset' command yet (the dataset builder of issue 8); update and retry"

mkdir -p "$work"
sessions=$work/sessions
if [ -f "$sessions/.import-complete" ]; then
  say "reusing the import in $sessions (delete that folder to import again)"
elif [ -e "$sessions" ]; then
  die "$sessions holds an unfinished import; remove it and retry"
else
  say "importing $mocap and $data (cam_0) into $sessions"
  "$careful" import --mocap "$mocap" --data "$data" --cam 0 --out "$sessions"
  touch "$sessions/.import-complete"
fi

# Two training sets from the same import: the paper's Farneback flow, and DIS flow for the flow
# models of `careful serve --flow dis` (its MoCap rows are not used).
for flow in farneback dis; do
  dataset=$work/dataset-$flow
  if [ -e "$dataset" ]; then
    [ -f "$dataset/dataset.json" ] || die "$dataset exists and is not a training set; remove it and retry"
    rm -rf -- "$dataset"
  fi
  say "building the training set in $dataset ($flow flow)"
  "$careful" dataset "$sessions" --flow "$flow" --out "$dataset"
done

say "training (leave-one-subject-out; publishes models/ and reports/)"
"$CAREFUL_TRAIN_PYTHON" scripts/train.py "$work/dataset-farneback" --out "$work/train" --data recorded "$@"
say "training the DIS flow models (publishes models/*-flow-dis-* and reports/dis/)"
"$CAREFUL_TRAIN_PYTHON" scripts/train.py "$work/dataset-dis" --out "$work/train-dis" --data recorded \
  --export flow --reports-subdir dis "$@"
say "done: models/ and reports/ rebuilt from the dataset ($work holds the intermediate steps)"
