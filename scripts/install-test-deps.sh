#!/usr/bin/env bash
# Installs the tools the test suites use, only where missing: Python mcap/jsonschema
# (MCAP checks), cantools (DBC cross-check), qemu + busybox + cpio (the vcan guest),
# rt-tests (cyclictest, for the jitter comparison script), chromium (the report opened in a
# headless browser), Node + the @mcap/core reader in tests/ts (a second MCAP reader).
set -euo pipefail

need_apt=()
command -v qemu-system-x86_64 >/dev/null || need_apt+=(qemu-system-x86)
[ -x /bin/busybox ] || [ -x /usr/bin/busybox ] || need_apt+=(busybox-static)
command -v cpio >/dev/null || need_apt+=(cpio)
command -v cyclictest >/dev/null || need_apt+=(rt-tests)
command -v chromium >/dev/null || need_apt+=(chromium)
command -v node >/dev/null || need_apt+=(nodejs)
command -v npm >/dev/null || need_apt+=(npm)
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

if [ ! -d tests/ts/node_modules/@mcap/core ] || [ ! -d tests/ts/node_modules/@mcap/support ]; then
    echo "installing npm packages in tests/ts: @mcap/core @mcap/support (package-lock.json)"
    (cd tests/ts && npm ci --no-audit --no-fund --loglevel=error)
fi
