#!/usr/bin/env bash
# Stages 6 and 7 of the base policy (README, "The policy"): more expert data,
# in two rounds of the same low-rate fine-tuning (configs/finetune_more_data.toml,
# 10,000 steps each). Round 1 starts from stage 5 (FROM, default
# models/base_stage5) on 2,000 expert episodes (seeds 1000, 1250, 2000, 2250,
# 3000, 3250, 4000, 4250); round 2 starts from round 1's raw weights on
# those and 1,000 more (seeds 6000, 6250, 8000, 8250). Each round is
# evaluated closed-loop with its averaged and its raw weights. Outputs in
# out/more_data/; DEST=models/base copies round 2's raw weights there.
set -euo pipefail
FROM=${FROM:-models/base_stage5}
source "$(dirname "${BASH_SOURCE[0]}")/lib.sh"
OUT=out/more_data
mkdir -p $OUT
ROUND1=(1000 1250 2000 2250 3000 3250 4000 4250)
ROUND2=(6000 6250 8000 8250)
for seed in "${ROUND1[@]}" "${ROUND2[@]}"; do
  # Stage 5's recordings (scripts/finetune_base.sh 64) are the same episodes.
  if [[ ! -s $OUT/demos_$seed.bin && -s out/finetune_64/demos_$seed.bin ]]; then ln -sf ../finetune_64/demos_$seed.bin $OUT/; fi
  [[ -s $OUT/demos_$seed.bin ]] || run2 $BIN record --episodes 250 --seed $seed --out $OUT/demos_$seed.bin
done
wait
data() { for seed in "$@"; do printf -- '--data %s ' $OUT/demos_$seed.bin; done; }
round() { # NAME INIT SEEDS...
  local name=$1 init=$2
  shift 2
  $BIN train $(data "$@") --config configs/finetune_more_data.toml --init-from "$init" --out $OUT/$name --json $OUT/$name.train.json
  $BIN eval --policy $OUT/$name --episodes 10 --seeds 3 --json $OUT/$name.eval.json
  $BIN eval --policy $OUT/$name/raw --episodes 10 --seeds 3 --json $OUT/$name.raw.eval.json
}
round round1 "$FROM" "${ROUND1[@]}"
round round2 $OUT/round1/raw "${ROUND1[@]}" "${ROUND2[@]}"
if [[ -n ${DEST:-} ]]; then rm -rf "$DEST" && cp -r $OUT/round2/raw "$DEST"; fi
