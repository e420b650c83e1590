#!/usr/bin/env bash
# Installs the tools the test suites use, only where missing: Python mcap/jsonschema
# (MCAP checks), cantools (DBC cross-check), iceoryx2 (the Python shm controller),
# qemu + busybox + cpio (the vcan guest), rt-tests (cyclictest, for the jitter comparison
# script), a C compiler (the C header's layout check), slurm-wlm + munge + bc (the
# one-node Slurm cluster the sharded study runs on), chromium (the report opened in a
# headless browser), Node + the @mcap/core reader in tests/ts (a second MCAP reader).
set -euo pipefail

need_apt=()
command -v qemu-system-x86_64 >/dev/null || need_apt+=(qemu-system-x86)
[ -x /bin/busybox ] || [ -x /usr/bin/busybox ] || need_apt+=(busybox-static)
command -v cpio >/dev/null || need_apt+=(cpio)
command -v cyclictest >/dev/null || need_apt+=(rt-tests)
command -v cc >/dev/null || need_apt+=(gcc)
command -v slurmctld >/dev/null || need_apt+=(slurm-wlm)
command -v munged >/dev/null || need_apt+=(munge)
command -v bc >/dev/null || need_apt+=(bc)
command -v chromium >/dev/null || need_apt+=(chromium)
command -v node >/dev/null || need_apt+=(nodejs)
command -v npm >/dev/null || need_apt+=(npm)
if [ ${#need_apt[@]} -gt 0 ]; then
    echo "installing apt packages: ${need_apt[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

# iceoryx2 must be the version of the Rust crate (its shared-memory layout is versioned).
if ! python3 -c "import mcap, jsonschema, cantools, iceoryx2, junitparser, importlib.metadata as m
assert m.version('iceoryx2') == '0.10.0'" 2>/dev/null; then
    echo "installing Python packages: mcap jsonschema cantools iceoryx2 junitparser"
    python3 -m pip install --quiet --disable-pip-version-check -r scripts/requirements-test.txt
fi

if [ ! -d tests/ts/node_modules/@mcap/core ] || [ ! -d tests/ts/node_modules/@mcap/support ] \
    || [ ! -d tests/ts/node_modules/@foxglove/ws-protocol ] || [ ! -d tests/ts/node_modules/ws ]; then
    echo "installing npm packages in tests/ts: @mcap/core @mcap/support @foxglove/ws-protocol ws (package-lock.json)"
    (cd tests/ts && npm ci --no-audit --no-fund --loglevel=error)
fi
