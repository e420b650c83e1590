#!/usr/bin/env bash
# Run test binaries that need SocketCAN/vcan inside a throw-away qemu (TCG)
# guest booting Debian's kernel, or natively with --native. See README.md.
#
# usage: run-suite.sh [OPTIONS] [BIN ...] [-- TEST-ARGS...]
#   BIN / --run BIN     test binary to run in the guest as `BIN --test-threads=1 [TEST-ARGS]`
#   --include PATH      file or directory copied into the guest at the same
#                       absolute path but not run (e.g. target/debug/rt-runner);
#                       ELF files also get their ldd libraries
#   --manifest FILE     lines: `run BIN [ARGS..]` | `include PATH` | `env K=V` | `cwd DIR`
#   --cargo-json FILE   output of `cargo test --no-run --message-format=json`:
#                       runs every test artifact, includes every bin artifact
#   --cargo-match ERE   with --cargo-json: only run test targets whose name matches
#   --cwd DIR           working directory for the following --run/BIN entries (default /tmp)
#   --test-arg ARG      extra libtest argument for every test binary (repeatable)
#   --default-args STR  replaces the default per-binary args "--test-threads=1"
#   --env K=V           environment for the tests (repeatable)
#   --pass-env NAME     pass the host's $NAME through (repeatable)
#   --iface NAME        vcan interface(s) to create (repeatable; default vcan0);
#                       the first is exported as HALFCAR_VCAN_IFACE
#   --timeout SEC       host-side timeout for the whole guest run (default 900)
#   --bin-timeout SEC   guest-side timeout per test binary (default none)
#   --mem MB --smp N    guest size (default: 1024 MB or more for big initramfs, 2 CPUs)
#   --append STR        extra kernel command line
#   --no-pvh            boot the compressed bzImage instead of the PVH vmlinux
#   --strip-debug       strip debug info from the guest copies (faster boot; the
#                       host files are untouched; backtraces lose file:line)
#   --log FILE          where to keep the console log (default .ci/.cache/vcan/last-run.log)
#   --keep              keep the work directory (initramfs tree)
#   --native            run on this host (needs vcan; creates the ifaces if root)
#
# Prints `vcan-guest: N passed, M failed` last and exits 0 only if every test
# binary reported a libtest result with at least one passed test, exited 0, M == 0
# and N > 0 (a binary that passed 0 tests is status=NO-TESTS and counts one failure).
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
CACHE="${VCAN_CACHE:-$ROOT/.ci/.cache/vcan}"

die() { echo "vcan-guest: ERROR: $*" >&2; echo "vcan-guest: 0 passed, 1 failed"; exit 2; }
usage() { sed -n '2,/^set -euo/p' "$0" | sed -e '/^set -euo/d' -e 's/^# \{0,1\}//'; exit "${1:-0}"; }

# ------------------------------------------------------------------ options
RUN_BIN=() RUN_CWD=() RUN_ARGS=() RUN_ENV=()   # parallel arrays; args/env are \x1f-joined
INCLUDES=() ENVS=() IFACES=() TEST_ARGS=()
DEFAULT_ARGS="--test-threads=1"
CUR_CWD=/tmp
TIMEOUT=900 BIN_TIMEOUT="" MEM="" SMP=2 APPEND="" PVH=1 KEEP=0 NATIVE=0 STRIP=0
LOG="$CACHE/last-run.log"
US=$'\x1f'

abspath() { realpath -s -m -- "$1"; }   # absolute, symlinks kept (as cargo spelled it)
add_run() {  # BIN CWD ARGS(\x1f-joined) ENV(\x1f-joined)
  local b; b="$(abspath "$1")"
  [ -f "$b" ] && [ -x "$b" ] || die "not an executable file: $1"
  RUN_BIN+=("$b"); RUN_CWD+=("$2"); RUN_ARGS+=("$3"); RUN_ENV+=("$4")
}
add_include() { [ -e "$1" ] || die "no such file: $1"; INCLUDES+=("$(abspath "$1")"); }

read_manifest() {
  local f="$1" kind rest words cwd=/tmp
  [ -f "$f" ] || die "no such manifest: $f"
  while IFS= read -r line || [ -n "$line" ]; do
    line="${line%%#*}"
    read -r kind rest <<<"$line" || true
    [ -n "$kind" ] || continue
    case "$kind" in
      run)     read -r -a words <<<"$rest"
               add_run "${words[0]}" "$cwd" "$(IFS="$US"; echo "${words[*]:1}")" "" ;;
      include) add_include "$rest" ;;
      env)     ENVS+=("$rest") ;;
      cwd)     cwd="$rest" ;;
      *)       die "manifest $f: unknown line: $line" ;;
    esac
  done <"$f"
}

read_cargo_json() {  # FILE MATCH
  local f="$1" match="$2" exe name isTest manifest kind
  [ -f "$f" ] || die "no such file: $f"
  while IFS= read -r line; do
    case "$line" in *'"reason":"compiler-artifact"'*'"executable":"'*) ;; *) continue ;; esac
    exe="$(sed -n 's/.*"executable":"\([^"]*\)".*/\1/p' <<<"$line")"
    [ -n "$exe" ] || continue
    name="$(sed -n 's/.*"target":{[^}]*"name":"\([^"]*\)".*/\1/p' <<<"$line")"
    kind="$(sed -n 's/.*"target":{"kind":\[\([^]]*\)\].*/\1/p' <<<"$line")"
    isTest="$(sed -n 's/.*"profile":{[^}]*"test":\(true\|false\).*/\1/p' <<<"$line")"
    manifest="$(sed -n 's/.*"manifest_path":"\([^"]*\)".*/\1/p' <<<"$line")"
    if [ "$isTest" = true ]; then
      if [ -z "$match" ] || grep -Eq -- "$match" <<<"$name"; then
        add_run "$exe" "$(dirname "$manifest")" "" "CARGO_MANIFEST_DIR=$(dirname "$manifest")"
      fi
    elif [[ "$kind" == *'"bin"'* ]]; then
      add_include "$exe"
    fi
  done <"$f"
}

CARGO_JSON=() CARGO_MATCH=""
while [ $# -gt 0 ]; do
  case "$1" in
    -h|--help) usage ;;
    --run) add_run "$2" "$CUR_CWD" "" ""; shift 2 ;;
    --include) add_include "$2"; shift 2 ;;
    --manifest) read_manifest "$2"; shift 2 ;;
    --cargo-json) CARGO_JSON+=("$2"); shift 2 ;;
    --cargo-match) CARGO_MATCH="$2"; shift 2 ;;
    --cwd) CUR_CWD="$2"; shift 2 ;;
    --test-arg) TEST_ARGS+=("$2"); shift 2 ;;
    --default-args) DEFAULT_ARGS="$2"; shift 2 ;;
    --env) [[ "$2" == *=* ]] || die "--env wants K=V"; ENVS+=("$2"); shift 2 ;;
    --pass-env) [ -n "${!2+x}" ] && ENVS+=("$2=${!2}"); shift 2 ;;
    --iface) IFACES+=("$2"); shift 2 ;;
    --timeout) TIMEOUT="$2"; shift 2 ;;
    --bin-timeout) BIN_TIMEOUT="$2"; shift 2 ;;
    --mem) MEM="$2"; shift 2 ;;
    --smp) SMP="$2"; shift 2 ;;
    --append) APPEND="$2"; shift 2 ;;
    --no-pvh) PVH=0; shift ;;
    --strip-debug) STRIP=1; shift ;;
    --log) LOG="$2"; shift 2 ;;
    --keep) KEEP=1; shift ;;
    --native) NATIVE=1; shift ;;
    --) shift; TEST_ARGS+=("$@"); break ;;
    -*) echo "unknown option $1" >&2; usage 2 ;;
    *) add_run "$1" "$CUR_CWD" "" ""; shift ;;
  esac
done
for f in "${CARGO_JSON[@]}"; do read_cargo_json "$f" "$CARGO_MATCH"; done
[ "${#IFACES[@]}" -gt 0 ] || IFACES=(vcan0)
NRUN=${#RUN_BIN[@]}
[ "$NRUN" -gt 0 ] || echo "vcan-guest: WARNING: no test binary to run (this run will fail)" >&2

# ------------------------------------------------------------- suite.env
sq() { local s=${1//\'/\'\\\'\'}; printf "'%s'" "$s"; }   # POSIX-sh single quoting
write_suite_env() {  # OUT TMPDIR
  local out="$1" i e a
  {
    echo "# generated by run-suite.sh"
    echo "export HALFCAR_VCAN_IFACE=$(sq "${IFACES[0]}")"
    echo "export RUST_BACKTRACE=1"
    if [ "$NATIVE" = 1 ]; then echo "export VCAN_NATIVE=1"; else echo "export VCAN_GUEST=1"; fi
    for e in "${ENVS[@]}"; do echo "export $(sq "$e")"; done
    echo "VCAN_TMP=$(sq "$2")"
    echo "VCAN_IFACES=$(sq "${IFACES[*]}")"
    echo "VCAN_MODULES=$(sq "${VCAN_MODULES:-}")"
    echo "VCAN_BIN_TIMEOUT=$(sq "$BIN_TIMEOUT")"
    echo "VCAN_NRUN=$NRUN"
    echo "vcan_suite() {"
    echo "  :"
    for ((i = 0; i < NRUN; i++)); do
      printf '  vcan_run %d %s %s' "$((i + 1))" "$(sq "${RUN_BIN[$i]}")" "$(sq "${RUN_CWD[$i]}")"
      if [ -n "${RUN_ENV[$i]}" ]; then
        printf ' env'
        IFS="$US" read -r -a a <<<"${RUN_ENV[$i]}"
        for e in "${a[@]}"; do printf ' %s' "$(sq "$e")"; done
      fi
      printf ' %s' "$(sq "${RUN_BIN[$i]}")"
      read -r -a a <<<"$DEFAULT_ARGS"
      for e in "${a[@]}"; do printf ' %s' "$(sq "$e")"; done
      if [ -n "${RUN_ARGS[$i]}" ]; then
        IFS="$US" read -r -a a <<<"${RUN_ARGS[$i]}"
        for e in "${a[@]}"; do printf ' %s' "$(sq "$e")"; done
      fi
      for e in "${TEST_ARGS[@]}"; do printf ' %s' "$(sq "$e")"; done
      echo
    done
    echo "}"
  } >"$out"
}

# ------------------------------------------------------------ verdict
verdict() {  # LOG EXTRA_REASON
  local log="$1" reason="${2:-}" i line st p f np=0 nf=0 bad=0 done_line
  for ((i = 1; i <= NRUN; i++)); do
    line="$(grep -a -o "GUEST-RESULT\[$i\]: .*" "$log" | tail -n 1 || true)"
    if [ -z "$line" ]; then
      echo "vcan-guest[$i]: NO-REPORT ${RUN_BIN[$((i - 1))]}"
      nf=$((nf + 1)); bad=1; continue
    fi
    st="$(sed -n 's/.*status=\([^ ]*\).*/\1/p' <<<"$line")"
    p="$(sed -n 's/.* passed=\([0-9]*\).*/\1/p' <<<"$line")"
    f="$(sed -n 's/.* failed=\([0-9]*\).*/\1/p' <<<"$line")"
    np=$((np + ${p:-0})); nf=$((nf + ${f:-0}))
    if [ "$st" = ok ] && [ "${p:-0}" -eq 0 ]; then
      # exit 0 and "0 failed", but nothing ran: a filter matched no test, or the binary lost
      # its tests. Not a pass.
      st=NO-TESTS
      line="${line/status=ok/status=NO-TESTS}"
    fi
    if [ "$st" != ok ]; then
      bad=1
      [ "${f:-0}" -gt 0 ] || nf=$((nf + 1))   # crashed/no libtest line: count one failure
    fi
    echo "vcan-guest[$i]: ${line#*: }"
  done
  done_line="$(grep -a -o 'GUEST-DONE: .*' "$log" | tail -n 1 || true)"
  if [ -z "$done_line" ]; then
    echo "vcan-guest: ERROR: the guest did not finish the suite (no GUEST-DONE line)${reason:+: $reason}"
    bad=1
    [ "$nf" -gt 0 ] || nf=1
  elif [ -n "$reason" ]; then
    echo "vcan-guest: ERROR: $reason"; bad=1
  fi
  if [ "$NRUN" -eq 0 ]; then
    echo "vcan-guest: ERROR: no test binary was run"; bad=1
  elif [ "$np" -eq 0 ]; then
    echo "vcan-guest: ERROR: no test passed (0 tests ran?)"; bad=1
  fi
  [ "$nf" -eq 0 ] || bad=1
  # a failing verdict never prints "0 failed": count the harness failure
  if [ "$bad" != 0 ] && [ "$nf" -eq 0 ]; then nf=1; fi
  echo "vcan-guest: $np passed, $nf failed"
  return "$bad"
}

mkdir -p "$(dirname "$LOG")"
WORK="$(mktemp -d "${TMPDIR:-/tmp}/vcan-suite.XXXXXX")"
cleanup() { if [ "$KEEP" = 1 ]; then echo "vcan-guest: kept $WORK" >&2; else rm -rf "$WORK"; fi; }
trap cleanup EXIT

# ------------------------------------------------------------ native mode
if [ "$NATIVE" = 1 ]; then
  for i in "${IFACES[@]}"; do
    if ! ip link show dev "$i" >/dev/null 2>&1; then
      echo "vcan-guest: creating $i on the host" >&2
      { modprobe vcan 2>/dev/null || true; } &&
      ip link add dev "$i" type vcan && ip link set up "$i" ||
        die "no interface $i and cannot create it (needs root + the vcan module)"
    fi
  done
  VCAN_MODULES=""
  mkdir -p "$WORK/tmp"
  write_suite_env "$WORK/suite.env" "$WORK/tmp"
  start=$(date +%s.%N)
  set +e
  sh -c '. "$1"; . "$2"; vcan_main' sh "$WORK/suite.env" "$HERE/guest/runner.sh" 2>&1 | tee "$LOG"
  set -e
  echo "vcan-guest: native run took $(awk "BEGIN{printf \"%.1f\", $(date +%s.%N) - $start}")s"
  verdict "$LOG" "" && exit 0 || exit 1
fi

# ------------------------------------------------------------- guest mode
"$HERE/prepare.sh" >&2 || die "prepare.sh failed"
# shellcheck disable=SC1091
. "$CACHE/kernel.env"
KERNEL="$VCAN_KERNEL"
if [ "$PVH" = 1 ] && [ -n "${VCAN_KERNEL_PVH:-}" ] && [ -f "$VCAN_KERNEL_PVH" ]; then
  KERNEL="$VCAN_KERNEL_PVH"
fi

R="$WORK/root"
mkdir -p "$R/bin" "$R/vcan/modules"
cp /bin/busybox "$R/bin/busybox"
cp "$HERE/guest/init" "$R/init" && chmod 755 "$R/init"
cp "$HERE/guest/runner.sh" "$R/vcan/runner.sh"
for m in $VCAN_MODULES; do cp "$VCAN_MODULES_DIR/$m.ko" "$R/vcan/modules/"; done
write_suite_env "$R/vcan/suite.env" /run/vcan

is_elf() { [ -f "$1" ] && [ "$(head -c4 "$1" 2>/dev/null)" = $'\x7fELF' ]; }
declare -A copied=()
copy_in() {  # host path -> same path in the guest (content dereferenced)
  local p="$1"
  [ -n "${copied[$p]:-}" ] && return 0
  copied[$p]=1
  mkdir -p "$R$(dirname "$p")"
  if [ -d "$p" ]; then cp -rL --no-preserve=ownership "$p" "$R$(dirname "$p")/"
  else cp -L --preserve=mode "$p" "$R$p"; fi
}
copy_libs() {  # ldd of an ELF -> copy each library (and the loader) at its path
  local f="$1" out lib
  out="$(ldd "$f" 2>&1)" || return 0   # static / not dynamic
  if grep -q 'not found' <<<"$out"; then die "ldd $f: $(grep 'not found' <<<"$out" | head -n1)"; fi
  while read -r lib; do
    [ -n "$lib" ] && copy_in "$lib"
  done < <(sed -n -e 's/.*=> \(\/[^ ]*\) (0x.*/\1/p' -e 's/^[[:space:]]*\(\/[^ ]*\) (0x.*/\1/p' <<<"$out")
}
for b in "${RUN_BIN[@]}" "${INCLUDES[@]}"; do
  copy_in "$b"
  if is_elf "$b"; then
    copy_libs "$b"
    # smaller initramfs = faster TCG boot; symbols stay, file:line goes
    if [ "$STRIP" = 1 ]; then objcopy --strip-debug "$R$b" 2>/dev/null || true; fi
  fi
done
# the CWDs exist in the guest even if nothing was included there
for c in "${RUN_CWD[@]}"; do mkdir -p "$R$c"; done

size_mb=$(du -sm "$R" | cut -f1)
case "${VCAN_INITRD_COMPRESS:-gzip}" in
  none) ( cd "$R" && find . -print0 | cpio --null -o -H newc --quiet -R 0:0 ) >"$WORK/initrd.gz" ;;
  *)    ( cd "$R" && find . -print0 | cpio --null -o -H newc --quiet -R 0:0 ) | gzip -1 >"$WORK/initrd.gz" ;;
esac
if [ -z "$MEM" ]; then
  MEM=$((512 + 3 * size_mb)); [ "$MEM" -ge 1024 ] || MEM=1024
fi
echo "vcan-guest: initramfs ${size_mb} MB ($(du -m "$WORK/initrd.gz" | cut -f1) MB gz), ${NRUN} test binaries, guest ${MEM} MB / ${SMP} CPUs, kernel $(basename "$KERNEL")" >&2

start=$(date +%s.%N)
set +e
timeout -k 10 "$TIMEOUT" qemu-system-x86_64 \
  -accel tcg -cpu max -m "$MEM" -smp "$SMP" \
  -nographic -no-reboot -nic none \
  -kernel "$KERNEL" -initrd "$WORK/initrd.gz" \
  -append "console=ttyS0 quiet panic=-1 $APPEND" </dev/null 2>&1 \
  | sed -u -e 's/\r$//' -e 's/\x1b\[[0-9;?]*[A-Za-z]//g' -e 's/\x1bc//g' | tee "$LOG"
rcs=("${PIPESTATUS[@]}")
set -e
elapsed=$(awk "BEGIN{printf \"%.1f\", $(date +%s.%N) - $start}")
reason=""
case "${rcs[0]}" in
  0) ;;
  124|137) reason="host timeout after ${TIMEOUT}s" ;;
  *) reason="qemu exited with status ${rcs[0]}" ;;
esac
echo "vcan-guest: qemu ran ${elapsed}s (log: $LOG)"
verdict "$LOG" "$reason" && exit 0 || exit 1
