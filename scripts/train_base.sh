#!/usr/bin/env bash
# Reproduces the shipped base policy (models/base) from nothing:
#   1. expert demonstrations (500 episodes, noise on executed actions),
#   2. behaviour cloning (configs/base_policy.toml, 14,000 steps),
#   3. with DAGGER=1 only: one DAgger round (the policy drives half the ticks
#      of 300 new episodes while the expert labels every state; training
#      resumes on all the data up to 20,000 steps, configs/base_policy_dagger.toml).
#      Measured, it did not help (97.5% vs 95.8% clean failure), so the
#      shipped checkpoint is stage 2.
# Recording runs two processes at a time (two cores). Outputs in out/.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
OUT=${1:-models/base}
BIN=target/release/vlaguard
cargo build --release --locked -q
mkdir -p out/logs
$BIN record --episodes 250 --seed 1000 --out out/demos_a.bin &
$BIN record --episodes 250 --seed 1250 --out out/demos_b.bin &
wait
$BIN train --data out/demos_a.bin --data out/demos_b.bin --config configs/base_policy.toml --out out/policy_bc --json out/train_bc.json
rm -rf "$OUT" && cp -r out/policy_bc "$OUT"
[[ "${DAGGER:-0}" == 1 ]] || exit 0
$BIN record --episodes 150 --seed 5000 --policy out/policy_bc --driver-share 0.5 --out out/dagger_a.bin &
$BIN record --episodes 150 --seed 5150 --policy out/policy_bc --driver-share 0.5 --out out/dagger_b.bin &
wait
$BIN train --data out/demos_a.bin --data out/demos_b.bin --data out/dagger_a.bin --data out/dagger_b.bin \
  --config configs/base_policy_dagger.toml --out "$OUT" --resume --json out/train_dagger.json
