#!/usr/bin/env bash
# Builds the SocketCAN test suite (tests/tests/vcan_*.rs, feature `vcan` of the
# integration-tests package) and runs it in the qemu guest (.ci/vcan/run-suite.sh),
# because the CI host kernel has no CAN support.
#
# usage: .ci/vcan-suite.sh [--debug|--release] [--native] [RUN-SUITE OPTIONS...] [-- TEST-ARGS...]
#   --debug     build the suite in the dev profile (default: reuses the host suite's
#               build; opt-level 1, so the guest timing is fine)
#   --release   build it in release (~2x smaller binaries, ~4 s faster guest boot, but a
#               second full build of the dependencies)
#   --native    run on this host (needs vcan; see .ci/vcan/README.md)
#   anything else goes to run-suite.sh (e.g. --bin-timeout 600, --keep, -- --nocapture)
#
# Exit status: that of run-suite.sh (0 only if every test binary passed).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

PROFILE=()
PASS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --release) PROFILE=(--release); shift ;;
    --debug) PROFILE=(); shift ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed -e '/^set -euo/d' -e 's/^# \{0,1\}//'; exit 0 ;;
    *) PASS+=("$1"); shift ;;
  esac
done

mkdir -p target
JSON=target/vcan-suite.json
echo "vcan-suite: building the guest suite (cargo test --no-run ${PROFILE[*]} -p integration-tests --features vcan)" >&2
t0=$(date +%s)
cargo test --no-run "${PROFILE[@]}" --message-format=json -p integration-tests --features vcan >"$JSON"
echo "vcan-suite: build took $(( $(date +%s) - t0 )) s" >&2

# --strip-debug: the guest copies lose file:line in backtraces but boot much faster.
exec bash .ci/vcan/run-suite.sh --cargo-json "$JSON" --cargo-match '^vcan' \
  --bin-timeout 600 --strip-debug --iface vcan0 --iface vcan1 "${PASS[@]}"
