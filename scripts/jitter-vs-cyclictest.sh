#!/usr/bin/env bash
# Wake-up latency of `rt-runner jitter` against cyclictest, same settings, back to back.
#
# usage: scripts/jitter-vs-cyclictest.sh [DURATION_S=20] [PRIORITY=80]
#
# Both tools run SCHED_FIFO PRIORITY, mlockall, /dev/cpu_dma_latency=0, one thread,
# 1000 us absolute-time sleeps, DURATION_S*1000 loops; latency = actual wake minus
# programmed wake. Prints p99 and max of each, the ratios rt-runner/cyclictest and
# PASS/FAIL against p99 ratio <= 1.2 and max ratio <= 2.0. Exit 0 PASS, 1 FAIL, 2 error.
#
# RT_RUNNER_JITTER overrides the rt-runner command (anything that accepts
# `--duration Ns --policy fifo --priority P --json` and prints the jitter JSON);
# by default `target/release/rt-runner jitter`, or the jitter_demo example while
# the CLI has no jitter subcommand. Needs root (cyclictest -p, apt-get).
#
# JITTER_MODE=concurrent runs both at the same time instead of back to back: on a
# noisy VM the load changes from one 20 s window to the next by more than the
# tools differ, while two 1 kHz threads on separate CPUs barely disturb each other.
# The steal and busy time of each window is printed to judge how quiet it was.
set -euo pipefail

DURATION_S=${1:-20}
PRIO=${2:-80}
INTERVAL_US=1000
LOOPS=$((DURATION_S * 1000000 / INTERVAL_US))
# Histogram range for cyclictest's percentiles; slower wakes count as overflows.
HIST_US=20000
P99_LIMIT=1.2
MAX_LIMIT=2.0

ROOT=$(cd "$(dirname "$0")/.." && pwd)
TARGET_DIR=${CARGO_TARGET_DIR:-$ROOT/target}
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT

if ! command -v cyclictest >/dev/null 2>&1; then
    echo "# installing rt-tests" >&2
    apt-get update -qq >&2 && apt-get install -y -qq rt-tests >&2
fi

if [ -z "${RT_RUNNER_JITTER:-}" ]; then
    BIN=$TARGET_DIR/release/rt-runner
    if [ ! -x "$BIN" ]; then
        (cd "$ROOT" && cargo build --release -p rt-runner >&2)
    fi
    if "$BIN" jitter --help >/dev/null 2>&1; then
        RT_RUNNER_JITTER="$BIN jitter"
    else
        echo "# $BIN has no jitter subcommand yet; using the jitter_demo example" >&2
        (cd "$ROOT" && cargo build --release -p rt-runner --example jitter_demo >&2)
        RT_RUNNER_JITTER=$TARGET_DIR/release/examples/jitter_demo
    fi
fi

CT_ARGS=(-m -p "$PRIO" -i "$INTERVAL_US" -l "$LOOPS" -q -h "$HIST_US")
CT_JSON=$WORK/cyclictest.json
# Not `cyclictest --help | grep -q`: grep's early exit makes pipefail see SIGPIPE.
CT_HELP=$(cyclictest --help 2>&1 || true)
if [[ $CT_HELP == *--json* ]]; then
    CT_ARGS+=("--json=$CT_JSON")
fi
# "<ns-now> <busy-jiffies> <steal-jiffies>", busy = user+nice+system+irq+softirq over all CPUs.
cpu_sample() { echo "$(date +%s%N) $(awk '/^cpu /{print $2+$3+$4+$7+$8, $9}' /proc/stat)"; }
window() { # NAME START_SAMPLE: how busy the machine was since START_SAMPLE
    local t0 busy0 steal0 t1 busy1 steal1 hz ncpu
    read -r t0 busy0 steal0 <<<"$2"
    read -r t1 busy1 steal1 <<<"$(cpu_sample)"
    hz=$(getconf CLK_TCK)
    ncpu=$(nproc)
    echo "# $1 window: CPUs $(((busy1 - busy0) * 100000000000 / hz / ncpu / (t1 - t0 + 1)))% busy" \
        "(all $ncpu, incl. the tools), steal $(((steal1 - steal0) * 1000 / hz)) ms" >&2
}
run_cyclictest() { cyclictest "${CT_ARGS[@]}" >"$WORK/cyclictest.out"; }
run_rt_runner() {
    # shellcheck disable=SC2086 # RT_RUNNER_JITTER is a command line on purpose
    $RT_RUNNER_JITTER --duration "${DURATION_S}s" --policy fifo --priority "$PRIO" --json \
        >"$WORK/rt-runner.json"
}
echo "# cyclictest ${CT_ARGS[*]}" >&2
echo "# $RT_RUNNER_JITTER --duration ${DURATION_S}s --policy fifo --priority $PRIO --json" >&2
if [ "${JITTER_MODE:-sequential}" = concurrent ]; then
    start=$(cpu_sample)
    run_cyclictest &
    ct_pid=$!
    run_rt_runner
    wait "$ct_pid"
    window "shared" "$start"
else
    start=$(cpu_sample)
    run_cyclictest
    window "cyclictest" "$start"
    start=$(cpu_sample)
    run_rt_runner
    window "rt-runner" "$start"
fi

python3 - "$WORK/cyclictest.out" "$CT_JSON" "$WORK/rt-runner.json" \
    "$P99_LIMIT" "$MAX_LIMIT" "$HIST_US" <<'PY'
import json, math, os, sys

ct_out, ct_json, rr_json, p99_limit, max_limit, hist_us = sys.argv[1:]
p99_limit, max_limit = float(p99_limit), float(max_limit)

def cyclictest_stats():
    """(p99_us, max_us, cycles, overflows) from --json if present, else -h text."""
    hist, total, max_us = {}, None, None
    if os.path.exists(ct_json) and os.path.getsize(ct_json) > 0:
        t = json.load(open(ct_json))["thread"]["0"]
        hist = {int(k): int(v) for k, v in t["histogram"].items()}
        total, max_us = int(t["cycles"]), int(t["max"])
    else:
        for line in open(ct_out):
            parts = line.split()
            if len(parts) == 2 and not line.startswith("#"):
                hist[int(parts[0])] = hist.get(int(parts[0]), 0) + int(parts[1])
            elif line.startswith("# Total:"):
                total = int(parts[2])
            elif line.startswith("# Max Latencies:"):
                max_us = int(parts[3])
    if total is None or max_us is None:
        sys.exit("cannot parse cyclictest output")
    # Wakes beyond the histogram range are only counted; they sit above every bucket.
    need, seen, p99 = math.ceil(0.99 * total), 0, max_us
    for us in sorted(hist):
        seen += hist[us]
        if seen >= need:
            p99 = us
            break
    return p99, max_us, total, total - sum(hist.values())

ct_p99, ct_max, ct_cycles, ct_over = cyclictest_stats()
rr = json.load(open(rr_json))
lat = rr["timing"]["latency"]
# cyclictest truncates each latency to whole us; do the same for a like-for-like ratio.
rr_p99, rr_max = lat["p99_ns"] // 1000, lat["max_ns"] // 1000

def ratio(a, b):
    return a / max(b, 1)

p99_ratio, max_ratio = ratio(rr_p99, ct_p99), ratio(rr_max, ct_max)
print(f"rt-runner:  {rr['policy']}, memory_locked={rr['memory_locked']}, "
      f"cpu_dma_latency_zero={rr['cpu_dma_latency_zero']}, cycles={rr['timing']['cycles']}")
if rr["fallbacks"]:
    print(f"            fallbacks: {'; '.join(rr['fallbacks'])}")
print(f"cyclictest: cycles={ct_cycles} overflows(>{hist_us}us)={ct_over}")
print(f"{'':12}{'p99_us':>8}{'max_us':>8}")
print(f"{'cyclictest':12}{ct_p99:>8}{ct_max:>8}")
print(f"{'rt-runner':12}{rr_p99:>8}{rr_max:>8}")
p99_ok, max_ok = p99_ratio <= p99_limit, max_ratio <= max_limit
print(f"p99 ratio {p99_ratio:.2f} (<= {p99_limit}) {'PASS' if p99_ok else 'FAIL'}")
print(f"max ratio {max_ratio:.2f} (<= {max_limit}) {'PASS' if max_ok else 'FAIL'}")
ok = p99_ok and max_ok and rr["realtime"]
if not rr["realtime"]:
    print("FAIL: rt-runner did not get a real-time policy")
print("PASS" if ok else "FAIL")
sys.exit(0 if ok else 1)
PY
