#!/usr/bin/env bash
# Three "hosts" on this machine for a fleet across hosts: Linux network
# namespaces PREFIX-a, PREFIX-b, PREFIX-c, each joined by a veth pair to a
# bridge inside a fourth namespace PREFIX-sw (the switch). Every address lives
# inside these namespaces only (10.77.0.0/24; nothing in the root namespace).
#
#   scripts/netns_hosts.sh up   [PREFIX]   # make them (idempotent: down first)
#   scripts/netns_hosts.sh down [PREFIX]   # remove them
#   scripts/netns_hosts.sh check [PREFIX]  # each host reaches the other two
#
# Host addresses: a 10.77.0.1, b 10.77.0.2, c 10.77.0.3. Needs root and `ip`
# (iproute2); exits 3 with a reason where network namespaces are unavailable.
# (`tc netem` does not exist on this kernel: delay and loss are the node
# runtime's seeded receive faults, `[guard.receive_faults]` in a fleet file.)
set -euo pipefail
cmd=${1:-}
prefix=${2:-vlg}
hosts=(a b c)
sw="$prefix-sw"

unavailable() { echo "netns_hosts: $*" >&2; exit 3; }

down() {
  for h in "${hosts[@]}" sw; do
    ip netns del "$prefix-$h" 2>/dev/null || true
  done
}

up() {
  [ "$(id -u)" -eq 0 ] || unavailable "needs root to make network namespaces"
  command -v ip >/dev/null || unavailable "iproute2 (ip) is not installed"
  down
  ip netns add "$sw" || unavailable "ip netns add failed: network namespaces are unavailable here"
  ip -n "$sw" link add br0 type bridge
  ip -n "$sw" link set br0 up
  ip -n "$sw" link set lo up
  local k=1
  for h in "${hosts[@]}"; do
    local ns="$prefix-$h"
    ip netns add "$ns"
    # One end in the host, one on the switch's bridge.
    ip link add "eth-$prefix-$h" netns "$ns" type veth peer name "port-$h" netns "$sw"
    ip -n "$ns" link set "eth-$prefix-$h" name eth0
    ip -n "$ns" addr add "10.77.0.$k/24" dev eth0
    ip -n "$ns" link set eth0 up
    ip -n "$ns" link set lo up
    ip -n "$sw" link set "port-$h" master br0
    ip -n "$sw" link set "port-$h" up
    k=$((k + 1))
  done
}

check() {
  local k=1
  for h in "${hosts[@]}"; do
    for peer in 1 2 3; do
      [ "$peer" -eq "$k" ] && continue
      # A TCP connection (no ping on this machine): a listener in the peer, a client here.
      ip netns exec "$prefix-${hosts[$((peer - 1))]}" python3 -c "
import socket; s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind(('10.77.0.$peer', 7999)); s.listen(1); s.settimeout(5); s.accept()" &
      local listener=$!
      sleep 0.3
      ip netns exec "$prefix-$h" python3 -c "
import socket; socket.create_connection(('10.77.0.$peer', 7999), timeout=3)" \
        || { kill "$listener" 2>/dev/null; echo "netns_hosts: $prefix-$h cannot reach 10.77.0.$peer" >&2; exit 1; }
      wait "$listener"
    done
    k=$((k + 1))
  done
  echo "netns_hosts: $prefix-a 10.77.0.1, $prefix-b 10.77.0.2, $prefix-c 10.77.0.3 reach each other"
}

case "$cmd" in
  up) up ;;
  down) down ;;
  check) check ;;
  *) echo "usage: $0 up|down|check [PREFIX]" >&2; exit 2 ;;
esac
