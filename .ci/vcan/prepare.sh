#!/usr/bin/env bash
# Prepare the host for the vcan qemu guest harness (idempotent, cacheable).
#
#  * apt-get installs qemu-system-x86, busybox-static, cpio, xz-utils, gzip
#    (only what is missing; `apt-get update` runs at most once per call).
#  * downloads the Debian kernel package that linux-image-amd64 depends on into
#    $VCAN_CACHE (default <repo>/.ci/.cache/vcan), keeps the .deb, vmlinuz and
#    the (decompressed) CAN modules, and writes $VCAN_CACHE/kernel.env.
#
# Once the cache holds a kernel, no network is needed (VCAN_REFRESH_KERNEL=1
# re-resolves linux-image-amd64 and fetches a newer kernel if there is one).
# VCAN_EXTRA_MODULES="can-bcm can-gw" adds modules (deps resolved automatically).
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
CACHE="${VCAN_CACHE:-$ROOT/.ci/.cache/vcan}"
# Modules to load; dependencies are resolved from each module's .modinfo
# "depends=" field and loaded first.
# shellcheck disable=SC2206
WANT_MODULES=(can can-raw can-dev vcan ${VCAN_EXTRA_MODULES:-})

log() { echo "vcan-prepare: $*" >&2; }

SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi

apt_updated=0
apt_update_once() {
  if [ "$apt_updated" = 0 ]; then
    log "apt-get update"
    $SUDO apt-get update -qq
    apt_updated=1
  fi
}

# ---------------------------------------------------------------- host tools
need_pkgs=()
command -v qemu-system-x86_64 >/dev/null 2>&1 || need_pkgs+=(qemu-system-x86)
dpkg-query -W -f='${Status}' busybox-static 2>/dev/null | grep -q 'ok installed' \
  || need_pkgs+=(busybox-static)
command -v cpio >/dev/null 2>&1 || need_pkgs+=(cpio)
command -v xz >/dev/null 2>&1 || need_pkgs+=(xz-utils)
command -v gzip >/dev/null 2>&1 || need_pkgs+=(gzip)
if [ "${#need_pkgs[@]}" -gt 0 ]; then
  apt_update_once
  log "apt-get install ${need_pkgs[*]}"
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
    "${need_pkgs[@]}" >/dev/null
fi

# ------------------------------------------------------------------- kernel
mkdir -p "$CACHE"
if [ -f "$CACHE/kernel.env" ] && [ -z "${VCAN_REFRESH_KERNEL:-}" ]; then
  # shellcheck disable=SC1091
  . "$CACHE/kernel.env"
  if [ -f "${VCAN_KERNEL:-/nonexistent}" ] && [ -d "${VCAN_MODULES_DIR:-/nonexistent}" ] \
     && [ "${VCAN_WANTED:-}" = "${WANT_MODULES[*]}" ]; then
    log "cached kernel $VCAN_KERNEL_PKG (modules: $VCAN_MODULES)"
    exit 0
  fi
fi

resolve_pkg() {
  apt-cache depends linux-image-amd64 2>/dev/null \
    | sed -n 's/^ *Depends: \(linux-image-[0-9][^ ]*\)$/\1/p' | head -n1
}
pkg=""
if [ -z "${VCAN_REFRESH_KERNEL:-}" ] && [ -n "${VCAN_KERNEL_PKG:-}" ] \
   && ls "$CACHE/kernel/$VCAN_KERNEL_PKG"/*.deb >/dev/null 2>&1; then
  pkg="$VCAN_KERNEL_PKG"          # only the module list changed: reuse the .deb
fi
if [ -z "$pkg" ]; then
  pkg="$(resolve_pkg || true)"
  if [ -z "$pkg" ] || ! apt-cache show "$pkg" >/dev/null 2>&1; then
    apt_update_once
    pkg="$(resolve_pkg || true)"
  fi
fi
[ -n "$pkg" ] || { log "cannot resolve the kernel package behind linux-image-amd64"; exit 1; }

kdir="$CACHE/kernel/$pkg"
mkdir -p "$kdir"
if ! ls "$kdir"/*.deb >/dev/null 2>&1; then
  log "downloading $pkg"
  dl="$(mktemp -d "$kdir/dl.XXXXXX")"
  chmod 777 "$dl"   # lets apt's _apt sandbox user write there
  (cd "$dl" && apt-get download -qq "$pkg") \
    || { apt_update_once; (cd "$dl" && apt-get download -qq "$pkg"); }
  mv "$dl"/*.deb "$kdir/" && rmdir "$dl"
fi
deb="$(ls "$kdir"/*.deb | head -n1)"

log "extracting $(basename "$deb")"
x="$(mktemp -d "$kdir/x.XXXXXX")"
trap 'rm -rf "$x"' EXIT
dpkg-deb -x "$deb" "$x"
vmlinuz="$(ls "$x"/boot/vmlinuz-* | head -n1)"
kver="${vmlinuz##*/vmlinuz-}"
kmods="$x/lib/modules/$kver"
[ -d "$kmods" ] || kmods="$x/usr/lib/modules/$kver"
[ -d "$kmods" ] || { log "no modules dir for $kver"; exit 1; }
cp "$vmlinuz" "$kdir/vmlinuz-$kver"

# Under TCG, decompressing the bzImage takes ~7 s. If the kernel supports PVH
# boot (CONFIG_PVH=y), extract the uncompressed ELF vmlinux: qemu boots it
# directly (-kernel vmlinux), ~4 s in total instead of ~12 s.
pvh=""
if grep -qx 'CONFIG_PVH=y' "$x/boot/config-$kver" 2>/dev/null; then
  for fmt in xz zstd gzip; do
    case $fmt in
      xz)   magic=$'\xfd7zXZ\x00'; dec=(xz -dc) ;;
      zstd) magic=$'\x28\xb5\x2f\xfd'; dec=(zstd -qdc) ;;
      gzip) magic=$'\x1f\x8b\x08'; dec=(gzip -dc) ;;
    esac
    command -v "${dec[0]}" >/dev/null 2>&1 || continue
    off="$(LC_ALL=C grep -abo "$magic" "$vmlinuz" 2>/dev/null | head -n1 | cut -d: -f1 || true)"
    [ -n "$off" ] || continue
    tail -c +"$((off + 1))" "$vmlinuz" | "${dec[@]}" >"$kdir/vmlinux.tmp" 2>/dev/null || true
    if [ "$(head -c4 "$kdir/vmlinux.tmp" 2>/dev/null)" = $'\x7fELF' ]; then
      mv "$kdir/vmlinux.tmp" "$kdir/vmlinux-$kver"
      pvh="$kdir/vmlinux-$kver"
      break
    fi
  done
  rm -f "$kdir/vmlinux.tmp"
fi

# Collect the wanted modules (+ their dependencies), decompressed, into
# $kdir/canmods, and record the insmod order (dependencies first).
out="$kdir/canmods"
rm -rf "$out" && mkdir -p "$out"
order=()
declare -A seen=()
find_mod() {  # name -> path of .ko / .ko.xz / .ko.zst ('-' and '_' are equal)
  local n1="$1" n2="${1//-/_}" n3="${1//_/-}"
  find "$kmods/kernel" \( -name "$n1.ko*" -o -name "$n2.ko*" -o -name "$n3.ko*" \) | head -n1
}
add_mod() {
  local name="$1" path dep
  [ -n "${seen[$name]:-}" ] && return 0
  seen[$name]=1
  path="$(find_mod "$name")"
  [ -n "$path" ] || { log "module $name not found in $kmods"; exit 1; }
  case "$path" in
    *.ko) cp "$path" "$out/$name.ko" ;;
    *.ko.xz) xz -dc "$path" >"$out/$name.ko" ;;
    *.ko.zst) zstd -qdc "$path" >"$out/$name.ko" ;;
    *.ko.gz) gzip -dc "$path" >"$out/$name.ko" ;;
    *) log "unknown module format $path"; exit 1 ;;
  esac
  for dep in $(tr '\0' '\n' <"$out/$name.ko" | sed -n 's/^depends=//p' | tr ',' ' '); do
    add_mod "$dep"
  done
  order+=("$name")
}
for m in "${WANT_MODULES[@]}"; do add_mod "$m"; done

cat >"$CACHE/kernel.env.tmp" <<EOF
VCAN_KERNEL_PKG='$pkg'
VCAN_KERNEL_VERSION='$kver'
VCAN_KERNEL='$kdir/vmlinuz-$kver'
VCAN_KERNEL_PVH='$pvh'
VCAN_MODULES_DIR='$out'
VCAN_MODULES='${order[*]}'
VCAN_WANTED='${WANT_MODULES[*]}'
EOF
mv "$CACHE/kernel.env.tmp" "$CACHE/kernel.env"
log "kernel $pkg ready (pvh vmlinux: ${pvh:-no}); modules (load order): ${order[*]}"
