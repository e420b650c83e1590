#!/usr/bin/env bash
# Soak test on the host: `rt-runner run` for DURATION seconds (default 60), in process
# (plant, controller and actuators in one real-time loop at 1 kHz), with the MCAP log on,
# sampling the runner's memory and open file descriptors once a second.
#
#   scripts/soak.sh [DURATION_S]
#
#   RT_RUNNER=PATH   the binary (default: $CARGO_TARGET_DIR or target, /release/rt-runner;
#                    built with `cargo build --release -p rt-runner` if missing)
#   WARMUP_S=N       warm-up excluded from the RSS and fd checks (default 10, at most a
#                    fifth of the run)
#   SOAK_KEEP=1      keep the work directory (log, samples, summary) even on success
#
# Pass criteria (exit 0 only if all hold; exit 1 otherwise, with every failed criterion):
#   * the run completes (end_reason "completed", exit 0);
#   * 0 log records dropped and no log error;
#   * RSS flat after warm-up: max - min of VmRSS over the samples taken while the loop runs,
#     after the first WARMUP_S seconds, within 1 MiB (finalising the log afterwards frees
#     memory; those samples are printed, not judged);
#   * no fd growth: the open-fd count after warm-up never exceeds its value at warm-up;
#   * the MCAP file is valid with exactly one message per cycle on every per-cycle channel
#     (tests/python/check_mcap.py --expect-cycles N --max-dropped 0; runs over 600 s use
#     its --lean mode, which keeps only each message's cycle and time, so that an hour's
#     18 M messages fit in memory and are checked in minutes).
#
# Timing is reported, not judged: the soak is about leaks and the log, and it runs on a
# shared machine. The timing guard is set to `on_timing_fault = "report"`, so a loaded
# host that makes plant time slip does not end the run early; the slip is printed.
#
# The closed loop over CAN is soaked in the qemu guest by the vcan_soak guest test
# (tests/tests/vcan_soak.rs, run by .ci/vcan-suite.sh), which needs real vcan.
set -euo pipefail
cd "$(dirname "$0")/.."

DURATION="${1:-60}"
if ! [[ "$DURATION" =~ ^[0-9]+$ ]] || (( DURATION < 5 )); then
    echo "soak: DURATION must be a whole number of seconds, at least 5 (got '$DURATION')" >&2
    exit 2
fi
WARMUP_S="${WARMUP_S:-10}"
if (( DURATION < 5 * WARMUP_S )); then
    WARMUP_S=$(( DURATION / 5 ))
fi
BIN="${RT_RUNNER:-${CARGO_TARGET_DIR:-target}/release/rt-runner}"
if [[ ! -x "$BIN" ]]; then
    echo "soak: building $BIN"
    cargo build --release -p rt-runner
fi
WORK="$(mktemp -d -t halfcar-soak-XXXXXX)"
PID=
cleanup() {
    [[ -n "$PID" ]] && kill -INT "$PID" 2>/dev/null && wait "$PID" 2>/dev/null
    if [[ "${SOAK_KEEP:-0}" == 1 || "${SOAK_FAILED:-1}" == 1 ]]; then
        echo "soak: work directory kept: $WORK"
    else
        rm -rf "$WORK"
    fi
}
trap cleanup EXIT
LOG="$WORK/soak.mcap"
CFG="$WORK/soak.toml"
sed -e "s#vehicles/camry-2009.toml#$PWD/bench-configs/vehicles/camry-2009.toml#" \
    -e '/^\[scheduling\]/a on_timing_fault = "report"' \
    bench-configs/pothole-40kmh.toml > "$CFG"
LEAN=()
(( DURATION > 600 )) && LEAN=(--lean)

echo "soak: $BIN run (in process) for ${DURATION} s, warm-up ${WARMUP_S} s, log $LOG," \
     "load $(cut -d' ' -f1-3 /proc/loadavg)"
"$BIN" run "$CFG" --duration "${DURATION}s" --json --log "$LOG" \
    > "$WORK/summary.json" 2> "$WORK/stderr.txt" &
PID=$!
START=$SECONDS
: > "$WORK/samples.txt"
while kill -0 "$PID" 2>/dev/null; do
    rss_kb=$(awk '/^VmRSS:/ {print $2}' "/proc/$PID/status" 2>/dev/null || true)
    fds=$(find "/proc/$PID/fd" -mindepth 1 -maxdepth 1 2>/dev/null | wc -l || true)
    [[ -n "$rss_kb" ]] && echo "$(( SECONDS - START )) $rss_kb $fds" >> "$WORK/samples.txt"
    sleep 1
done
set +e
wait "$PID"
RC=$?
set -e
PID=
echo "soak: run ended with exit $RC after $(( SECONDS - START )) s," \
     "load $(cut -d' ' -f1-3 /proc/loadavg)"

set +e
python3 - "$WORK" "$WARMUP_S" "$RC" "$LOG" "$DURATION" "${LEAN[@]}" <<'PY'
import json, subprocess, sys
work, warmup, rc, log = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
duration = int(sys.argv[5])
lean = sys.argv[6:]
fails = []
try:
    with open(f"{work}/summary.json") as f:
        summary = json.load(f)
except Exception as e:
    print(open(f"{work}/stderr.txt").read())
    raise SystemExit(f"soak: FAIL: no JSON summary ({e}), exit {rc}")
samples = [tuple(map(int, l.split())) for l in open(f"{work}/samples.txt") if l.strip()]
# Judged: the samples while the loop runs. The loop runs for at least DURATION s of wall
# time (plant time never runs ahead of the wall clock); after it, finalising the log frees
# memory and closes files, which is neither growth nor a leak (an hour's log took 15 s).
after = [s for s in samples if warmup <= s[0] < duration]
final = [s for s in samples if s[0] >= duration]
if rc != 0 or summary["end_reason"] != "completed":
    fails.append(f"run ended {summary['end_reason']!r}, exit {rc}")
dropped = summary["log"]["dropped"]
if dropped != 0:
    fails.append(f"{dropped} log records dropped")
if summary["log"].get("error"):
    fails.append(f"log error: {summary['log']['error']}")
if len(after) < 2:
    fails.append(f"only {len(after)} samples after warm-up")
else:
    rss = [s[1] for s in after]
    growth = max(rss) - min(rss)
    fd_warm = after[0][2]
    fds = [s[2] for s in after]
    print(f"soak: RSS {min(rss)}..{max(rss)} KiB after warm-up (spread {growth} KiB; "
          f"{after[0][1]} KiB at warm-up, {after[-1][1]} KiB at the end), "
          f"fds {fd_warm} at warm-up, {min(fds)}..{max(fds)} after ({len(after)} samples)")
    if final:
        print(f"soak: while finalising (not judged): RSS {min(s[1] for s in final)}.."
              f"{max(s[1] for s in final)} KiB, fds {min(s[2] for s in final)}.."
              f"{max(s[2] for s in final)} ({len(final)} samples)")
    if growth > 1024:
        fails.append(f"RSS spread {growth} KiB after warm-up (limit 1024)")
    if max(fds) > fd_warm:
        fails.append(f"fd count grew from {fd_warm} to {max(fds)}")
cycles = summary["cycles"]
t = summary["timing"]
g = summary.get("timing_guard") or {}
print(f"soak: {cycles} cycles, overruns {t['overruns']}, missed {t['missed_cycles']}, "
      f"wake latency p99 {t['latency']['p99_ns']/1e3:.1f} µs max {t['latency']['max_ns']/1e3:.1f} µs, "
      f"time slip at end {g.get('time_slip_ms', 0):.1f} ms (timing fault: {g.get('fault')}), "
      f"log dropped {dropped}")
chk = subprocess.run([sys.executable, "tests/python/check_mcap.py", log,
                      "--expect-cycles", str(cycles), "--max-dropped", "0", *lean],
                     capture_output=True, text=True)
print("soak: check_mcap.py" + (" --lean" if lean else "") + ":",
      " ".join((chk.stdout + chk.stderr).strip().splitlines()[-1:]))
if chk.returncode != 0:
    fails.append("check_mcap.py failed:\n" + chk.stdout + chk.stderr)
if fails:
    print("soak: FAIL:\n  " + "\n  ".join(fails))
    raise SystemExit(1)
print("soak: PASS")
PY
VERDICT=$?
set -e
SOAK_FAILED=$(( VERDICT != 0 ))
exit "$VERDICT"
