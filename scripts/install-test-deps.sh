#!/usr/bin/env bash
# Installs the tools the test suites use, only where missing: Python mcap/jsonschema
# (MCAP checks), cantools (DBC cross-check), qemu + busybox + cpio (the vcan guest),
# rt-tests (cyclictest, for the jitter comparison script).
set -euo pipefail

need_apt=()
command -v qemu-system-x86_64 >/dev/null || need_apt+=(qemu-system-x86)
[ -x /bin/busybox ] || [ -x /usr/bin/busybox ] || need_apt+=(busybox-static)
command -v cpio >/dev/null || need_apt+=(cpio)
command -v cyclictest >/dev/null || need_apt+=(rt-tests)
if [ ${#need_apt[@]} -gt 0 ]; then
    echo "installing apt packages: ${need_apt[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

if ! python3 -c "import mcap, jsonschema, cantools" 2>/dev/null; then
    echo "installing Python packages: mcap jsonschema cantools"
    python3 -m pip install --quiet --disable-pip-version-check -r scripts/requirements-test.txt
fi
