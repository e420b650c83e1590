#!/usr/bin/env bash
# Every figure of docs/control.md, offline (a few seconds): each committed control law against
# passive on the paper's 20/40/60 km/h pothole (RMS body acceleration, pitch, dynamic tyre
# force, how often the force and slew limits bind), its Table 9 robustness, and the LQR with
# the slew limit lifted to 2 MN/s (for choosing an actuator, not a target).
#
# usage: scripts/control-report.sh            (RT_RUNNER overrides the rt-runner command)
set -euo pipefail
cd "$(dirname "$0")/.."
RT_RUNNER=${RT_RUNNER:-"cargo run --release -q -p rt-runner --"}
for law in paper-relative paper-absolute skyhook-tuned lqr lqg comfort comfort-lqg; do
    echo "=== bench-configs/control/$law.toml"
    $RT_RUNNER tune "bench-configs/control/$law.toml" --evaluate
    echo
done
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
sed -e 's|max_slew_n_per_s = 200000.0|max_slew_n_per_s = 2000000.0|' \
    -e "s|\"../vehicles/camry-2009.toml\"|\"$PWD/bench-configs/vehicles/camry-2009.toml\"|" \
    bench-configs/control/lqr.toml > "$tmp/lqr-no-slew.toml"
echo "=== bench-configs/control/lqr.toml with max_slew_n_per_s = 2 MN/s (the 200 kN/s limit lifted)"
$RT_RUNNER tune "$tmp/lqr-no-slew.toml" --evaluate
echo
# The main job on its unilateral tyre, and the plain LQR on the same tyre (docs/control.md, "The main job").
echo "=== bench-configs/pothole-40kmh.toml (the main job: the comfort preset on the unilateral tyre)"
$RT_RUNNER tune bench-configs/pothole-40kmh.toml --evaluate
echo
sed -e "s|\"../vehicles/camry-2009.toml\"|\"$PWD/bench-configs/vehicles/camry-2009.toml\"\ntyre = \"unilateral\"|" \
    bench-configs/control/lqr.toml > "$tmp/lqr-unilateral.toml"
echo "=== bench-configs/control/lqr.toml with vehicle.tyre = \"unilateral\""
$RT_RUNNER tune "$tmp/lqr-unilateral.toml" --evaluate
