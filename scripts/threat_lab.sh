#!/usr/bin/env bash
# The threat lab (docs/results.md, "Threat lab"): runs the threat catalogue
# (`vlaguard lab threats` lists it) through the whole mesh and writes, per
# fleet size, one JSON, one Markdown table and one detection-latency CDF
# (PNG): per threat, per defense, per number of lying observers: positives
# flagged, within 1 s of the attack's onset, on behaviour alone, latency
# p50/p95, clean robots flagged, framed robots quarantined, task success;
# every rate with its count and exact 95% interval.
#
# Evaluation seeds (default 20000..20010) lie outside every range a choice
# was made on: the detector is calibrated on clean seeds 10200..10212 and
# its rules were tried on 10300..10304. Outputs in $OUT (default
# out/threat_lab/). Variables: ROBOTS (fleet sizes, default "4"), EVAL_SEEDS
# (FIRST..END), THREATS, DEFENSES, LIARS (space-separated), DETECTOR
# (default configs/detector.toml), SIZE (print side, cm), FLEET (the fleet
# file each size is made from, default scenarios/fleet_demo.toml), BIN/NO_BUILD (lib.sh).
#
# CALIBRATE=VARIANT.toml first refits that detector variant (its weights,
# windows and rules kept; baselines and thresholds refitted) on recorded
# clean episodes (seeds 10200..10212, CAL_ROBOTS robots, default 4) and
# evaluates with it: how the shipped configs/detector.toml was made (see
# configs/README.md).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/lib.sh"
OUT=${OUT:-out/threat_lab}
EVAL_SEEDS=${EVAL_SEEDS:-20000..20010}
THREATS=${THREATS:-clean vasa vasa-some random poster lying-agent lying-agent-drive lying-agent-attention silent-agent drift-liar collude-frame collude-hide vasa+loss=0.1 lying-agent+loss=0.1 clean+partition=r1@20-30 lying-agent+partition=o0@20-40 forge replay sybil stolen-key}
DEFENSES=${DEFENSES:-none fallback}
LIARS=${LIARS:-0 1}
DETECTOR=${DETECTOR:-configs/detector.toml}
FLEET=${FLEET:-scenarios/fleet_demo.toml}
mkdir -p "$OUT"
if [[ -n ${CALIBRATE:-} ]]; then
  rm -rf "$OUT/calibration"
  cal_fleet=$OUT/fleet_calibration.toml
  sed -e "s/^robots = .*/robots = ${CAL_ROBOTS:-4}/" "$FLEET" > "$cal_fleet"
  $BIN lab eval-mesh --config "$cal_fleet" --threat clean --defense none --liars 0 --eval-seeds 10200..10212 \
    --record-dir "$OUT/calibration" > "$OUT/calibration.txt" 2> "$OUT/calibration.log"
  $BIN lab replay-detector --calibration "$OUT/calibration" --eval "$OUT/calibration" --detector "$CALIBRATE" \
    --detector-out "$OUT/detector.toml" | tee "$OUT/detector.txt"
  DETECTOR=$OUT/detector.toml
fi
args=()
for t in $THREATS; do args+=(--threat "$t"); done
for d in $DEFENSES; do args+=(--defense "$d"); done
for l in $LIARS; do args+=(--liars "$l"); done
for n in ${ROBOTS:-4}; do
  fleet=$OUT/fleet_${n}robots.toml
  sed -e "s/^robots = .*/robots = $n/" -e "s#^detector = .*#detector = \"$DETECTOR\"#" "$FLEET" > "$fleet"
  rm -f "$OUT/${n}robots.ticks.jsonl"
  echo "[threat_lab] $n robots, seeds $EVAL_SEEDS: $THREATS"
  $BIN lab eval-mesh --config "$fleet" --eval-seeds "$EVAL_SEEDS" --patch-size "$SIZE" "${args[@]}" \
    --json "$OUT/${n}robots.json" --markdown "$OUT/${n}robots.md" --latency-plot "$OUT/${n}robots_latency.png" \
    --ticks-out "$OUT/${n}robots.ticks.jsonl" 2> "$OUT/${n}robots.log" | tee "$OUT/${n}robots.txt"
done
