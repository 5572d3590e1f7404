#!/usr/bin/env bash
# Runs the demo on a fresh machine: bootstrap, build (release), run.
# Extra arguments go to `vlaguard demo` (see `vlaguard demo --help`).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/bootstrap.sh
export OMP_WAIT_POLICY=PASSIVE
# Every binary: `vlaguard demo` starts the node binaries (vlaguard-world, -agent, ...) next to it.
cargo build --release --locked --workspace --bins
exec target/release/vlaguard demo "$@"
