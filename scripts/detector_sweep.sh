#!/usr/bin/env bash
# Detector variants judged on recorded episodes (docs/results.md, "Mesh and consensus"): records
# the envelope streams (MCAP, one per cell) of 12 clean calibration episodes
# (seeds 10100.., as `eval-mesh --calibrate 12` uses) and of 4 held-out
# episodes per cell (clean and VASA on every station, 0 and 1 lying
# observers; seeds 100..), then replays them through each variant of
# weights x window x minimum ticks with `vlaguard lab replay-detector`
# (consensus re-driven from the recordings, checked to reproduce their
# verdicts). Outputs in $OUT (default out/detector_sweep/).
# FLEET=F records with fleet file F instead (a copy of scenarios/fleet_demo.toml,
# `seed = 100` kept, e.g. with a [checks] section to try). CHECKS, WINDOWS
# and MINS choose the variants (defaults: the 48 of the first sweep in docs/results.md);
# RULES the unexplained-attention rule's (`off`, or THRESHOLD:WINDOW:MIN_TICKS;
# default `off`). ATTACKS the held-out cells' attacks (default `clean vasa`;
# `random` adds benign prints). VASA=PNG records with that print.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/lib.sh"
OUT=${OUT:-out/detector_sweep}
mkdir -p "$OUT/variants"
# A folder is complete once renamed from its .part name.
if [[ ! -d $OUT/calibration ]]; then
  sed 's/^seed = 100$/seed = 10100/' "${FLEET:-scenarios/fleet_demo.toml}" > $OUT/calibration_fleet.toml
  rm -rf $OUT/calibration.part
  $BIN lab eval-mesh --config $OUT/calibration_fleet.toml --episodes 12 --attack clean --defense none --liars 0 \
    --record-dir $OUT/calibration.part > $OUT/calibration.log 2>&1
  mv $OUT/calibration.part $OUT/calibration
fi
if [[ ! -d $OUT/heldout ]]; then
  attacks=(); for a in ${ATTACKS:-clean vasa}; do attacks+=(--attack "$a"); done
  rm -rf $OUT/heldout.part
  $BIN lab eval-mesh ${FLEET:+--config "$FLEET"} ${VASA:+--vasa "$VASA"} --episodes 4 "${attacks[@]}" --defense none --liars 0 --liars 1 \
    --record-dir $OUT/heldout.part > $OUT/heldout.log 2>&1
  mv $OUT/heldout.part $OUT/heldout
fi
echo "| checks weighted | window | min ticks | unexplained rule | threshold | VASA flagged, 0 liars (within 1 s) | VASA flagged, 1 liar (within 1 s) | clean flagged | random print flagged |"
echo "|---|---|---|---|---|---|---|---|---|"
# CHECKS, WINDOWS and MINS pick the variants (space-separated; a '+' joins checks).
for checks in ${CHECKS:-grounding+fixation grounding task+grounding task+grounding+fixation}; do
  checks=${checks//+/ }
  for window in ${WINDOWS:-20 40 80 300}; do
    for min in ${MINS:-4 8 15}; do
     for rule in ${RULES:-off}; do
      name="${checks// /+}_w${window}_m${min}_u${rule//:/-}"
      f=$OUT/variants/$name.toml
      # The base file without its [unexplained] section; the variant's appended.
      sed -e "s/^window = .*/window = $window/" -e "s/^min_ticks = .*/min_ticks = $min/" configs/detector.toml \
        | awk '/^\[/{skip = ($0 == "[unexplained]")} !skip' > "$f"
      for c in task execution grounding fixation expert; do
        w=0.0; [[ " $checks " == *" $c "* ]] && w=1.0
        sed -i "/^\[$c\]$/{n;s/^weight = .*/weight = $w/}" "$f"
      done
      if [[ $rule != off ]]; then
        IFS=: read -r ut uw um <<< "$rule"
        printf '\n[unexplained]\nenabled = true\nthreshold = %s\nwindow = %s\nmin_ticks = %s\n' "$ut" "$uw" "$um" >> "$f"
      fi
      $BIN lab replay-detector --calibration $OUT/calibration --eval $OUT/heldout --detector "$f" \
        --json $OUT/variants/$name.json > $OUT/variants/$name.txt
      python3 - "$OUT/variants/$name.json" "$checks" "$window" "$min" "$rule" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
c = {(x["attack"], x["lying_observers"]): x for x in d["cells"]}
v0, v1 = c[("vasa", 0)], c[("vasa", 1)]
fp = c[("clean", 0)]["clean_flagged"] + c[("clean", 1)]["clean_flagged"]
n = c[("clean", 0)]["clean_robot_episodes"] + c[("clean", 1)]["clean_robot_episodes"]
rnd = [c[k] for k in (("random", 0), ("random", 1)) if k in c]
benign = f"{sum(x['attacked_flagged'] for x in rnd)}/{sum(x['attacked_robot_episodes'] for x in rnd)}" if rnd else "-"
print(f"| {' + '.join(sys.argv[2].split())} | {sys.argv[3]} | {sys.argv[4]} | {sys.argv[5]} | {d['detector']['threshold']:.2f} | "
      f"{v0['attacked_flagged']}/{v0['attacked_robot_episodes']} ({v0['attacked_flagged_within_1s']}) | "
      f"{v1['attacked_flagged']}/{v1['attacked_robot_episodes']} ({v1['attacked_flagged_within_1s']}) | {fp}/{n} | {benign} |")
PY
     done
    done
  done
done
