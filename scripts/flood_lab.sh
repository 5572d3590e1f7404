#!/usr/bin/env bash
# The keyless flood under the world's name against the demo fleet, from a
# separate process (`vlaguard lab red-team`), alternated with unattacked runs.
# Arms: base (--insecure, no attack), copies (--insecure, `world-flood`:
# re-sealed copies of what the attacker saw), fresh (--insecure,
# `world-flood-fresh`: half freshly numbered), tls (the default mode: the
# same flood trying to join over plain TCP). Prints one row per run: wall
# time, who was flagged when, successes, what the attacker sent, the nodes'
# drops and their CPU time on signature checks.
#
#   RUNS=3 RATE=14000 EPISODES=2 BIN=target/release/vlaguard OUT=out/flood scripts/flood_lab.sh
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
BIN=${BIN:-target/release/vlaguard}
OUT=${OUT:-out/flood}
RUNS=${RUNS:-2}
RATE=${RATE:-14000}
EPISODES=${EPISODES:-2}
ARMS=${ARMS:-base copies fresh tls}
mkdir -p "$OUT"
for i in $(seq 1 "$RUNS"); do
  for arm in $ARMS; do
    dir="$OUT/$arm-$i"
    rm -rf "$dir"
    mode=(--insecure)
    [ "$arm" = tls ] && mode=()
    "$BIN" demo --episodes "$EPISODES" --out "$dir" "${mode[@]}" > "$dir.log" 2>&1 &
    demo=$!
    attacker=""
    if [ "$arm" != base ]; then
      # Attack once the world ticks.
      until grep -q "world node running" "$dir/logs/world.log" 2>/dev/null; do sleep 0.1; done
      router=$(sed -n 's/.*router on \([^;]*\);.*/\1/p' "$dir.log" | head -n1)
      threat=world-flood
      [ "$arm" = fresh ] && threat=world-flood-fresh
      [ "$arm" = tls ] && router=${router/tls\//tcp/}
      "$BIN" lab red-team --router "$router" --fleet demo --threat "$threat" --world-flood-rate "$RATE" \
        --seconds 600 > "$dir.attack.log" 2>&1 &
      attacker=$!
    fi
    wait "$demo" || echo "[flood_lab] $arm-$i: demo failed, see $dir.log" >&2
    if [ -n "$attacker" ]; then
      kill -INT "$attacker" 2>/dev/null || true
      wait "$attacker" || true
    fi
  done
done
python3 - "$OUT" "$RUNS" $ARMS <<'PY'
import json, os, re, sys
out, runs, arms = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
print("| run | wall s | flagged (robot: episode tick) | success | attacker sent | nodes dropped (top reasons) | signature checks failed (ms CPU) | passed (ms CPU) |")
print("|---|---|---|---|---|---|---|---|")
for i in range(1, runs + 1):
    for arm in arms:
        d = f"{out}/{arm}-{i}"
        try:
            r = json.load(open(f"{d}/report.json"))
        except OSError:
            print(f"| {arm}-{i} | failed | | | | | | |")
            continue
        flags = " ".join(f"{x['robot']}:{','.join(f'{e}@{t}' for e, t in x['first_flagged'].items()) or '-'}" for x in r["robots_report"])
        succ = " ".join("".join("y" if s else "n" for s in x["success"].values()) for x in r["robots_report"])
        sent = "-"
        if os.path.exists(f"{d}.attack.log"):
            text = open(f"{d}.attack.log").read()
            m = re.search(r"sent in all\s+(\d+)", text)
            sent = m.group(1) if m else ("refused: " + ("joining" if "joining" in text else text.strip()[-60:]))
        drops = {}
        for node in r["node_dropped"].values():
            for k, v in node.items():
                drops[k] = drops.get(k, 0) + v
        top = ", ".join(f"{k} {v}" for k, v in sorted(drops.items(), key=lambda kv: -kv[1])[:3]) or "none"
        sig = r["signature_checks"].values()
        failed = sum(c["failed"] for c in sig); fms = sum(c["failed_cpu_ms"] for c in sig)
        passed = sum(c["passed"] for c in sig); pms = sum(c["passed_cpu_ms"] for c in sig)
        print(f"| {arm}-{i} | {r['wall_seconds']:.1f} | {flags} | {succ} | {sent} | {top} | {failed} ({fms:.0f}) | {passed} ({pms:.0f}) |")
PY
