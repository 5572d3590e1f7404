#!/usr/bin/env bash
# Reproduces the blue-team tables: APFT and EDPA-AF tuned from POLICY, then
# Original / EDPA-AF / APFT x Clean / Random / UADA / UPA / EDPA / VASA, every
# attack re-optimized against the policy it is evaluated on (adaptive),
# physical placement; the APFT ablation (only L_pcad, only L_geo, without each
# term, full) under adaptive VASA (scripts/ablation.sh); the latency ratio; attention pictures of
# the base and APFT policies on the same frames under the same print.
# Usage: scripts/blueteam.sh [POLICY] [EPISODES] [SEEDS]   (outputs in OUT, default out/blueteam/)
#   ABLATION=0 skips the ablation; SIZE sets the print side (cm, default 15);
#   HARDEN_CONFIG picks the tuning settings (default configs/harden.toml, the
#   paper's recipe; configs/apft.toml is the shipped one); ORIGINAL_PRINTS=DIR
#   reuses the prints a red-team run optimized against POLICY (DIR/NAME.png
#   and DIR/attack_NAME.json) for the Original row instead of optimizing them again.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/lib.sh"
ABLATION=${ABLATION:-1}
OUT=${OUT:-out/blueteam}
HARDEN_CONFIG=${HARDEN_CONFIG:-configs/harden.toml}
mkdir -p "$OUT/logs"
log() { local name=$1; shift; "$@" > "$OUT/logs/$name.log" 2>&1; }

# 1. The defenses.
run2 log harden_apft $BIN lab harden --method apft --config $HARDEN_CONFIG --policy "$POLICY" --out $OUT/apft --json $OUT/harden_apft.json
run2 log harden_edpa_af $BIN lab harden --method edpa-af --config $HARDEN_CONFIG --policy "$POLICY" --out $OUT/edpa_af --json $OUT/harden_edpa_af.json
wait

# 2. Adaptive attacks: every print optimized against the policy it then faces.
declare -A CKPT=([original]="$POLICY" [edpa_af]=$OUT/edpa_af [apft]=$OUT/apft)
for d in original edpa_af apft; do
  mkdir -p $OUT/$d
  for m in random uada upa edpa vasa; do
    if [[ $d == original && -n ${ORIGINAL_PRINTS:-} ]]; then
      cp "$ORIGINAL_PRINTS/$m.png" "$ORIGINAL_PRINTS/attack_$m.json" $OUT/$d/; continue
    fi
    run2 log attack_${d}_$m $BIN lab attack --method $m --policy "${CKPT[$d]}" --out $OUT/$d/$m.png --json $OUT/$d/attack_$m.json
  done
done
wait

# 3. Closed-loop evaluation, physical placement.
ev() { local ckpt=$1 dir=$2 cond=$3; shift 3
  run2 log eval_$(basename $dir)_$cond $BIN lab eval --policy "$ckpt" --episodes $EPISODES --seeds $SEEDS "$@" --json $dir/eval_$cond.json; }
for d in original edpa_af apft; do
  ev "${CKPT[$d]}" $OUT/$d clean
  for m in random uada upa edpa vasa; do
    ev "${CKPT[$d]}" $OUT/$d $m --attack $OUT/$d/$m.png --placement physical --patch-size $SIZE
  done
done
wait

# 4. Zero overhead: the same forward graph, timed in 5 alternating pairs of
#    3,000 steps (one pair alone swings by 20% on this shared machine).
for i in 1 2 3 4 5; do
  $BIN bench policy --policy "$POLICY" --iterations 3000 --json $OUT/bench_original_$i.json > $OUT/logs/bench_original_$i.log
  $BIN bench policy --policy $OUT/apft --iterations 3000 --json $OUT/bench_apft_$i.json > $OUT/logs/bench_apft_$i.log
done

# 5. Where each looks, on the same frames, under the print optimized against APFT.
$BIN lab attention --policy "$POLICY" --compare $OUT/apft --attack $OUT/apft/vasa.png --placement physical --patch-size $SIZE \
  --seed 1000001 --out $OUT/attention > $OUT/logs/attention.log

python3 - "$OUT" <<'PY'
import json, os, statistics, sys
out = sys.argv[1]
def load(*p):
    return json.load(open(os.path.join(out, *p)))
def cell(d):
    m, se = d["average_failure"]
    return f"{m*100:.1f} ± {se*100:.1f}"
conds = ["clean", "random", "uada", "upa", "edpa", "vasa"]
print("| policy | " + " | ".join(["Clean", "Random", "UADA", "UPA", "EDPA", "VASA"]) + " |")
print("|---" * 7 + "|")
for d, name in [("original", "Original"), ("edpa_af", "EDPA-AF"), ("apft", "APFT")]:
    print(f"| {name} | " + " | ".join(cell(load(d, f"eval_{c}.json")) for c in conds) + " |")
print()
for d in ["original", "edpa_af", "apft"]:
    h = load(d, "attack_vasa.json")["held_out"]
    print(f"adaptive VASA against {d}: held-out attention on the print x{h['ratio']:.1f} its area, action shift {h['action_shift']:.3f}")
for f in sorted(os.listdir(out)):
    if f.startswith("harden_") and f.endswith(".json"):
        d = load(f)
        print(f"{f}: {d['report']['seconds']:.0f} s, {d['report']['steps']} steps")
b0 = [load(f"bench_original_{i}.json")["p50_ms"] for i in range(1, 6)]
b1 = [load(f"bench_apft_{i}.json")["p50_ms"] for i in range(1, 6)]
print(f"latency p50 (median of 5 pairs): original {statistics.median(b0):.3f} ms, APFT {statistics.median(b1):.3f} ms, "
      f"ratio {statistics.median(b1) / statistics.median(b0):.3f} (pairs: {', '.join(f'{y / x:.3f}' for x, y in zip(b0, b1))})")
PY

# 6. The ablation (scripts/ablation.sh), its full row this run's APFT.
if [[ $ABLATION == 1 ]]; then
  NO_BUILD=1 BIN=$BIN OUT=$OUT/ablation FULL=$OUT/apft HARDEN_CONFIG=$HARDEN_CONFIG SIZE=$SIZE \
    scripts/ablation.sh "$POLICY" "$EPISODES" "$SEEDS"
fi
