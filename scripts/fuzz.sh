#!/usr/bin/env bash
# Coverage-guided fuzzing (cargo-fuzz, libFuzzer, nightly toolchain) of every parser that sees
# outside input: the targets are the [[bin]]s of two fuzz packages, the protocol's
# (crates/yarp-proto/fuzz/Cargo.toml: Bottles, carriers, port commands, Stamp, images, the
# name-server dialogue, yarp.conf, .ini) and careful's own (fuzz/Cargo.toml: dumper logs,
# session.toml, the dataset's CSV, the trial table, the aligner). Add a [[bin]] there, nothing here.
#
#   scripts/fuzz.sh [SECONDS]   runs every target, one after the other, SECONDS each (default 60)
#   scripts/fuzz.sh --smoke     builds every target and runs each for 3 s (what scripts/test.sh does)
#   FUZZ_TARGETS="bottle_text stamp_text" scripts/fuzz.sh 600    only those
#
# Installs cargo-fuzz from crates.io when missing (idempotent). Seeds come from proto/vectors/
# and tests/data/ (fuzz/seeds.py); the growing corpus is kept in fuzz/corpus/<target>/, crashes
# in <package>/artifacts/<target>/ (each one found becomes a regression test, as in
# crates/yarp-proto/tests/it/fuzz_found.rs).
# Prints, per target: executions, libFuzzer's coverage counters, and whether it found anything.
#
# The protocol's targets build against yarp-proto alone (safe Rust, nothing else linked) and run
# under AddressSanitizer, cargo-fuzz's default. careful's are built with `--sanitizer none`:
# careful is #![forbid(unsafe_code)], so AddressSanitizer would only watch OpenCV's C++ (linked,
# never called by these targets, and not built with ASan). Coverage guidance (SanitizerCoverage)
# and Rust's own checks (overflow, bounds, debug assertions) are on for both.
set -euo pipefail
cd "$(dirname "$0")/.."

seconds=60
smoke=0
case "${1:-}" in
  --smoke) smoke=1; seconds=3 ;;
  "") ;;
  *[!0-9]*) echo "usage: scripts/fuzz.sh [SECONDS | --smoke]" >&2; exit 2 ;;
  *) seconds=$1 ;;
esac

say() { echo "[fuzz] $*" >&2; }
env_file=$(scripts/setup.sh)
# shellcheck disable=SC1090
. "$env_file"

if ! rustup toolchain list 2>/dev/null | grep -q '^nightly'; then
  say "installing the nightly toolchain (cargo-fuzz needs it)"
  rustup toolchain install nightly --profile minimal >&2
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
  say "installing cargo-fuzz from crates.io"
  cargo install cargo-fuzz --locked >&2
fi

python=${CAREFUL_PYTHON:-python3}
"$python" fuzz/seeds.py fuzz/seeds

root=$PWD
summary=()
found=0
# package dir (holding fuzz/), cargo-fuzz flags
for package in "crates/yarp-proto|--debug-assertions" ".|--sanitizer none --debug-assertions"; do
  dir=${package%%|*}
  read -r -a flags <<< "${package#*|}"
  listed=$(cd "$dir" && cargo +nightly fuzz list)
  targets=$listed
  if [ -n "${FUZZ_TARGETS:-}" ]; then
    targets=$(for t in $FUZZ_TARGETS; do echo "$listed" | grep -qx "$t" && echo "$t"; done || true)
  fi
  [ -n "$targets" ] || continue
  say "$dir/fuzz: building $(echo "$targets" | wc -w) targets (${flags[*]})"
  (cd "$dir" && cargo +nightly fuzz build "${flags[@]}" >&2)
  for t in $targets; do
    mkdir -p "fuzz/corpus/$t" "fuzz/seeds/$t" "$dir/fuzz/target"
    log="$root/$dir/fuzz/target/$t.log"
    say "$t: ${seconds}s"
    set +e
    (cd "$dir" && cargo +nightly fuzz run "${flags[@]}" "$t" "$root/fuzz/corpus/$t" "$root/fuzz/seeds/$t" -- \
      -max_total_time="$seconds" -rss_limit_mb=2048 -timeout=10 -max_len=65536 \
      -print_final_stats=1 > "$log" 2>&1)
    rc=$?
    set -e
    runs=$(grep -o 'number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1 || true)
    cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*' || true)
    ft=$(grep -o 'ft: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*' || true)
    if [ "$rc" != 0 ]; then
      found=1
      summary+=("$t: FOUND A CRASH (rc $rc) after ${runs:-?} runs; see $log and $dir/fuzz/artifacts/$t/")
      tail -30 "$log" >&2
    else
      summary+=("$t: ${runs:-?} runs in ${seconds}s, cov ${cov:-?}, ft ${ft:-?}, nothing found")
    fi
  done
done
printf '[fuzz] %s\n' "${summary[@]}"
exit "$found"
