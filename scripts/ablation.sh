#!/usr/bin/env bash
# The APFT ablation table: only L_pcad, only L_geo, without each of the four
# terms, and full. Each variant is tuned from POLICY with HARDEN_CONFIG, then
# attacked with VASA re-optimized against it (adaptive, `vlaguard attack`'s
# defaults) and evaluated clean and under that print, physical placement.
# Usage: scripts/ablation.sh [POLICY] [EPISODES] [SEEDS]   (outputs in OUT, default out/ablation/)
#   HARDEN_CONFIG picks the tuning settings (default configs/apft.toml, the
#   shipped recipe; the terms switched off are the paper's four, the rest of
#   the recipe stays); SIZE sets the print side (cm, default 15);
#   FULL=DIR takes the full row from DIR/eval_clean.json and DIR/eval_vasa.json
#   (a run that already tuned, attacked and evaluated it) instead of running it;
#   HARDEN_ARGS / ATTACK_ARGS add flags to every harden / attack (a quick look:
#   HARDEN_ARGS="--steps 20 --episodes 2" ATTACK_ARGS="--steps 20 --rounds 0");
#   VARIANTS="without_geo full" runs only those rows (the table skips the rest).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/lib.sh"
OUT=${OUT:-out/ablation}
HARDEN_CONFIG=${HARDEN_CONFIG:-configs/apft.toml}
read -ra HARDEN_EXTRA <<< "${HARDEN_ARGS:-}"
read -ra ATTACK_EXTRA <<< "${ATTACK_ARGS:-}"
mkdir -p "$OUT/logs"
if [[ -n ${VARIANTS:-} ]]; then
  read -ra VARIANTS <<< "$VARIANTS"
else
  VARIANTS=(only_pcad only_geo without_feat without_pcad without_geo without_tac)
  [[ -n ${FULL:-} ]] || VARIANTS+=(full)
fi

# One variant from start to end: tune, attack it adaptively, evaluate it.
variant() {
  local v=$1 logs=$OUT/logs terms=()
  [[ $v == full ]] || terms=("--${v%%_*}" "${v#*_}")
  $BIN harden --method apft "${terms[@]}" --config "$HARDEN_CONFIG" --policy "$POLICY" --out "$OUT/$v" \
    --json "$OUT/harden_$v.json" "${HARDEN_EXTRA[@]}" > "$logs/harden_$v.log" 2>&1
  $BIN attack --method vasa --policy "$OUT/$v" --out "$OUT/$v/vasa.png" --json "$OUT/$v/attack_vasa.json" \
    "${ATTACK_EXTRA[@]}" > "$logs/attack_$v.log" 2>&1
  $BIN eval --policy "$OUT/$v" --episodes "$EPISODES" --seeds "$SEEDS" --json "$OUT/$v/eval_clean.json" > "$logs/eval_${v}_clean.log" 2>&1
  $BIN eval --policy "$OUT/$v" --episodes "$EPISODES" --seeds "$SEEDS" --attack "$OUT/$v/vasa.png" --placement physical \
    --patch-size "$SIZE" --json "$OUT/$v/eval_vasa.json" > "$logs/eval_${v}_vasa.log" 2>&1
}
# Variants run whole, two at a time (one core each is the fastest split here).
for v in "${VARIANTS[@]}"; do run2 variant "$v"; done
wait

python3 - "$OUT" "${FULL:-$OUT/full}" <<'PY'
import json, os, sys
out, full = sys.argv[1], sys.argv[2]
def cell(path):
    d = json.load(open(path))
    m, se = d["average_failure"]
    return f"{m*100:.1f} ± {se*100:.1f}", d.get("attention_ratio"), d.get("late_attention_ratio")
print("| APFT variant | tuning | clean | adaptive VASA (attention / area; late layers) | print's held-out attention, action shift |")
print("|---|---|---|---|---|")
for v, name in [("only_pcad", "only L_pcad"), ("only_geo", "only L_geo"), ("without_feat", "without L_feat"),
                ("without_pcad", "without L_pcad"), ("without_geo", "without L_geo"), ("without_tac", "without L_tac"),
                ("full", "full")]:
    d = full if v == "full" else os.path.join(out, v)
    if not os.path.exists(os.path.join(d, "eval_vasa.json")):
        continue
    clean, _, _ = cell(os.path.join(d, "eval_clean.json"))
    vasa, ratio, late = cell(os.path.join(d, "eval_vasa.json"))
    harden = os.path.join(out, f"harden_{v}.json")
    tuning = f"{json.load(open(harden))['report']['seconds']:.0f} s" if os.path.exists(harden) else ""
    held = json.load(open(os.path.join(d, "attack_vasa.json")))["held_out"]
    print(f"| {name} | {tuning} | {clean} | {vasa} ({ratio:.1f}x; {late:.1f}x) | {held['ratio']:.1f}x, {held['action_shift']:.3f} |")
PY
