# Sourced by the scripts that test under load: starts $HOGS busy loops (one
# per core by default), each at the tests' own priority, and stops them when
# the script exits. Their pids are in `hogs`.
HOGS=${HOGS:-$(nproc)}
export OMP_WAIT_POLICY=PASSIVE
hogs=()
for _ in $(seq 1 "$HOGS"); do
  bash -c 'while :; do :; done' &
  hogs+=($!)
done
trap 'kill "${hogs[@]}" 2>/dev/null || true' EXIT
