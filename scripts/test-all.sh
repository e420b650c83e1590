#!/usr/bin/env bash
# Runs every test: the host suite (cargo test --workspace, including the Python mcap and
# cantools cross-checks), the Python self-tests (tests/python/test_*.py), a 60 s host soak
# (scripts/soak.sh 60, on the host suite's dev-profile rt-runner) and the SocketCAN suite
# inside a qemu guest with real vcan. Installs what it needs on a fresh Debian machine
# (as root); idempotent.
#
# Every suite runs even when an earlier one fails. The closing line then checks the logs
# against tests/manifest.toml: it fails when a test binary or Python suite listed there did
# not report, reported fewer passed tests than its minimum, or failed anything, and when one
# reported that the manifest does not list (add it there, with its count, in the commit that
# adds it; the manifest's header says how).
#
# usage: scripts/test-all.sh [--summary]
#   --summary   run nothing: re-check the logs of the last run (target/*-tests.log)
set -euo pipefail
cd "$(dirname "$0")/.."

if [ "${1:-}" != --summary ]; then
  bash scripts/install-test-deps.sh
  mkdir -p target
  set +e

  echo "== host suite: cargo test --workspace"
  cargo test --workspace --all-targets --no-fail-fast 2>&1 | tee target/host-tests.log
  host_rc=${PIPESTATUS[0]}
  cargo test --workspace --doc --no-fail-fast 2>&1 | tee -a target/host-tests.log
  doc_rc=${PIPESTATUS[0]}

  echo "== Python: the MCAP checker catches broken files"
  py_rc=0
  : >target/python-tests.log
  for suite in tests/python/test_*.py; do
    echo "== python suite: $suite" | tee -a target/python-tests.log
    python3 "$suite" 2>&1 | tee -a target/python-tests.log
    rc=${PIPESTATUS[0]}
    echo "== python suite exit: $suite $rc" >>target/python-tests.log
    [ "$rc" = 0 ] || py_rc=$rc
  done

  echo "== soak: 60 s in-process run on the host (scripts/soak.sh)"
  soak_bin="${CARGO_TARGET_DIR:-target}/debug/rt-runner"
  echo "== soak: scripts/soak.sh 60" >target/soak.log
  RT_RUNNER="$soak_bin" bash scripts/soak.sh 60 2>&1 | tee -a target/soak.log
  soak_rc=${PIPESTATUS[0]}
  echo "== soak exit: scripts/soak.sh 60 $soak_rc" >>target/soak.log

  echo "== Slurm: a 4-shard study on a real one-node cluster (scripts/slurm/test-local-cluster.sh)"
  echo "== soak: scripts/slurm/test-local-cluster.sh" >>target/soak.log
  bash scripts/slurm/test-local-cluster.sh bench-configs/studies/mass-speed.toml "$soak_bin" 2>&1 \
    | tee -a target/soak.log
  slurm_rc=${PIPESTATUS[0]}
  echo "== soak exit: scripts/slurm/test-local-cluster.sh $slurm_rc" >>target/soak.log

  echo "== SocketCAN suite in a qemu guest (vcan)"
  bash .ci/vcan-suite.sh 2>&1 | tee target/vcan-tests.log
  vcan_rc=${PIPESTATUS[0]}

  set -e
  printf 'host %s\ndoc %s\npython %s\nsoak %s\nslurm %s\nvcan %s\n' \
    "$host_rc" "$doc_rc" "$py_rc" "$soak_rc" "$slurm_rc" "$vcan_rc" >target/suite-exit-codes
fi

# One closing line over every suite, checked against the manifest.
python3 - tests/manifest.toml <<'PY'
import os
import re
import sys

try:
    import tomllib
except ImportError:  # Python < 3.11
    raise SystemExit("test-all: the manifest check needs Python 3.11 or later (tomllib)")

MANIFEST = sys.argv[1]
HASH = re.compile(r"-[0-9a-f]{16}$")
RESULT = re.compile(r"test result: (\w+)\. (\d+) passed; (\d+) failed; (\d+) ignored")
problems = []


def read(path):
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.read()
    except FileNotFoundError:
        problems.append(f"{path}: no log (the suite did not run)")
        return ""


def add(found, name, suite):
    if name in found:
        problems.append(f"{suite}: two binaries are both called {name!r}; rename one")
    found[name] = {"passed": 0, "failed": 0, "ignored": 0, "status": "NO-RESULT"}
    return found[name]


def host_binaries(text):
    """cargo test: each binary starts with a `Running SRC (PATH)` or `Doc-tests CRATE` line.
    A libtest binary ends with its `test result:` line; a criterion bench (run once per
    benchmark in test mode) prints `Success` per benchmark, and a bench with its own harness
    prints no count at all, so only its exit status counts. cargo reports a binary that
    failed with `error: test failed` / `error: bench failed` right after its output."""
    found, cur, last = {}, None, None
    for line in text.splitlines():
        m = re.match(r"\s*Running (?:unittests )?(\S+) \((.+)\)\s*$", line)
        if m:
            src, path = m.groups()
            cur = last = add(found, f"{HASH.sub('', os.path.basename(path))} {src}", "host")
            if src.startswith("benches/"):
                cur["status"] = "ok"
            continue
        m = re.match(r"\s*Doc-tests (\S+)\s*$", line)
        if m:
            cur = last = add(found, f"doc {m.group(1)}", "host")
            continue
        if re.match(r"error: (test|bench) failed, to rerun pass", line) and last is not None:
            last["status"] = "FAILED"
            cur = None
            continue
        if cur is None:
            continue
        m = RESULT.search(line)
        if m:
            cur.update(status="ok" if m.group(1) == "ok" else "FAILED", passed=int(m.group(2)),
                       failed=int(m.group(3)), ignored=int(m.group(4)))
            cur = None
        elif line.strip() == "Success":
            cur["passed"] += 1
    return found


def python_suites(text):
    """unittest: `Ran N tests in …`, then `OK` (or `OK (skipped=K)`) or `FAILED (…)`."""
    found, cur = {}, None
    for line in text.splitlines():
        m = re.match(r"== python suite: (\S+)$", line)
        if m:
            cur = add(found, m.group(1), "python")
            cur["ran"] = None
            continue
        if cur is None:
            continue
        m = re.match(r"== python suite exit: \S+ (\d+)$", line)
        if m:
            if m.group(1) != "0" and cur["status"] == "ok":
                cur["status"] = f"exit {m.group(1)}"
            cur = None
            continue
        m = re.match(r"Ran (\d+) tests? in ", line)
        if m:
            cur["ran"] = int(m.group(1))
            continue
        m = re.match(r"OK(?: \((?:skipped=(\d+))?.*\))?$", line)
        if m and cur["ran"] is not None:
            skipped = int(m.group(1) or 0)
            cur.update(status="ok", passed=cur["ran"] - skipped, ignored=skipped)
            continue
        m = re.match(r"FAILED \((.*)\)$", line)
        if m and cur["ran"] is not None:
            bad = sum(int(n) for n in re.findall(r"(?:failures|errors)=(\d+)", m.group(1)))
            cur.update(status="FAILED", failed=bad, passed=cur["ran"] - bad)
    return found


def soak_runs(text):
    """Scripted checks (scripts/soak.sh, scripts/slurm/test-local-cluster.sh): `== soak:
    COMMAND`, the script's output, `== soak exit: COMMAND RC`. A run counts as one passed
    test when it printed its PASS line (`soak: PASS`, `slurm-test: PASS: …`) and exited 0."""
    found, cur = {}, None
    for line in text.splitlines():
        m = re.match(r"== soak: (.+)$", line)
        if m:
            cur = add(found, m.group(1), "soak")
            continue
        if cur is None:
            continue
        if line.strip() == "soak: PASS" or line.startswith("slurm-test: PASS"):
            cur["pass_line"] = True
            continue
        m = re.match(r"== soak exit: .* (\d+)$", line)
        if m:
            if m.group(1) == "0" and cur.get("pass_line"):
                cur.update(status="ok", passed=1)
            else:
                cur.update(status=f"exit {m.group(1)}", failed=1)
            cur = None
    return found


def guest_binaries(text):
    """run-suite.sh's verdict: one `vcan-guest[i]: status=… passed=N failed=M … bin=PATH`
    line per binary."""
    found = {}
    for m in re.finditer(r"^vcan-guest\[\d+\]: status=(\S+) .*?passed=(\d+) failed=(\d+) "
                         r".*?bin=(\S+)\s*$", text, re.M):
        st, p, f, path = m.groups()
        b = add(found, HASH.sub("", os.path.basename(path)), "guest")
        b.update(status=st, passed=int(p), failed=int(f))
    if not re.search(r"^vcan-guest: \d+ passed, \d+ failed", text, re.M):
        problems.append("guest: no closing `vcan-guest: N passed, M failed` line")
    return found


with open(MANIFEST, "rb") as f:
    manifest = tomllib.load(f)
suites = {
    "host": host_binaries(read("target/host-tests.log")),
    "python": python_suites(read("target/python-tests.log")),
    "soak": soak_runs(read("target/soak.log")),
    "guest": guest_binaries(read("target/vcan-tests.log")),
}
try:
    with open("target/suite-exit-codes") as f:
        for line in f:
            what, rc = line.split()
            if rc != "0":
                problems.append(f"{what} suite exited with status {rc}")
except FileNotFoundError:
    problems.append("target/suite-exit-codes: missing (the suites did not run)")

passed = failed = ignored = 0
for suite, found in suites.items():
    expected = manifest.get(suite, {})
    for name, minimum in expected.items():
        b = found.get(name)
        if b is None:
            problems.append(f"{suite}: {name!r} did not report (expected at least {minimum} tests)")
            continue
        if b["passed"] < minimum:
            problems.append(f"{suite}: {name!r} passed {b['passed']} tests, the manifest wants "
                            f"at least {minimum}")
    for name, b in sorted(found.items()):
        passed += b["passed"]
        failed += b["failed"]
        ignored += b["ignored"]
        if b["status"] != "ok" or b["failed"]:
            problems.append(f"{suite}: {name!r} status={b['status']} passed={b['passed']} "
                            f"failed={b['failed']}")
        if b["ignored"]:
            problems.append(f"{suite}: {name!r} ignored or skipped {b['ignored']} tests")
        if name not in expected:
            problems.append(f"{suite}: {name!r} ({b['passed']} passed) is not in {MANIFEST}: "
                            f"add it with its test count")

counts = ", ".join(f"{len(v)} {k}" for k, v in suites.items())
for p in problems:
    print(f"test-all: FAIL: {p}")
verdict = "FAILED" if problems or failed else "OK"
print(f"all suites: {passed} passed, {failed} failed, {ignored} ignored ({counts}); "
      f"{len(problems)} problems against {MANIFEST}: {verdict}")
raise SystemExit(0 if verdict == "OK" else 1)
PY
