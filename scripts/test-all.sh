#!/usr/bin/env bash
# Runs every test: the host suite (cargo test --workspace, including the Python mcap and
# cantools cross-checks) and the SocketCAN suite inside a qemu guest with real vcan.
# Installs what it needs on a fresh Debian machine (as root); idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/install-test-deps.sh
mkdir -p target

echo "== host suite: cargo test --workspace"
cargo test --workspace --all-targets 2>&1 | tee target/host-tests.log
cargo test --workspace --doc 2>&1 | tee -a target/host-tests.log

echo "== Python: the MCAP checker catches broken files"
python3 tests/python/test_check_mcap.py 2>&1 | tee target/python-tests.log

echo "== SocketCAN suite in a qemu guest (vcan)"
bash .ci/vcan-suite.sh 2>&1 | tee target/vcan-tests.log

# One closing line over both suites.
python3 - <<'PY'
import re
passed = failed = 0
for f in ("target/host-tests.log",):
    for m in re.finditer(r"test result: \w+\. (\d+) passed; (\d+) failed", open(f).read()):
        passed += int(m.group(1)); failed += int(m.group(2))
py = re.search(r"^Ran (\d+) tests?", open("target/python-tests.log").read(), re.M)
if not py or "OK" not in open("target/python-tests.log").read():
    raise SystemExit("python checker self-tests failed or reported nothing")
passed += int(py.group(1))
v = re.findall(r"^vcan-guest: (\d+) passed, (\d+) failed", open("target/vcan-tests.log").read(), re.M)
if not v:
    raise SystemExit("vcan guest suite reported nothing")
passed += int(v[-1][0]); failed += int(v[-1][1])
print(f"all suites: {passed} passed, {failed} failed")
raise SystemExit(1 if failed else 0)
PY
