# Shared by the experiment scripts (sourced): the release binary, built once,
# and run2, which keeps at most $JOBS commands running (this machine has two cores).
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# BIN=path NO_BUILD=1 runs an already built binary (so edits made while a long
# run goes on do not reach it).
BIN=${BIN:-target/release/vlaguard}
[[ -n ${NO_BUILD:-} ]] || cargo build --release --locked -q --workspace --bins
JOBS=${JOBS:-2}
run2() { "$@" & if (( $(jobs -rp | wc -l) >= JOBS )); then wait -n; fi; }
# The experiment scripts' arguments: [POLICY] [EPISODES] [SEEDS]; SIZE: print side (cm).
POLICY=${1:-models/base}
EPISODES=${2:-5}
SEEDS=${3:-3}
SIZE=${SIZE:-15}
