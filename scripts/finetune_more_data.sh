#!/usr/bin/env bash
# Stages 6 to 11 of the base policy (docs/notebook/policy.md): more expert data,
# in five rounds of the same low-rate fine-tuning, then a weight soup. Round 1 starts from stage 5
# (FROM, default models/base_stage5) on 2,000 expert episodes (seeds 1000,
# 1250, 2000, 2250, 3000, 3250, 4000, 4250); round 2 starts from round 1's raw
# weights on those and 1,000 more (seeds 6000, 6250, 8000, 8250); both
# 10,000 steps (configs/recipe/finetune_more_data.toml), evaluated closed-loop with
# their averaged and their raw weights. Round 3 starts from round 2's raw
# weights on those and 1,000 more (seeds 9000, 9250, 10000, 10250), 20,000
# steps without averaging (configs/recipe/finetune_round3.toml). Round 4 starts
# from round 3 on those and 2,000 more (seeds 11000 to 14250), 24,000 steps
# (configs/recipe/finetune_round4.toml): models/base_stage9. Round 5 starts from
# round 4 on 4,000 new episodes only (seeds 15000 to 22250), 24,000 steps
# (configs/recipe/finetune_round5.toml): models/base_stage10. Stage 11, the shipped
# models/base, is the equal-weight average of rounds 4 and 5 with the stall
# watchdog on (`vlaguard lab average --stall-recovery on`; LAST=4 stops before
# round 5 and the soup). START=N skips the rounds before N (and records only
# the episodes the remaining rounds train on); START=4 starts round 4 from
# ROUND4_FROM (stage 8 of an earlier checkout; none is committed), START=5
# round 5 from the committed models/base_stage9 (ROUND5_FROM), START=6 only
# souping the committed stages 9 and 10. Outputs in out/more_data/;
# DEST=models/base copies the last stage there.
set -euo pipefail
FROM=${FROM:-models/base_stage5}
source "$(dirname "${BASH_SOURCE[0]}")/lib.sh"
OUT=out/more_data
mkdir -p $OUT
ROUND1=(1000 1250 2000 2250 3000 3250 4000 4250)
ROUND2=(6000 6250 8000 8250)
ROUND3=(9000 9250 10000 10250)
ROUND4=(11000 11250 12000 12250 13000 13250 14000 14250)
ROUND5=(15000 15250 16000 16250 17000 17250 18000 18250 19000 19250 20000 20250 21000 21250 22000 22250)
START=${START:-1}
LAST=${LAST:-5}
NEEDED=()
(( LAST < 5 || START > 5 )) || NEEDED+=("${ROUND5[@]}")
(( START > 4 )) || NEEDED+=("${ROUND1[@]}" "${ROUND2[@]}" "${ROUND3[@]}" "${ROUND4[@]}")
for seed in "${NEEDED[@]}"; do
  # Stage 5's recordings (scripts/finetune_base.sh 64) are the same episodes.
  if [[ ! -s $OUT/demos_$seed.bin && -s out/finetune_64/demos_$seed.bin ]]; then ln -sf ../finetune_64/demos_$seed.bin $OUT/; fi
  [[ -s $OUT/demos_$seed.bin ]] || run2 $BIN lab demos --episodes 250 --seed $seed --out $OUT/demos_$seed.bin
done
wait
data() { for seed in "$@"; do printf -- '--data %s ' $OUT/demos_$seed.bin; done; }
round() { # NAME CONFIG INIT SEEDS...
  local name=$1 config=$2 init=$3
  shift 3
  $BIN lab train $(data "$@") --config "$config" --init-from "$init" --out $OUT/$name --json $OUT/$name.train.json
  $BIN lab eval --policy $OUT/$name --episodes 10 --seeds 3 --json $OUT/$name.eval.json
  if [[ -d $OUT/$name/raw ]]; then $BIN lab eval --policy $OUT/$name/raw --episodes 10 --seeds 3 --json $OUT/$name.raw.eval.json; fi
}
(( START > 1 )) || round round1 configs/recipe/finetune_more_data.toml "$FROM" "${ROUND1[@]}"
(( START > 2 )) || round round2 configs/recipe/finetune_more_data.toml $OUT/round1/raw "${ROUND1[@]}" "${ROUND2[@]}"
(( START > 3 )) || round round3 configs/recipe/finetune_round3.toml $OUT/round2/raw "${ROUND1[@]}" "${ROUND2[@]}" "${ROUND3[@]}"
if (( START > 3 )); then ROUND4_FROM=${ROUND4_FROM:?START=4 needs ROUND4_FROM, a stage-8 checkpoint}; else ROUND4_FROM=$OUT/round3; fi
(( START > 4 )) || round round4 configs/recipe/finetune_round4.toml "$ROUND4_FROM" "${ROUND1[@]}" "${ROUND2[@]}" "${ROUND3[@]}" "${ROUND4[@]}"
if (( START > 4 )); then STAGE9=${ROUND5_FROM:-models/base_stage9}; else STAGE9=$OUT/round4; fi
LAST_OUT=$STAGE9
if (( LAST >= 5 )); then
  if (( START > 5 )); then STAGE10=models/base_stage10; else STAGE10=$OUT/round5; fi
  (( START > 5 )) || round round5 configs/recipe/finetune_round5.toml "$STAGE9" "${ROUND5[@]}"
  $BIN lab average --policy "$STAGE9" --policy "$STAGE10" --stall-recovery on --out $OUT/soup
  $BIN lab eval --policy $OUT/soup --episodes 10 --seeds 3 --json $OUT/soup.eval.json
  LAST_OUT=$OUT/soup
fi
if [[ -n ${DEST:-} ]]; then rm -rf "$DEST" && cp -r "$LAST_OUT" "$DEST"; fi
