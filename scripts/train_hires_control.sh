#!/usr/bin/env bash
# The control for scripts/train_hires.sh: the same fine-tuning of the shipped
# base (configs/hires_policy.toml's settings) on the same 1,000 expert
# episodes (seeds 1000, 1250, 2000, 2250) at the shipped 64 pixels, so that
# only the image size differs. Outputs in out/hires_control/.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/lib.sh"
OUT=out/hires_control
mkdir -p $OUT
sed 's/^image_size = 96/image_size = 64/' configs/hires_policy.toml > $OUT/config.toml
for seed in 1000 1250 2000 2250; do
  [[ -s $OUT/demos_$seed.bin ]] || run2 $BIN record --episodes 250 --seed $seed --out $OUT/demos_$seed.bin
done
wait
$BIN train --data $OUT/demos_1000.bin --data $OUT/demos_1250.bin --data $OUT/demos_2000.bin --data $OUT/demos_2250.bin \
  --config $OUT/config.toml --init-from models/base --out $OUT/policy --json $OUT/train.json
$BIN eval --policy $OUT/policy --episodes 10 --seeds 3 --json $OUT/eval.json
