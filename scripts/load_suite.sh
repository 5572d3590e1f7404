#!/usr/bin/env bash
# Every test binary that starts a mesh, RUNS times in a row, with a CPU hog
# on each core beside it (a busy loop per core, at the tests' own priority):
# what CI on a busy machine does to them. Prints one line per binary and run,
# and the tally; the failing runs' output is kept in OUT/.
#
#   RUNS=10 OUT=out/load scripts/load_suite.sh            # after CI's build (cargo test --workspace --no-run)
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
# The test executables `cargo test --workspace` builds (CI's build: every
# binary at once, so no feature resolution differs), by target name, with
# the folder of their package to run in, as cargo test does. One
# `cargo test -p P --test T` at a time resolved features per selection and
# rebuilt crates for 1.5-12 minutes, beside the hogs.
declare -A exe dir
while read -r name path folder; do
  exe[$name]=$path; dir[$name]=$folder
done < <(cargo test --workspace --locked --no-run --message-format=json 2>/dev/null | python3 -c '
import json, os, sys
for line in sys.stdin:
    m = json.loads(line)
    t = m.get("target", {})
    if m.get("reason") == "compiler-artifact" and m.get("executable") and "test" in t.get("kind", []):
        print(t["name"], m["executable"], os.path.dirname(m["manifest_path"]))
')
source scripts/hogs.sh
echo "[load] $HOGS CPU hogs: ${hogs[*]}"
pass=0; fail=0
for run in $(seq 1 "$RUNS"); do
  for t in $TESTS; do
    bin=${t##*:} # (the package before the colon is for the reader: test names are unique)
    log="$OUT/$bin-$run.log"
    t0=$(date +%s)
    [ -n "${exe[$bin]:-}" ] || { echo "[load] no test binary named $bin" >&2; exit 2; }
    if (cd "${dir[$bin]}" && "${exe[$bin]}" -q) > "$log" 2>&1; then
      pass=$((pass + 1)); echo "[load] run $run $bin: ok ($(( $(date +%s) - t0 )) s)"; rm -f "$log"
    else
      fail=$((fail + 1)); echo "[load] run $run $bin: FAILED ($(( $(date +%s) - t0 )) s), see $log"
    fi
  done
done
echo "[load] $pass passed, $fail failed ($RUNS runs of $(echo $TESTS | wc -w) binaries, $HOGS hogs)"
[ "$fail" -eq 0 ]
