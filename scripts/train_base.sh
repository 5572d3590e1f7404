#!/usr/bin/env bash
# Reproduces the shipped base policy (models/base) from nothing, in eleven stages:
#   1. expert demonstrations: 500 episodes (noise on executed actions),
#   2. behaviour cloning, configs/recipe/base_policy.toml, 14,000 steps -> out/policy_bc,
#   3. a DAgger set: 300 episodes where out/policy_bc executes half the ticks
#      and the expert labels every state, and 500 more expert episodes,
#   4. training resumed on all 1,300 episodes to 34,000 steps
#      (configs/recipe/base_policy_long.toml) -> models/base_scratch,
#   5. scripts/finetune_base.sh 64: that fine-tuned at a low learning rate on
#      1,000 expert episodes (configs/recipe/finetune_policy.toml) -> models/base_stage5,
#   6-11. scripts/finetune_more_data.sh: five more low-rate rounds on 2,000,
#      3,000 (configs/recipe/finetune_more_data.toml, 10,000 steps each), 4,000
#      (configs/recipe/finetune_round3.toml, 20,000 steps), 6,000 expert episodes
#      (configs/recipe/finetune_round4.toml, 24,000 steps: models/base_stage9), then
#      4,000 new ones (configs/recipe/finetune_round5.toml: models/base_stage10),
#      and the average of stages 9 and 10 with the stall watchdog -> models/base.
# Recording runs two processes at a time (two cores). Outputs in out/.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
OUT=${1:-models/base_scratch}
BIN=target/release/vlaguard
cargo build --release --locked -q
mkdir -p out/logs
$BIN lab demos --episodes 250 --seed 1000 --out out/demos_a.bin &
$BIN lab demos --episodes 250 --seed 1250 --out out/demos_b.bin &
wait
$BIN lab train --data out/demos_a.bin --data out/demos_b.bin --config configs/recipe/base_policy.toml --out out/policy_bc --json out/train_bc.json
$BIN lab demos --episodes 150 --seed 5000 --policy out/policy_bc --driver-share 0.5 --out out/dagger_a.bin &
$BIN lab demos --episodes 150 --seed 5150 --policy out/policy_bc --driver-share 0.5 --out out/dagger_b.bin &
wait
$BIN lab demos --episodes 250 --seed 2000 --out out/demos_c.bin &
$BIN lab demos --episodes 250 --seed 2250 --out out/demos_d.bin &
wait
rm -rf out/policy_long && cp -r out/policy_bc out/policy_long
$BIN lab train --data out/demos_a.bin --data out/demos_b.bin --data out/demos_c.bin --data out/demos_d.bin \
  --data out/dagger_a.bin --data out/dagger_b.bin \
  --config configs/recipe/base_policy_long.toml --out out/policy_long --resume --json out/train_long.json
rm -rf "$OUT" && cp -r out/policy_long "$OUT"
DEST=models/base_stage5 "$(dirname "${BASH_SOURCE[0]}")/finetune_base.sh" 64
FROM=models/base_stage5 DEST=models/base "$(dirname "${BASH_SOURCE[0]}")/finetune_more_data.sh"
