#!/usr/bin/env bash
# Installs everything careful needs on a fresh Debian machine with the Rust toolchain.
# Idempotent: a second run checks stamps and returns in seconds.
#
#   scripts/setup.sh            system packages + Python venv (numpy, scipy, onnxruntime, opencv-python)
#   scripts/setup.sh --yarp     also real YARP 3.5 (for interop tests; a 15-40 min build, cached)
#   scripts/setup.sh --train    also the training venv for scripts/train.py (PyTorch, onnx, matplotlib,
#                               pinned in scripts/requirements-train.txt; ~2.8 GB download, ~7 GB on disk,
#                               a few minutes once). The demo and `careful serve` never need it.
#
# Environment: CAREFUL_CACHE (default ~/.cache/careful) holds the venvs and the ONNX Runtime library.
set -euo pipefail

CACHE="${CAREFUL_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/careful}"
VENV="$CACHE/venv"
YARP_VENV="$CACHE/yarp-venv"
TRAIN_VENV="$CACHE/train-venv"
TRAIN_REQS="$(cd "$(dirname "$0")" && pwd)/requirements-train.txt"
ORT_VERSION=1.31.1
want_yarp=0
want_train=0
for a in "$@"; do
  case "$a" in
    --yarp) want_yarp=1 ;;
    --train) want_train=1 ;;
    *) echo "setup.sh: unknown option $a (use --yarp, --train)" >&2; exit 2 ;;
  esac
done

say() { echo "[setup] $*" >&2; }
die() { echo "[setup] error: $*" >&2; exit 1; }
mkdir -p "$CACHE"

# --- Debian packages -------------------------------------------------------
# fonts-dejavu-core: the font `careful plot` measures and draws its text with (src/plot/figure.rs).
# chromium: the headless browser tests/it/http_page.rs loads the rpc port's live page in (~290 MB).
APT_PKGS=(clang libclang-dev pkg-config cmake libopencv-video-dev libopencv-dnn-dev
          libopencv-imgcodecs-dev libace-dev swig unzip fonts-dejavu-core chromium)
missing=()
for p in "${APT_PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  command -v apt-get >/dev/null || die "apt-get not found; install by hand: ${missing[*]}"
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
  say "installing Debian packages: ${missing[*]}"
  $SUDO apt-get update -qq > "$CACHE/apt.log" 2>&1 || die "apt-get update failed (network? proxy?)"
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" \
    > "$CACHE/apt.log" 2>&1 || { tail -20 "$CACHE/apt.log" >&2; die "apt-get install ${missing[*]} failed (log: $CACHE/apt.log)"; }
fi

# --- Python venv with the reference and runtime packages --------------------
PY_PKGS=(numpy scipy "onnxruntime==$ORT_VERSION" opencv-python-headless)
stamp="$VENV/.careful-stamp"
want_stamp="${PY_PKGS[*]}"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want_stamp" ]; then
  say "creating Python venv at $VENV"
  python3 -m venv "$VENV" || die "python3 -m venv failed: install python3-venv"
  "$VENV/bin/pip" install -q --disable-pip-version-check "${PY_PKGS[@]}" \
    || die "pip install ${PY_PKGS[*]} failed"
  echo "$want_stamp" > "$stamp"
fi

# --- ONNX Runtime shared library (from the PyPI wheel, already in the venv) --
ORT_LIB=$(ls "$VENV"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.$ORT_VERSION 2>/dev/null | head -1 || true)
[ -n "$ORT_LIB" ] || die "libonnxruntime.so.$ORT_VERSION not found in the onnxruntime wheel under $VENV"
mkdir -p "$CACHE/lib"
ln -sf "$ORT_LIB" "$CACHE/lib/libonnxruntime.so.$ORT_VERSION"

# --- environment for cargo and the tests -------------------------------------
ocv_inc=/usr/include/opencv4
ocv_libs="opencv_core,opencv_imgproc,opencv_video,opencv_imgcodecs"
multiarch=$(dpkg-architecture -qDEB_HOST_MULTIARCH 2>/dev/null || gcc -dumpmachine)
cat > "$CACHE/env.sh" <<ENV
# Written by scripts/setup.sh; source it before cargo.
export CAREFUL_CACHE="$CACHE"
export ORT_DYLIB_PATH="$CACHE/lib/libonnxruntime.so.$ORT_VERSION"
export CAREFUL_PYTHON="$VENV/bin/python"
export OPENCV_LINK_LIBS="$ocv_libs"
export OPENCV_LINK_PATHS="/usr/lib/$multiarch"
export OPENCV_INCLUDE_PATHS="$ocv_inc,/usr/include/$multiarch/opencv4"
ENV

if command -v chromium >/dev/null; then
  echo "export CAREFUL_CHROMIUM=\"$(command -v chromium)\"" >> "$CACHE/env.sh"
fi

# --- real YARP 3.5 (optional; interop tests) --------------------------------
if [ "$want_yarp" = 1 ]; then
  if [ ! -x "$YARP_VENV/bin/yarpserver" ]; then
    say "building real YARP 3.5.0 from PyPI (yarp-middleware); this takes 15-40 minutes once, then is cached in $YARP_VENV"
    python3 -m venv "$YARP_VENV"
    "$YARP_VENV/bin/pip" install -q --disable-pip-version-check --upgrade pip setuptools wheel
    CMAKE_POLICY_VERSION_MINIMUM=3.5 CMAKE_BUILD_PARALLEL_LEVEL=2 \
    CXXFLAGS="-include utility -include cstdint -include iterator -include limits -include algorithm -include functional -include string -include memory" \
      "$YARP_VENV/bin/pip" install --disable-pip-version-check yarp-middleware==3.5.0 > "$CACHE/yarp-build.log" 2>&1 \
      || { tail -30 "$CACHE/yarp-build.log" >&2; die "building yarp-middleware failed; full log: $CACHE/yarp-build.log"; }
    [ -x "$YARP_VENV/bin/yarpserver" ] || die "yarp-middleware installed but $YARP_VENV/bin/yarpserver is missing"
  fi
fi
if [ -x "$YARP_VENV/bin/yarpserver" ]; then
  echo "export CAREFUL_YARP_BIN=\"$YARP_VENV/bin\"" >> "$CACHE/env.sh"
fi

# --- training venv (optional; scripts/train.py and its test) -----------------
# The stamp is the lock file's hash: a changed pin reinstalls, an unchanged one returns at once.
train_stamp="$TRAIN_VENV/.careful-stamp"
train_want=$(sha256sum "$TRAIN_REQS" | cut -d' ' -f1)
if [ "$want_train" = 1 ]; then
  if [ ! -f "$train_stamp" ] || [ "$(cat "$train_stamp")" != "$train_want" ]; then
    python3 -c 'import sys; sys.exit(0 if (3, 9) <= sys.version_info[:2] <= (3, 13) else 1)' \
      || die "torch 2.8.0 has wheels for Python 3.9-3.13 only; python3 is $(python3 --version 2>&1)"
    say "installing the training venv at $TRAIN_VENV (PyTorch with its CUDA libraries from PyPI, ~2.8 GB; CPU training)"
    rm -f "$train_stamp"
    [ -x "$TRAIN_VENV/bin/python" ] || python3 -m venv "$TRAIN_VENV" || die "python3 -m venv failed: install python3-venv"
    "$TRAIN_VENV/bin/pip" install -q --disable-pip-version-check --no-cache-dir --no-deps -r "$TRAIN_REQS" \
      > "$CACHE/train-install.log" 2>&1 \
      || { tail -20 "$CACHE/train-install.log" >&2; die "pip install -r $TRAIN_REQS failed (log: $CACHE/train-install.log)"; }
    "$TRAIN_VENV/bin/python" -c 'import torch, onnx, onnxruntime, matplotlib' \
      || die "the training venv at $TRAIN_VENV does not import torch, onnx, onnxruntime and matplotlib"
    echo "$train_want" > "$train_stamp"
  fi
fi
if [ -f "$train_stamp" ] && [ "$(cat "$train_stamp")" = "$train_want" ]; then
  echo "export CAREFUL_TRAIN_PYTHON=\"$TRAIN_VENV/bin/python\"" >> "$CACHE/env.sh"
fi
echo "$CACHE/env.sh"
