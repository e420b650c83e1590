#!/usr/bin/env bash
# Wake-up latency of `rt-runner jitter` under SCHED_DEADLINE and under SCHED_FIFO, against
# cyclictest (SCHED_FIFO), with the same period and duration, from one run.
#
# usage: scripts/jitter-vs-cyclictest.sh [DURATION_S=20] [PRIORITY=80]
#
# Each tool: mlockall, /dev/cpu_dma_latency=0, one thread, 1000 us absolute-time sleeps,
# DURATION_S*1000 loops in all; latency = actual wake minus programmed wake. The three:
#   cyclictest -m -p PRIORITY -i 1000                       (SCHED_FIFO PRIORITY)
#   rt-runner jitter --policy fifo --priority PRIORITY       (SCHED_FIFO PRIORITY)
#   rt-runner jitter --policy deadline                       (SCHED_DEADLINE runtime 200 us,
#                                                             period 1 ms, absolute sleep)
# Prints p50, p99 and max of each, the ratios to cyclictest, and PASS/FAIL of each
# rt-runner policy against p99 ratio <= 1.2 and max ratio <= 2.0. Exit 0 if both pass,
# 1 if one fails (or did not get its policy), 2 on an error.
#
# JITTER_MODE says how the three share the machine's minutes (on a noisy VM the load
# changes from one 20 s window to the next by more than the tools differ):
#   interleaved (default)  JITTER_ROUNDS rounds (default 5) of DURATION_S/ROUNDS each, the
#                          three back to back in every round, the order rotated per round.
#                          p50 and p99 are the median over the rounds, max the largest.
#   sequential             one round: the three back to back, DURATION_S each.
#   concurrent             the three at the same time for DURATION_S (three 1 kHz threads
#                          on the VM's CPUs; the deadline thread preempts the FIFO ones).
# The busy and steal time of every window is printed, so a ratio can be judged by how
# quiet its window was.
#
# Pictures: in round 0 (not in concurrent mode), each rt-runner run draws its wake-up
# latency histogram over cyclictest's own `-h` histogram of the same round, into
# JITTER_SVG_DIR (default .) as jitter-vs-cyclictest-{fifo,deadline}.svg
# (`rt-runner jitter --against-cyclictest FILE`).
#
# RT_RUNNER overrides the rt-runner binary (default $CARGO_TARGET_DIR or target,
# /release/rt-runner, built if missing). Needs root (cyclictest -p, SCHED_DEADLINE,
# apt-get for rt-tests when cyclictest is missing).
set -euo pipefail

DURATION_S=${1:-20}
PRIO=${2:-80}
INTERVAL_US=1000
MODE=${JITTER_MODE:-interleaved}
case "$MODE" in
    interleaved) ROUNDS=${JITTER_ROUNDS:-5} ;;
    sequential | concurrent) ROUNDS=1 ;;
    *) echo "JITTER_MODE must be interleaved, sequential or concurrent (got '$MODE')" >&2; exit 2 ;;
esac
WINDOW_MS=$((DURATION_S * 1000 / ROUNDS))
LOOPS=$((WINDOW_MS * 1000 / INTERVAL_US))
if ((LOOPS < 100)); then
    echo "DURATION_S / JITTER_ROUNDS is too short: $LOOPS loops per window" >&2
    exit 2
fi
# Histogram range for cyclictest's percentiles; slower wakes count as overflows.
HIST_US=20000
P99_LIMIT=1.2
MAX_LIMIT=2.0

ROOT=$(cd "$(dirname "$0")/.." && pwd)
SVG_DIR=${JITTER_SVG_DIR:-.}
mkdir -p "$SVG_DIR"
TARGET_DIR=${CARGO_TARGET_DIR:-$ROOT/target}
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT

if ! command -v cyclictest >/dev/null 2>&1; then
    echo "# installing rt-tests" >&2
    apt-get update -qq >&2 && apt-get install -y -qq rt-tests >&2
fi
BIN=${RT_RUNNER:-$TARGET_DIR/release/rt-runner}
if [ ! -x "$BIN" ]; then
    (cd "$ROOT" && cargo build --release -p rt-runner >&2)
fi

CT_ARGS=(-m -p "$PRIO" -i "$INTERVAL_US" -l "$LOOPS" -q -h "$HIST_US")
# Not `cyclictest --help | grep -q`: grep's early exit makes pipefail see SIGPIPE.
CT_HELP=$(cyclictest --help 2>&1 || true)
HAVE_CT_JSON=0
[[ $CT_HELP == *--json* ]] && HAVE_CT_JSON=1
RR_ARGS=(--duration "${WINDOW_MS}ms" --interval-us "$INTERVAL_US" --priority "$PRIO" --json)

# "<ns-now> <busy-jiffies> <steal-jiffies>", busy = user+nice+system+irq+softirq over all CPUs.
cpu_sample() { echo "$(date +%s%N) $(awk '/^cpu /{print $2+$3+$4+$7+$8, $9}' /proc/stat)"; }
window() { # NAME START_SAMPLE: how busy the machine was since START_SAMPLE
    local t0 busy0 steal0 t1 busy1 steal1 hz ncpu
    read -r t0 busy0 steal0 <<<"$2"
    read -r t1 busy1 steal1 <<<"$(cpu_sample)"
    hz=$(getconf CLK_TCK)
    ncpu=$(nproc)
    echo "# $1 window: CPUs $(((busy1 - busy0) * 100000000000 / hz / ncpu / (t1 - t0 + 1)))% busy" \
        "(all $ncpu, incl. the tools), steal $(((steal1 - steal0) * 1000 / hz)) ms," \
        "load $(cut -d' ' -f1 /proc/loadavg)" >&2
}
run_tool() { # TOOL ROUND
    local out=$WORK/$1.$2
    case "$1" in
        cyclictest)
            if ((HAVE_CT_JSON)); then
                cyclictest "${CT_ARGS[@]}" "--json=$out.json" >"$out.out"
            else
                cyclictest "${CT_ARGS[@]}" >"$out.out"
            fi
            ;;
        fifo | deadline)
            # Round 0 of a sequential or interleaved run has cyclictest's histogram of the
            # same round already (it runs first): draw this run's histogram over it.
            local pic=()
            if [ "$2" = 0 ] && [ -s "$WORK/cyclictest.0.out" ] && [ "$MODE" != concurrent ]; then
                pic=(--against-cyclictest "$WORK/cyclictest.0.out" --svg "$SVG_DIR/jitter-vs-cyclictest-$1.svg")
            fi
            "$BIN" jitter "${RR_ARGS[@]}" --policy "$1" "${pic[@]}" >"$out.json"
            ;;
    esac
}
TOOLS=(cyclictest fifo deadline)
echo "# $MODE, $ROUNDS round(s) of ${WINDOW_MS} ms, load $(cut -d' ' -f1-3 /proc/loadavg)" >&2
echo "# cyclictest ${CT_ARGS[*]}" >&2
echo "# $BIN jitter ${RR_ARGS[*]} --policy fifo | deadline" >&2
for ((r = 0; r < ROUNDS; r++)); do
    if [ "$MODE" = concurrent ]; then
        start=$(cpu_sample)
        pids=()
        for t in "${TOOLS[@]}"; do
            run_tool "$t" "$r" &
            pids+=($!)
        done
        for p in "${pids[@]}"; do wait "$p"; done
        window "round $r, all three" "$start"
        continue
    fi
    for ((i = 0; i < 3; i++)); do
        t=${TOOLS[$(((i + r) % 3))]}
        start=$(cpu_sample)
        run_tool "$t" "$r"
        window "round $r, $t" "$start"
    done
done

python3 - "$WORK" "$ROUNDS" "$P99_LIMIT" "$MAX_LIMIT" "$HIST_US" <<'PY'
import json, math, os, statistics, sys

work, rounds, p99_limit, max_limit, hist_us = sys.argv[1:]
rounds, p99_limit, max_limit = int(rounds), float(p99_limit), float(max_limit)

def cyclictest_stats(base):
    """(p50_us, p99_us, max_us, cycles, overflows) from --json if present, else -h text."""
    hist, total, max_us = {}, None, None
    if os.path.exists(base + ".json") and os.path.getsize(base + ".json") > 0:
        t = json.load(open(base + ".json"))["thread"]["0"]
        hist = {int(k): int(v) for k, v in t["histogram"].items()}
        total, max_us = int(t["cycles"]), int(t["max"])
    else:
        for line in open(base + ".out"):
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
    def pct(q):
        need, seen = math.ceil(q * total), 0
        for us in sorted(hist):
            seen += hist[us]
            if seen >= need:
                return us
        return max_us
    return pct(0.50), pct(0.99), max_us, total, total - sum(hist.values())

rows = {"cyclictest": [], "fifo": [], "deadline": []}
info = {}
for r in range(rounds):
    p50, p99, mx, cycles, over = cyclictest_stats(f"{work}/cyclictest.{r}")
    rows["cyclictest"].append((p50, p99, mx, cycles, over))
    for pol in ("fifo", "deadline"):
        rr = json.load(open(f"{work}/{pol}.{r}.json"))
        lat = rr["timing"]["latency"]
        # cyclictest truncates each latency to whole us; do the same for like-for-like ratios.
        rows[pol].append((lat["p50_ns"] // 1000, lat["p99_ns"] // 1000, lat["max_ns"] // 1000,
                          rr["timing"]["cycles"], rr["timing"]["missed_cycles"]))
        info.setdefault(pol, []).append(rr)

for pol, runs in info.items():
    rr = runs[0]
    got = sorted({x["policy"] for x in runs})
    print(f"rt-runner {pol:<8}: {', '.join(got)}, realtime={all(x['realtime'] for x in runs)}, "
          f"memory_locked={rr['memory_locked']}, cpu_dma_latency_zero={rr['cpu_dma_latency_zero']}, "
          f"wake={rr['wake_mode']}")
    falls = sorted({f for x in runs for f in x["fallbacks"]})
    if falls:
        print(f"    fallbacks: {'; '.join(falls)}")
if rounds > 1:
    print(f"per round (p50/p99/max us): " + " | ".join(
        f"{t} " + " ".join(f"{a}/{b}/{c}" for a, b, c, *_ in v) for t, v in rows.items()))

def summary(v):
    return (statistics.median(x[0] for x in v), statistics.median(x[1] for x in v),
            max(x[2] for x in v), sum(x[3] for x in v), sum(x[4] for x in v))

agg = {t: summary(v) for t, v in rows.items()}
label = "median of rounds" if rounds > 1 else "one window"
print(f"{'':22}{'p50_us':>8}{'p99_us':>8}{'max_us':>8}{'cycles':>9}  ({label}; max over all)")
for t, name in (("cyclictest", "cyclictest (FIFO)"), ("fifo", "rt-runner fifo"),
                ("deadline", "rt-runner deadline")):
    p50, p99, mx, cycles, extra = agg[t]
    note = (f"overflows(>{hist_us}us)={extra}" if t == "cyclictest" else f"missed={extra}")
    print(f"{name:<22}{p50:>8g}{p99:>8g}{mx:>8}{cycles:>9}  {note}")

def ratio(a, b):
    return a / max(b, 1)

ok = True
ct = agg["cyclictest"]
for t in ("fifo", "deadline"):
    p50r, p99r, maxr = ratio(agg[t][0], ct[0]), ratio(agg[t][1], ct[1]), ratio(agg[t][2], ct[2])
    p99_ok, max_ok = p99r <= p99_limit, maxr <= max_limit
    real = all(x["realtime"] for x in info[t])
    verdict = "PASS" if p99_ok and max_ok and real else "FAIL"
    ok &= verdict == "PASS"
    print(f"{t:<8} / cyclictest: p50 {p50r:.2f}, p99 {p99r:.2f} (<= {p99_limit}), "
          f"max {maxr:.2f} (<= {max_limit}): {verdict}"
          + ("" if real else " (no real-time policy)"))
print(f"deadline / fifo: p50 {ratio(agg['deadline'][0], agg['fifo'][0]):.2f}, "
      f"p99 {ratio(agg['deadline'][1], agg['fifo'][1]):.2f}, "
      f"max {ratio(agg['deadline'][2], agg['fifo'][2]):.2f}")
for pol in ("fifo", "deadline"):
    pic = info[pol][0].get("against_cyclictest")
    if pic:
        print(f"picture: {pic['svg']} (rt-runner {pol} over cyclictest -h, round 0)")
print("PASS" if ok else "FAIL")
sys.exit(0 if ok else 1)
PY
