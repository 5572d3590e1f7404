#!/usr/bin/env bash
# The from-scratch base (models/base_scratch) fine-tuned at a low learning
# rate on 1,000 expert episodes (docs/notebook/policy.md):
# `DEST=models/base_stage5 scripts/finetune_base.sh 64` made
# models/base_stage5 (stage 5; the shipped base until the more-data rounds of
# scripts/finetune_more_data.sh); `scripts/finetune_base.sh 96` is the same on
# 96-pixel frames (12x12 visual tokens instead of 8x8). Records 4 x 250
# expert episodes (seeds 1000, 1250, 2000, 2250) at that size, trains with
# configs/recipe/finetune_policy.toml (its image_size set to SIZE), evaluates
# closed-loop. Outputs in out/finetune_SIZE/.
set -euo pipefail
SIZE=${1:-64}
source "$(dirname "${BASH_SOURCE[0]}")/lib.sh"
OUT=out/finetune_$SIZE
mkdir -p $OUT
sed "s/^image_size = .*/image_size = $SIZE/" configs/recipe/finetune_policy.toml > $OUT/config.toml
for seed in 1000 1250 2000 2250; do
  [[ -s $OUT/demos_$seed.bin ]] || run2 $BIN lab demos --episodes 250 --seed $seed --image-size $SIZE --out $OUT/demos_$seed.bin
done
wait
$BIN lab train --data $OUT/demos_1000.bin --data $OUT/demos_1250.bin --data $OUT/demos_2000.bin --data $OUT/demos_2250.bin \
  --config $OUT/config.toml --init-from models/base_scratch --out $OUT/policy --json $OUT/train.json
$BIN lab eval --policy $OUT/policy --episodes 10 --seeds 3 --json $OUT/eval.json
if [[ -n ${DEST:-} ]]; then rm -rf "$DEST" && cp -r $OUT/policy "$DEST"; fi
