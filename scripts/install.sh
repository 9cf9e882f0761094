#!/usr/bin/env bash
# Installs `careful` like a Rust tool, with what it needs to run on its own:
#
#   scripts/install.sh [--root PREFIX]     (default PREFIX: ~/.local)
#
#   PREFIX/bin/careful                          cargo install --path . --locked
#   PREFIX/lib/careful/libonnxruntime.so.1.31.1 ONNX Runtime (the binary finds it there by itself)
#   PREFIX/share/careful/models/                the shipped models (the default of --models)
#
# OpenCV comes from the Debian packages scripts/setup.sh installs, in the system's library path.
# ORT_DYLIB_PATH and --models still override. Idempotent: a second run rebuilds only what changed.
set -euo pipefail
cd "$(dirname "$0")/.."

root="$HOME/.local"
while [ $# -gt 0 ]; do
  case "$1" in
    --root) [ $# -ge 2 ] || { echo "install.sh: --root needs a folder" >&2; exit 2; }; root="$2"; shift 2 ;;
    --root=*) root="${1#--root=}"; shift ;;
    *) echo "install.sh: unknown option $1 (use --root PREFIX)" >&2; exit 2 ;;
  esac
done
say() { echo "[install] $*" >&2; }

env_file=$(scripts/setup.sh)
# shellcheck disable=SC1090
. "$env_file"
[ -f "$ORT_DYLIB_PATH" ] || { echo "[install] error: $ORT_DYLIB_PATH missing after scripts/setup.sh" >&2; exit 1; }

# The repository's target/ (shared with scripts/demo.sh's release build): a second install is quick.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target}"
say "cargo install --path . --locked --root $root"
cargo install --quiet --locked --path . --root "$root"

mkdir -p "$root/lib/careful" "$root/share/careful"
# A copy, not a link: the install must not depend on the cache staying where it is.
cp -fL "$ORT_DYLIB_PATH" "$root/lib/careful/libonnxruntime.so.1.31.1"
rm -rf "$root/share/careful/models.new"
cp -R models "$root/share/careful/models.new"
rm -rf "$root/share/careful/models"
mv "$root/share/careful/models.new" "$root/share/careful/models"

say "installed: $root/bin/careful, $root/lib/careful/, $root/share/careful/models/"
case ":$PATH:" in
  *":$root/bin:"*) ;;
  *) say "$root/bin is not on your PATH: add  export PATH=\"$root/bin:\$PATH\"  to your shell's profile" ;;
esac
