#!/usr/bin/env bash
# Runs one test binary over and over beside a busy loop per core, with core
# dumps on, until a run dies of a signal (a crash in native code: libtorch,
# MuJoCo, Mesa); then prints every thread's backtrace from the core with gdb.
# The crash's output, core and backtrace stay in OUT/.
#
#   PKG=vlaguard-tests TEST=verifier RUNS=40 OUT=out/crash scripts/crash_hunt.sh
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PKG=${PKG:?the package, e.g. vlaguard-tests}
TEST=${TEST:?the test binary, e.g. verifier}
RUNS=${RUNS:-40}
OUT=${OUT:-out/crash}
command -v gdb > /dev/null || { echo "[crash] gdb is missing (apt-get install gdb)"; exit 1; }
bin=$(cargo test --no-run --locked -q -p "$PKG" --test "$TEST" --message-format=json \
  | TEST="$TEST" python3 -c 'import json, os, sys; print(next(m["executable"] for m in map(json.loads, sys.stdin) if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == os.environ["TEST"] and "test" in m["target"]["kind"]))')
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
ulimit -c unlimited
source scripts/hogs.sh
echo "[crash] $bin, $RUNS runs beside $HOGS busy loops; cores in $OUT"
for run in $(seq 1 "$RUNS"); do
  t0=$(date +%s)
  set +e
  (cd "$OUT" && exec "$bin" --quiet) > "$OUT/run-$run.log" 2>&1
  rc=$?
  set -e
  echo "[crash] run $run: rc $rc ($(( $(date +%s) - t0 )) s)"
  core=$(ls -t "$OUT"/core* 2> /dev/null | head -1 || true)
  if [ "$rc" -ge 128 ]; then
    echo "[crash] run $run died of signal $((rc - 128)); output in $OUT/run-$run.log"
    if [ -n "$core" ]; then
      gdb -batch -ex "thread apply all bt" "$bin" "$core" > "$OUT/backtrace.txt" 2>&1 || true
      echo "[crash] backtrace of every thread: $OUT/backtrace.txt"
    else
      echo "[crash] no core was written (core_pattern: $(cat /proc/sys/kernel/core_pattern))"
    fi
    exit 1
  fi
  if [ "$rc" -eq 0 ]; then rm -f "$OUT/run-$run.log"; else echo "[crash] run $run failed without a signal; output kept in $OUT/run-$run.log"; fi
done
echo "[crash] no crash in $RUNS runs"
