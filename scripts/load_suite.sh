#!/usr/bin/env bash
# Every test binary that starts a mesh, RUNS times in a row, with a CPU hog
# on each core beside it (a busy loop per core, at the tests' own priority):
# what CI on a busy machine does to them. Prints one line per binary and run,
# and the tally; the failing runs' output is kept in OUT/.
#
#   RUNS=10 OUT=out/load scripts/load_suite.sh            # after a debug build (cargo build --workspace --all-targets)
#   TESTS="vlaguard-tests:threats vlaguard:fleet" RUNS=3 scripts/load_suite.sh
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
RUNS=${RUNS:-10}
OUT=${OUT:-out/load}
TESTS=${TESTS:-"vlaguard-tests:mesh vlaguard-tests:threats vlaguard-tests:attacks vlaguard-tests:cells \
vlaguard-tests:secure_transport vlaguard-tests:intent_mesh vlaguard-tests:world_node \
vlaguard-tests:observer_perception vlaguard-tests:verifier vlaguard-protocol:receive_faults vlaguard-protocol:fair_receive \
vlaguard:fleet vlaguard:fleet_security vlaguard:cells_cli vlaguard:flood vlaguard:record_replay vlaguard:hosts vlaguard:red_team \
vlaguard:sweeps vlaguard:view vlaguard:benches"}
mkdir -p "$OUT"
source scripts/hogs.sh
echo "[load] $HOGS CPU hogs: ${hogs[*]}"
pass=0; fail=0
for run in $(seq 1 "$RUNS"); do
  for t in $TESTS; do
    pkg=${t%%:*}; bin=${t##*:}
    log="$OUT/$bin-$run.log"
    t0=$(date +%s)
    if cargo test -q --locked -p "$pkg" --test "$bin" > "$log" 2>&1; then
      pass=$((pass + 1)); echo "[load] run $run $bin: ok ($(( $(date +%s) - t0 )) s)"; rm -f "$log"
    else
      fail=$((fail + 1)); echo "[load] run $run $bin: FAILED ($(( $(date +%s) - t0 )) s), see $log"
    fi
  done
done
echo "[load] $pass passed, $fail failed ($RUNS runs of $(echo $TESTS | wc -w) binaries, $HOGS hogs)"
[ "$fail" -eq 0 ]
