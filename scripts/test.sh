#!/usr/bin/env bash
# The whole test suite: set-up (idempotent), formatting, lints, every test.
#
#   scripts/test.sh                  everything, installing real YARP 3.5 for the interop tests if missing
#   CAREFUL_SKIP_YARP=1 scripts/test.sh   quick local run: no YARP build; interop tests then say they were skipped
#
# The training tests (scripts/tests/: a `train.py --quick` run on a small synthetic dataset, and
# scripts/baseline.py on made-up datasets) run after
# the Rust tests; they need the training venv, which `setup.sh --train` installs once (~2.8 GB
# download). Last, every fuzz target is built and run for a 3-second smoke (scripts/fuzz.sh --smoke,
# which installs cargo-fuzz when missing), so the targets keep building; scripts/fuzz.sh SECONDS
# fuzzes for real.
#
# Extra arguments go to the test runner (e.g. a test-name filter).
set -euo pipefail
cd "$(dirname "$0")/.."

setup_args=(--train --yarp)
[ "${CAREFUL_SKIP_YARP:-0}" = 1 ] && setup_args=(--train)
env_file=$(scripts/setup.sh "${setup_args[@]}")
# shellcheck disable=SC1090
. "$env_file"
if [ "${CAREFUL_SKIP_YARP:-0}" = 1 ]; then
  unset CAREFUL_YARP_BIN
  echo "[test] CAREFUL_SKIP_YARP=1: interop tests against real YARP will report themselves skipped" >&2
fi

echo "[test] cargo fmt --all --check" >&2
cargo fmt --all --check
echo "[test] cargo clippy --all-targets -- -D warnings" >&2
cargo clippy --quiet --all-targets -- -D warnings
echo "[test] tests" >&2
status=0
if cargo nextest --version >/dev/null 2>&1; then
  cargo test --quiet --doc || status=$?
  cargo nextest run --no-fail-fast "$@" || status=$?
else
  cargo test --no-fail-fast "$@" || status=$?
fi
echo "[test] scripts/train.py and scripts/baseline.py (unittest with a --quick training run)" >&2
[ -n "${CAREFUL_TRAIN_PYTHON:-}" ] || { echo "[test] CAREFUL_TRAIN_PYTHON unset: scripts/setup.sh --train failed?" >&2; exit 1; }
cargo build --quiet --bin careful
CAREFUL_BIN="$PWD/target/debug/careful" "$CAREFUL_TRAIN_PYTHON" -m unittest discover -s scripts/tests || status=$?
echo "[test] fuzz smoke (every target, 3 s each)" >&2
scripts/fuzz.sh --smoke || status=$?
exit "$status"
