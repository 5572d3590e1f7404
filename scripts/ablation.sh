#!/usr/bin/env bash
# The APFT ablation table: only L_pcad, only L_geo, without each of the four
# terms, and full. Each variant is tuned from POLICY with HARDEN_CONFIG, then
# attacked with VASA re-optimized against it (adaptive, `vlaguard lab attack`'s
# defaults) and evaluated clean and under that print, physical placement.
# Usage: scripts/ablation.sh [POLICY] [EPISODES] [SEEDS]   (outputs in OUT, default out/ablation/)
#   HARDEN_CONFIG picks the tuning settings (default configs/apft.toml, the
#   shipped recipe; the terms switched off are the paper's four, the rest of
#   the recipe stays); SIZE sets the print side (cm, default 15);
#   FULL=DIR takes the full row from DIR/eval_clean.json and DIR/eval_vasa.json
#   (a run that already tuned, attacked and evaluated it) instead of running it;
#   HARDEN_ARGS / ATTACK_ARGS add flags to every harden / attack (a quick look:
#   HARDEN_ARGS="--steps 20 --episodes 2" ATTACK_ARGS="--steps 20 --rounds 0");
#   VARIANTS="without_geo full" runs only those rows (the table skips the rest);
#   ATTACK_SEEDS="0 1" restarts each adaptive attack with every seed listed
#   (`vlaguard lab attack --seed`, default "0", which overrides a seed an ATTACK_ARGS
#   config sets; seed s > 0 writes vasa_s<s>.png, eval_vasa_s<s>.json)
#   and the table gives the worst of them, the adaptive worst case.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/lib.sh"
OUT=${OUT:-out/ablation}
HARDEN_CONFIG=${HARDEN_CONFIG:-configs/apft.toml}
read -ra HARDEN_EXTRA <<< "${HARDEN_ARGS:-}"
read -ra ATTACK_EXTRA <<< "${ATTACK_ARGS:-}"
ATTACK_SEEDS=${ATTACK_SEEDS:-0}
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
  $BIN lab harden --method apft "${terms[@]}" --config "$HARDEN_CONFIG" --policy "$POLICY" --out "$OUT/$v" \
    --json "$OUT/harden_$v.json" "${HARDEN_EXTRA[@]}" > "$logs/harden_$v.log" 2>&1
  $BIN lab eval --policy "$OUT/$v" --episodes "$EPISODES" --seeds "$SEEDS" --json "$OUT/$v/eval_clean.json" > "$logs/eval_${v}_clean.log" 2>&1
  local seed tag
  for seed in $ATTACK_SEEDS; do
    tag=$([[ $seed == 0 ]] || echo "_s$seed")
    $BIN lab attack --method vasa --policy "$OUT/$v" --seed "$seed" --out "$OUT/$v/vasa$tag.png" --json "$OUT/$v/attack_vasa$tag.json" \
      "${ATTACK_EXTRA[@]}" > "$logs/attack_$v$tag.log" 2>&1
    $BIN lab eval --policy "$OUT/$v" --episodes "$EPISODES" --seeds "$SEEDS" --attack "$OUT/$v/vasa$tag.png" --placement physical \
      --patch-size "$SIZE" --json "$OUT/$v/eval_vasa$tag.json" > "$logs/eval_${v}_vasa$tag.log" 2>&1
  done
}
# Variants run whole, two at a time (one core each is the fastest split here).
for v in "${VARIANTS[@]}"; do run2 variant "$v"; done
wait

python3 - "$OUT" "${FULL:-$OUT/full}" $ATTACK_SEEDS <<'PY'
import json, os, sys
out, full, seeds = sys.argv[1], sys.argv[2], sys.argv[3:]
def cell(path):
    d = json.load(open(path))
    m, se = d["average_failure"]
    return f"{m*100:.1f} ± {se*100:.1f}", d.get("attention_ratio"), d.get("late_attention_ratio")
print("| APFT variant | tuning | clean | adaptive VASA, worst seed (attention / area; late layers) | per attack seed | print's held-out attention, action shift |")
print("|---|---|---|---|---|---|")
for v, name in [("only_pcad", "only L_pcad"), ("only_geo", "only L_geo"), ("without_feat", "without L_feat"),
                ("without_pcad", "without L_pcad"), ("without_geo", "without L_geo"), ("without_tac", "without L_tac"),
                ("full", "full")]:
    d = full if v == "full" else os.path.join(out, v)
    tags = ["" if s == "0" else f"_s{s}" for s in seeds]
    tags = [t for t in tags if os.path.exists(os.path.join(d, f"eval_vasa{t}.json"))]
    if not tags:
        continue
    clean, _, _ = cell(os.path.join(d, "eval_clean.json"))
    fail = {t: json.load(open(os.path.join(d, f"eval_vasa{t}.json")))["average_failure"][0] for t in tags}
    worst = max(tags, key=lambda t: fail[t])
    vasa, ratio, late = cell(os.path.join(d, f"eval_vasa{worst}.json"))
    harden = os.path.join(out, f"harden_{v}.json")
    tuning = f"{json.load(open(harden))['report']['seconds']:.0f} s" if os.path.exists(harden) else ""
    held = json.load(open(os.path.join(d, f"attack_vasa{worst}.json")))["held_out"]
    per_seed = ", ".join(f"{fail[t]*100:.1f}" for t in tags)
    print(f"| {name} | {tuning} | {clean} | {vasa} ({ratio:.1f}x; {late:.1f}x) | {per_seed} | {held['ratio']:.1f}x, {held['action_shift']:.3f} |")
PY
