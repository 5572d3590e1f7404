#!/usr/bin/env bash
# The CPU a keyless copy flood costs: the demo (`--insecure`) with every node
# it waited for, and the attacker (`lab red-team --threat world-flood`), each
# under /usr/bin/time. ARM is `base` (no attacker) or `copies`.
#
#   scripts/flood_cpu.sh base out/cpu/base; scripts/flood_cpu.sh copies out/cpu/copies
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
arm=$1
dir=$2
BIN=${BIN:-target/release/vlaguard}
RATE=${RATE:-14000}
rm -rf "$dir"
mkdir -p "$(dirname "$dir")"
/usr/bin/time -f "fleet cpu %U s user %S s sys, %e s wall" -o "$dir.demo.time" \
  "$BIN" demo --episodes 2 --out "$dir" --insecure > "$dir.log" 2>&1 &
demo=$!
attacker=""
if [ "$arm" != base ]; then
  until grep -q "world node running" "$dir/logs/world.log" 2>/dev/null; do sleep 0.1; done
  router=$(sed -n 's/.*router on \([^;]*\);.*/\1/p' "$dir.log" | head -n1)
  /usr/bin/time -f "attacker cpu %U s user %S s sys, %e s wall" -o "$dir.attack.time" \
    "$BIN" lab red-team --router "$router" --fleet demo --threat world-flood --world-flood-rate "$RATE" \
    --seconds 600 > "$dir.attack.log" 2>&1 &
  attacker=$!
fi
wait "$demo"
if [ -n "$attacker" ]; then
  # SIGINT to the red team itself (not /usr/bin/time): it stops and says what it sent.
  pkill -INT -f "lab red-team --router $router" || true
  wait "$attacker" || true
  cat "$dir.attack.time"
  grep "sent in all" "$dir.attack.log" || true
fi
cat "$dir.demo.time"
python3 -c "import json,sys; print('report wall_seconds', round(json.load(open(sys.argv[1]))['wall_seconds'], 1))" "$dir/report.json"
