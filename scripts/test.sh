#!/usr/bin/env bash
# Runs the whole test suite on a fresh machine: bootstrap, build, test.
# Prints how long the build and the tests took.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/bootstrap.sh
export OMP_WAIT_POLICY=PASSIVE
# A one-shot build: no incremental cache (it only costs disk on a fresh clone).
export CARGO_INCREMENTAL=0
# Style first: it takes a second and fails with the files to reformat.
cargo fmt --all --check || { echo "[test] run \`cargo fmt --all\`" >&2; exit 1; }
# House rules: clippy with every warning an error (fix the code, do not allow the lint).
t_lint=$(date +%s)
cargo clippy --workspace --all-targets --locked -- -D warnings
echo "[test] clippy took $(( $(date +%s) - t_lint )) s"
t0=$(date +%s)
cargo build --workspace --all-targets --locked
t1=$(date +%s)
echo "[test] build took $((t1 - t0)) s"
cargo test --workspace --locked
t2=$(date +%s)
echo "[test] tests took $((t2 - t1)) s (build + tests: $((t2 - t0)) s)"
