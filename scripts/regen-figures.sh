#!/usr/bin/env bash
# Regenerates docs/figures/ (the paper's Figs 14–25 as SVG and summary.html with Tables 10
# and 11) from the current model and bench-configs/paper-matrix.toml. Commit the result:
# rt-runner/tests/paper_figures.rs fails while a committed figure's data differs from what
# the current code draws. Extra arguments go to `rt-runner matrix` (e.g. --json).
set -euo pipefail
cd "$(dirname "$0")/.."
rm -f docs/figures/*.svg docs/figures/summary.html
cargo run -q -p rt-runner -- matrix bench-configs/paper-matrix.toml --plots docs/figures "$@"
