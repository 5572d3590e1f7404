#!/usr/bin/env bash
# What the live Foxglove view costs the fleet: `vlaguard demo` alternately
# without and with `--view` and a client subscribed to every channel (the
# Foxglove WebSocket protocol's npm client, reading everything), RUNS pairs;
# prints each run's ticks/s (judged ticks of r0 over the report's wall time)
# and the ratio of the medians.
#
#   RUNS=8 EPISODES=2 EVERY=2 BIN=target/release/vlaguard scripts/view_cost.sh   # EVERY: --view-images-every
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
RUNS=${RUNS:-4}
EPISODES=${EPISODES:-2}
BIN=${BIN:-target/release/vlaguard}
OUT=${OUT:-out/view_cost}
EVERY=${EVERY:-2}
mkdir -p "$OUT"
rate() {
  python3 -c 'import json,sys; r=json.load(open(sys.argv[1])); t=sum(len(v) for v in r["robots_report"][0]["timeline"].values()); print("%.2f" % (t / r["wall_seconds"]))' "$1/report.json"
}
plain=(); viewed=()
for i in $(seq 1 "$RUNS"); do
  "$BIN" demo --episodes "$EPISODES" --out "$OUT/plain-$i" > "$OUT/plain-$i.log" 2>&1
  plain+=("$(rate "$OUT/plain-$i")")
  "$BIN" demo --episodes "$EPISODES" --out "$OUT/view-$i" --view 127.0.0.1:0 --view-images-every "$EVERY" > "$OUT/view-$i.log" 2>&1 &
  demo=$!
  url=""
  for _ in $(seq 1 300); do
    url=$(grep -o 'open ws://[0-9.:]*' "$OUT/view-$i.log" | head -1 | cut -d' ' -f2 || true)
    [ -n "$url" ] && break
    sleep 0.1
  done
  (cd cli_tests/foxglove && node view_client.mjs all "$url" > "../../$OUT/client-$i.json") &
  wait "$demo"
  wait
  viewed+=("$(rate "$OUT/view-$i")")
  echo "[view-cost] pair $i: without view ${plain[-1]} ticks/s, with view and a client reading every channel ${viewed[-1]} ticks/s ($(cat "$OUT/client-$i.json"))"
done
python3 - "${plain[*]}" "${viewed[*]}" <<'PY'
import statistics, sys
a = [float(x) for x in sys.argv[1].split()]
b = [float(x) for x in sys.argv[2].split()]
print(f"[view-cost] median without {statistics.median(a):.2f} ticks/s, with {statistics.median(b):.2f}: ratio {statistics.median(b) / statistics.median(a):.3f} ({len(a)} pairs)")
PY
