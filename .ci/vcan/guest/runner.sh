# Test runner shared by the guest /init (busybox sh) and --native mode (sh).
# Expects, from the sourced suite.env: VCAN_TMP (scratch dir), optional
# VCAN_BIN_TIMEOUT (seconds, per binary), VCAN_NRUN and a function vcan_suite
# that calls `vcan_run IDX NAME CWD CMD [ARGS...]` once per test binary.
#
# Output protocol (parsed by run-suite.sh; one line each):
#   GUEST-RUN[i]: CMD ...
#   GUEST-RESULT[i]: status=ok|FAILED|NO-RESULT exit=RC passed=N failed=M time=S bin=NAME
#   GUEST-SUMMARY: N passed, M failed
#   GUEST-DONE: ran=K ok=J

vcan_uptime() { cut -d' ' -f1 /proc/uptime; }

VCAN_TOTAL_PASSED=0
VCAN_TOTAL_FAILED=0
VCAN_RAN=0
VCAN_OK=0

vcan_run() {
  _idx=$1; _name=$2; _cwd=$3; shift 3
  _out="$VCAN_TMP/out.$_idx"
  _rcf="$VCAN_TMP/rc.$_idx"
  rm -f "$_out" "$_rcf"
  echo "GUEST-RUN[$_idx]: $*"
  _t0=$(vcan_uptime)
  _tmo=""
  if [ -n "${VCAN_BIN_TIMEOUT:-}" ]; then _tmo="timeout -s KILL $VCAN_BIN_TIMEOUT"; fi
  {
    (mkdir -p "$_cwd" 2>/dev/null; cd "$_cwd" || cd /; exec $_tmo "$@" </dev/null)
    echo $? >"$_rcf"
  } 2>&1 | tee "$_out"
  _t1=$(vcan_uptime)
  _rc=$(cat "$_rcf" 2>/dev/null || echo 255)
  _line=$(grep -a '^test result: ' "$_out" | tail -n 1)
  _p=0; _f=0
  if [ -n "$_line" ]; then
    _p=$(echo "$_line" | sed -n 's/.* \([0-9][0-9]*\) passed;.*/\1/p')
    _f=$(echo "$_line" | sed -n 's/.* \([0-9][0-9]*\) failed;.*/\1/p')
    _p=${_p:-0}; _f=${_f:-0}
    if [ "$_rc" = 0 ] && [ "$_f" = 0 ]; then _st=ok; else _st=FAILED; fi
  else
    _st=NO-RESULT
  fi
  VCAN_RAN=$((VCAN_RAN + 1))
  [ "$_st" = ok ] && VCAN_OK=$((VCAN_OK + 1))
  VCAN_TOTAL_PASSED=$((VCAN_TOTAL_PASSED + _p))
  VCAN_TOTAL_FAILED=$((VCAN_TOTAL_FAILED + _f))
  # crashed / timed out / no libtest line / non-zero exit with 0 failed: count one
  if [ "$_st" != ok ] && [ "$_f" = 0 ]; then VCAN_TOTAL_FAILED=$((VCAN_TOTAL_FAILED + 1)); fi
  _dt=$(awk "BEGIN { printf \"%.2f\", $_t1 - $_t0 }")
  echo "GUEST-RESULT[$_idx]: status=$_st exit=$_rc passed=$_p failed=$_f time=${_dt}s bin=$_name"
}

vcan_main() {
  _s0=$(vcan_uptime)
  vcan_suite
  _s1=$(vcan_uptime)
  echo "GUEST-SUMMARY: $VCAN_TOTAL_PASSED passed, $VCAN_TOTAL_FAILED failed"
  echo "GUEST-DONE: ran=$VCAN_RAN ok=$VCAN_OK suite_time=$(awk "BEGIN { printf \"%.2f\", $_s1 - $_s0 }")s uptime=$(vcan_uptime)s"
}
