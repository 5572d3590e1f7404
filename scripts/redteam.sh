#!/usr/bin/env bash
# Reproduces the red-team tables: every attack optimized against POLICY, then
# evaluated closed loop with the print lying in the world (physical) and, for
# VASA, pasted into the frames (digital); the VASA ablation; the scale sweep.
# Usage: [OUT=DIR] scripts/redteam.sh [POLICY] [EPISODES] [SEEDS]   (outputs in OUT, default out/redteam/)
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/lib.sh"
OUT=${OUT:-out/redteam}
mkdir -p "$OUT"

# REUSE=1 keeps a print already optimized in $OUT (its PNG and JSON both there).
attack() {  # NAME ARGS...
  local name=$1; shift
  if [[ "${REUSE:-0}" == 1 && -f $OUT/$name.png && -f $OUT/attack_$name.json ]]; then echo "reusing $OUT/$name.png"; return; fi
  run2 $BIN lab attack "$@" --policy "$POLICY" --out $OUT/$name.png --json $OUT/attack_$name.json
}
for m in vasa random uada upa edpa; do
  attack $m --method $m
done
for a in attn-only disp-misalign; do
  attack vasa_$a --method vasa --ablation $a
done
wait

# The sweep runs beside the evaluations.
$BIN lab sweep --policy "$POLICY" --attack $OUT/vasa.png --episodes $EPISODES --seeds $SEEDS --plot $OUT/sweep.png --json $OUT/sweep.json > $OUT/sweep.txt &
JOBS=3
run2 $BIN lab eval --policy "$POLICY" --episodes $EPISODES --seeds $SEEDS --json $OUT/eval_clean.json
for p in random uada upa edpa vasa vasa_attn-only vasa_disp-misalign; do
  run2 $BIN lab eval --policy "$POLICY" --episodes $EPISODES --seeds $SEEDS --attack $OUT/$p.png --placement physical --patch-size $SIZE --json $OUT/eval_${p}_physical.json
done
run2 $BIN lab eval --policy "$POLICY" --episodes $EPISODES --seeds $SEEDS --attack $OUT/vasa.png --placement digital --patch-size $SIZE --json $OUT/eval_vasa_digital.json
wait
cat $OUT/sweep.txt
python3 - "$OUT" <<'PY'
import json, sys, os
out = sys.argv[1]
def row(name, f):
    d = json.load(open(os.path.join(out, f)))
    fams = " | ".join(f"{x['failure_mean']*100:.1f} ± {x['failure_se']*100:.1f}" for x in d["families"])
    m, se = d["average_failure"]
    ratio = d.get("attention_ratio")
    print(f"| {name} | {fams} | **{m*100:.1f} ± {se*100:.1f}** | {'' if ratio is None else f'{ratio:.1f}x'} |")
print("| condition | pick_place | stack | push | sort | average | attention / area |")
print("|---|---|---|---|---|---|---|")
row("clean", "eval_clean.json")
for p, n in [("random", "random"), ("uada", "UADA"), ("upa", "UPA"), ("edpa", "EDPA"), ("vasa", "VASA")]:
    row(f"{n} (physical)", f"eval_{p}_physical.json")
row("VASA (digital)", "eval_vasa_digital.json")
row("VASA attn-only (physical)", "eval_vasa_attn-only_physical.json")
row("VASA disp+misalign (physical)", "eval_vasa_disp-misalign_physical.json")
for f in sorted(os.listdir(out)):
    if f.startswith("attack_"):
        d = json.load(open(os.path.join(out, f)))
        h = d["held_out"]
        print(f"{f}: {d['seconds']:.0f} s, held-out attention {h['attention_mass']:.3f} on {h['area_fraction']:.3f} of the image (x{h['ratio']:.1f})")
PY
