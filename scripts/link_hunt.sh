#!/usr/bin/env bash
# Hunts lost links in a viewed demo: RUNS times, two `vlaguard demo --episodes 2
# --record --view` at once (the load of the view test, whose second test runs a
# fleet beside it), each watched by the view test's four Foxglove clients (one
# stalls, one leaves, one reads everything, one watches r1). Zenoh's transport
# and TLS link log at debug. A run's folder is kept in OUT/keep-RUN when a link
# failed before the world's last episode ended, or the world held a robot for
# want of its command; OUT/summary.txt has a line per demo.
#
#   cargo build --workspace --bins && RUNS=15 OUT=out/linkhunt scripts/link_hunt.sh
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
RUNS=${RUNS:-15}
OUT=${OUT:-out/linkhunt}
BIN=target/debug/vlaguard
[ -x "$BIN" ] || { echo "[link-hunt] build first: cargo build --workspace --bins"; exit 1; }
[ -d cli_tests/foxglove/node_modules ] || { echo "[link-hunt] run scripts/bootstrap.sh (the npm client)"; exit 1; }
export RUST_LOG=${RUST_LOG:-info,zenoh=warn,zenoh::net::runtime::orchestrator=error,zenoh_transport=debug,zenoh_link_tls=debug}
mkdir -p "$OUT"

# One viewed demo into $1, with the four clients; returns when it has ended.
demo() {
  local d=$1 url=""
  rm -rf "$d"; mkdir -p "$d"
  "$BIN" demo --episodes 2 --out "$d" --record "$d/run.mcap" --view 127.0.0.1:0 > "$d/stdout.txt" 2> "$d/operator.log" &
  local pid=$!
  for _ in $(seq 1 600); do
    url=$(grep -o 'ws://127.0.0.1:[0-9]*' "$d/stdout.txt" 2> /dev/null | head -1 || true)
    [ -n "$url" ] && break
    sleep 0.1
  done
  local clients=()
  for mode in "stall $url 30" "leave $url" "all $url" "watch $url /r1/camera 64x64 r1 120"; do
    (cd cli_tests/foxglove && exec node view_client.mjs $mode > /dev/null 2>&1) &
    clients+=($!)
  done
  local rc=0
  wait $pid || rc=$?
  echo "rc=$rc" >> "$d/stdout.txt"
  kill "${clients[@]}" 2> /dev/null || true
  wait "${clients[@]}" 2> /dev/null || true
}

for i in $(seq 1 "$RUNS"); do
  demo "$OUT/a" &
  demo "$OUT/b" &
  wait
  for x in a b; do
    d=$OUT/$x
    # (grep finds nothing in a clean run: `|| true` keeps `set -e` from stopping there.)
    end=$({ grep -h "episode finished" "$d/logs/world.log" || true; } | tail -1 | cut -c12-23)
    early=$({ grep -h "RX task failed\|TX task failed\|Unable to push" "$d/operator.log" "$d"/logs/*.log || true; } \
      | cut -c12-23 | awk -v end="$end" '$1 < end' | wc -l)
    held=$(grep -c "no command came" "$d/logs/world.log" || true)
    race=$({ grep -h "handshake not complete" "$d/operator.log" "$d"/logs/*.log || true; } | wc -l)
    echo "run $i$x: link failures before the end $early, robot-ticks held $held, 'handshake not complete' $race, $(tail -1 "$d/stdout.txt")" \
      | tee -a "$OUT/summary.txt"
    if [ "$early" -gt 0 ] || [ "$held" -gt 0 ]; then rm -rf "$OUT/keep-$i$x"; cp -r "$d" "$OUT/keep-$i$x"; fi
  done
done
