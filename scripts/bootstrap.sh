#!/usr/bin/env bash
# Idempotent bootstrap: brings a fresh machine of this kind (Debian 12, x86_64,
# CPython 3.11, Rust toolchain) to a working VLAGuard Mesh build.
#
# Installs, pinned, into the ignored folder .deps/ inside the repository:
#   - libtorch 2.13.0 (PyPI torch wheel, CPU use, plus the two CUDA runtime
#     wheels libtorch_cpu.so needs)            -> .deps/torch-2.13.0/torch
#   - libmujoco 3.17.0 (PyPI mujoco wheel)     -> .deps/mujoco-3.17.0/lib
#   - Mesa EGL / llvmpipe (Debian packages)    -> system (apt)
#   - for the Foxglove view's tests, readers nobody here wrote: the Foxglove
#     WebSocket protocol's npm client (node, npm: Debian packages where
#     missing)                                  -> cli_tests/foxglove/node_modules
#     and the MCAP project's Python reader      -> .deps/py-view
# and writes .deps/env.sh with the variables the build needs. Every step is
# skipped when its result is already there. Cargo finds the libraries through
# .cargo/config.toml (paths relative to the repo); build scripts set rpaths.
set -euo pipefail

TORCH_VERSION=2.13.0
CUDA_RUNTIME_SPEC='nvidia-cuda-runtime==13.0.96.*'
CUDA_CUPTI_SPEC='nvidia-cuda-cupti==13.0.85.*'
MUJOCO_VERSION=3.17.0
PY_VIEW_SPECS=(mcap==1.6.0 mcap-protobuf-support==0.6.0 protobuf==7.37.1 lz4==4.4.5 zstandard==0.26.0)
APT_PACKAGES=(libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1)

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEPS="$ROOT/.deps"
TORCH_DIR="$DEPS/torch-$TORCH_VERSION"
MUJOCO_DIR="$DEPS/mujoco-$MUJOCO_VERSION"

step() { printf '[bootstrap] %s\n' "$*"; }
die() { printf '[bootstrap] ERROR: %s\n' "$*" >&2; exit 1; }
need() { command -v "$1" >/dev/null 2>&1 || die "'$1' is not installed; $2"; }

need cargo "install the Rust toolchain (rustup) first"
# The test command checks formatting (and lints) first.
for c in fmt clippy; do
  if ! cargo "$c" --version >/dev/null 2>&1; then
    step "cargo $c is missing: rustup component add rustfmt clippy"
    rustup component add rustfmt clippy || die "cargo $c is missing and rustup could not add it"
  fi
done
need python3 "this machine kind ships CPython 3.11; install python3 first"
python3 -m pip --version >/dev/null 2>&1 || die "pip for python3 is missing (python3 -m pip)"
mkdir -p "$DEPS"

# 1. Mesa EGL for headless rendering (software GL, llvmpipe).
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  step "Mesa EGL packages present (${APT_PACKAGES[*]}): skip"
else
  need apt-get "cannot install ${missing[*]} without apt-get"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  step "installing Debian packages: ${missing[*]}"
  $SUDO apt-get update -qq || die "apt-get update failed: is the Debian package registry reachable?"
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" \
    || die "apt-get install ${missing[*]} failed"
fi

# 2. libtorch from the PyPI torch wheel, without its CUDA stack.
if [ -f "$TORCH_DIR/torch/lib/libtorch_cpu.so" ] && [ -f "$TORCH_DIR/.complete" ]; then
  step "libtorch $TORCH_VERSION present in .deps/: skip"
else
  step "installing torch==$TORCH_VERSION (no deps) + CUDA runtime/cupti wheels into .deps/ (~530 MB download)"
  rm -rf "$TORCH_DIR"
  python3 -m pip install --quiet --no-cache-dir --no-deps --no-compile --target "$TORCH_DIR" \
    "torch==$TORCH_VERSION" "$CUDA_RUNTIME_SPEC" "$CUDA_CUPTI_SPEC" \
    || die "pip could not install torch==$TORCH_VERSION: is the PyPI registry reachable?"
  [ -f "$TORCH_DIR/torch/lib/libtorch_cpu.so" ] || die "torch wheel has no torch/lib/libtorch_cpu.so"
  touch "$TORCH_DIR/.complete"
fi

# 3. libmujoco from the PyPI mujoco wheel (just the shared library).
if [ -f "$MUJOCO_DIR/lib/libmujoco.so" ] && [ -f "$MUJOCO_DIR/.complete" ]; then
  step "libmujoco $MUJOCO_VERSION present in .deps/: skip"
else
  step "downloading mujoco==$MUJOCO_VERSION wheel for libmujoco.so"
  rm -rf "$MUJOCO_DIR"; mkdir -p "$MUJOCO_DIR/lib" "$MUJOCO_DIR/wheel"
  python3 -m pip download --quiet --no-cache-dir --no-deps --only-binary=:all: -d "$MUJOCO_DIR/wheel" "mujoco==$MUJOCO_VERSION" \
    || die "pip could not download mujoco==$MUJOCO_VERSION: is the PyPI registry reachable?"
  whl=$(ls "$MUJOCO_DIR"/wheel/mujoco-*.whl | head -n1)
  python3 - "$whl" "$MUJOCO_DIR/lib" "$MUJOCO_VERSION" <<'PY'
import sys, zipfile, shutil, os
whl, out, ver = sys.argv[1], sys.argv[2], sys.argv[3]
name = f"mujoco/libmujoco.so.{ver}"
with zipfile.ZipFile(whl) as z, z.open(name) as src, open(os.path.join(out, f"libmujoco.so.{ver}"), "wb") as dst:
    shutil.copyfileobj(src, dst)
PY
  ln -sf "libmujoco.so.$MUJOCO_VERSION" "$MUJOCO_DIR/lib/libmujoco.so"
  rm -rf "$MUJOCO_DIR/wheel"
  touch "$MUJOCO_DIR/.complete"
fi

# 4. The view tests' clients: node and npm (Debian's), the npm packages
#    pinned by cli_tests/foxglove/package-lock.json, the MCAP Python reader.
if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
  need apt-get "cannot install node and npm without apt-get"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  step "installing Debian packages: nodejs npm"
  $SUDO apt-get update -qq || die "apt-get update failed: is the Debian package registry reachable?"
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends nodejs npm \
    || die "apt-get install nodejs npm failed"
fi
FOXGLOVE_CLIENT="$ROOT/cli_tests/foxglove"
if [ -f "$FOXGLOVE_CLIENT/node_modules/.complete" ] \
   && cmp -s "$FOXGLOVE_CLIENT/package-lock.json" "$FOXGLOVE_CLIENT/node_modules/.complete"; then
  step "Foxglove test client's npm packages present: skip"
else
  step "installing the Foxglove test client's npm packages (npm ci)"
  (cd "$FOXGLOVE_CLIENT" && npm ci --no-audit --no-fund --loglevel=error) \
    || die "npm ci in cli_tests/foxglove failed: is the npm registry reachable?"
  cp "$FOXGLOVE_CLIENT/package-lock.json" "$FOXGLOVE_CLIENT/node_modules/.complete"
fi
PY_VIEW="$DEPS/py-view"
if [ -f "$PY_VIEW/.complete" ] && [ "$(cat "$PY_VIEW/.complete")" = "${PY_VIEW_SPECS[*]}" ]; then
  step "MCAP Python reader present in .deps/: skip"
else
  step "installing the MCAP Python reader into .deps/py-view (${PY_VIEW_SPECS[*]})"
  rm -rf "$PY_VIEW"
  python3 -m pip install --quiet --no-cache-dir --no-compile --target "$PY_VIEW" "${PY_VIEW_SPECS[@]}" \
    || die "pip could not install ${PY_VIEW_SPECS[*]}: is the PyPI registry reachable?"
  echo "${PY_VIEW_SPECS[*]}" > "$PY_VIEW/.complete"
fi

# 5. Stable names the cargo config points at (relative to the repo).
ln -sfn "torch-$TORCH_VERSION/torch" "$DEPS/libtorch"
ln -sfn "mujoco-$MUJOCO_VERSION/lib" "$DEPS/mujoco-lib"

step "native dependencies ready: $(du -sh "$DEPS" | cut -f1) in .deps/"
