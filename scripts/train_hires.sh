#!/usr/bin/env bash
# Experiment (README, "The policy"): does the policy fail near the cubes for
# want of pixels? The shipped base is fine-tuned on 96-pixel robot images
# (12x12 visual tokens instead of 8x8) from 1,000 new expert episodes, then
# evaluated closed-loop. Outputs in out/hires/.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/lib.sh"
OUT=out/hires
mkdir -p $OUT
for seed in 1000 1250 2000 2250; do
  [[ -s $OUT/demos_$seed.bin ]] || run2 $BIN record --episodes 250 --seed $seed --image-size 96 --out $OUT/demos_$seed.bin
done
wait
$BIN train --data $OUT/demos_1000.bin --data $OUT/demos_1250.bin --data $OUT/demos_2000.bin --data $OUT/demos_2250.bin \
  --config configs/hires_policy.toml --init-from models/base --out $OUT/policy --json $OUT/train.json
$BIN eval --policy $OUT/policy --episodes 10 --seeds 3 --json $OUT/eval.json
