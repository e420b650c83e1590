#!/usr/bin/env bash
# The live view's cost on the loop (issue 24): the same run with no live view (A) and with
# `--live` and a subscribing Foxglove client (B, tests/ts/live-client.mjs, which subscribes
# to every channel), interleaved A/B/A/B… so drift on a noisy machine cancels. Prints the
# per-pair and median B/A ratios of `timing.exec.p99_ns` and `timing.latency.p99_ns` from
# `run --json`. Bounds from the issue: exec ≤ 1.05, latency ≤ 1.1. No tuning, no asserts:
# the numbers go in BENCHMARKS.md.
#
# usage: scripts/bench-live.sh [PAIRS (default 3)] [DURATION (default 20s)] [CONFIG]
# needs: target/release/rt-runner (cargo build --release -p rt-runner; CARGO_TARGET_DIR is
# honoured), node and tests/ts/node_modules (scripts/install-test-deps.sh).
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
pairs="${1:-3}"
duration="${2:-20s}"
config="${3:-$here/bench-configs/pothole-40kmh.toml}"
bin="${CARGO_TARGET_DIR:-$here/target}/release/rt-runner"
[[ -x "$bin" ]] || { echo "bench-live: $bin is missing: cargo build --release -p rt-runner" >&2; exit 2; }
[[ -d "$here/tests/ts/node_modules/@foxglove/ws-protocol" ]] ||
  { echo "bench-live: tests/ts/node_modules is missing: scripts/install-test-deps.sh" >&2; exit 2; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
limit_s=$(( ${duration%s} + 30 ))

for i in $(seq 1 "$pairs"); do
  # A: no live view.
  "$bin" run "$config" --duration "$duration" --json --log "$tmp/a$i.mcap" >"$tmp/a$i.json"
  # B: --live on its own port (no TIME_WAIT clash), a client subscribed the whole run.
  port=$(( 18765 + i ))
  "$bin" run "$config" --duration "$duration" --json --log "$tmp/b$i.mcap" \
    --live "127.0.0.1:$port" >"$tmp/b$i.json" &
  run_pid=$!
  node "$here/tests/ts/live-client.mjs" "ws://127.0.0.1:$port" 0 "$limit_s" >"$tmp/c$i.json" &
  client_pid=$!
  wait "$run_pid"
  wait "$client_pid" || true
  echo "bench-live: pair $i done" >&2
done

python3 - "$tmp" "$pairs" <<'PY'
import json, statistics, sys
tmp, pairs = sys.argv[1], int(sys.argv[2])
def t(p):
    v = json.load(open(p))
    return v["timing"]["exec"]["p99_ns"] / 1e3, v["timing"]["latency"]["p99_ns"] / 1e3
rows = []
print(f"{'pair':>4} {'exec p99 A':>11} {'exec p99 B':>11} {'ratio':>6} {'lat p99 A':>10} {'lat p99 B':>10} {'ratio':>6} {'client msgs':>11}")
for i in range(1, pairs + 1):
    (ea, la), (eb, lb) = t(f"{tmp}/a{i}.json"), t(f"{tmp}/b{i}.json")
    try:
        msgs = sum(len(m) for m in json.load(open(f"{tmp}/c{i}.json"))["messages"].values())
    except Exception:
        msgs = 0
    rows.append((eb / ea, lb / la))
    print(f"{i:>4} {ea:>11.1f} {eb:>11.1f} {eb/ea:>6.3f} {la:>10.1f} {lb:>10.1f} {lb/la:>6.3f} {msgs:>11}")
me = statistics.median(r[0] for r in rows)
ml = statistics.median(r[1] for r in rows)
print(f"median ratio: exec p99 {me:.3f} (bound 1.05: {'within' if me <= 1.05 else 'EXCEEDED'}), "
      f"wake-up latency p99 {ml:.3f} (bound 1.1: {'within' if ml <= 1.1 else 'EXCEEDED'})")
PY
