#!/usr/bin/env bash
# Runs `careful demo` on its embedded defaults: no robot and no outside name server needed.
# Installs what it needs first (idempotent, quick when already installed).
set -euo pipefail
cd "$(dirname "$0")/.."
env_file=$(scripts/setup.sh)
# shellcheck disable=SC1090
. "$env_file"
cargo run --quiet --release -- demo "$@"
