#!/usr/bin/env python3
"""`rt-runner test` JUnit read by a consumer nobody here wrote: the PyPI `junitparser`.

A two-step plan runs in process: a 3 s run of the paper's 40 km/h pothole with one
criterion that holds and one tightened past what the run achieves, then a confirm step
that is never reached. junitparser must see one suite per step, one case per criterion
(plus `no fault` for the run), the failure with the measured value and the bound that
plan.json reports, and the second step's case skipped.

RT_RUNNER names the binary; by default the host suite's debug build. A missing binary is
a failure, never a skip.
"""

import json
import os
import re
import shutil
import subprocess
import tempfile
import unittest

from junitparser import Failure, JUnitXml, Skipped  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))


def rt_runner():
    exe = os.environ.get("RT_RUNNER")
    if exe:
        return exe
    target = os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target"))
    for profile in ("debug", "release"):
        exe = os.path.join(target, profile, "rt-runner")
        if os.path.exists(exe):
            return exe
    raise AssertionError(f"no rt-runner binary under {target}/{{debug,release}}: build it "
                         "(cargo build -p rt-runner) or set RT_RUNNER")


PLAN = """
[plan]
name = "junit-check"
description = "one criterion tightened past the run"

[[step]]
name = "pothole"
kind = "run"
base = {base}
overrides = {{ "run.duration_s" = 3.0, "controller.error_signal" = "absolute" }}
criteria = [
    "trips == []",
    "rms_acc_mps2 <= 0.01 * passive.rms_acc_mps2",
]

[[step]]
name = "operator"
kind = "confirm"
message = "never reached"
"""


class PlanJunit(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.dir = tempfile.mkdtemp(prefix="halfcar-plan-junit-")
        plan = os.path.join(cls.dir, "plan.toml")
        base = os.path.join(ROOT, "bench-configs", "paper-40kmh.toml")
        with open(plan, "w") as f:
            f.write(PLAN.format(base=json.dumps(base)))
        cls.out = os.path.join(cls.dir, "out")
        cls.proc = subprocess.run([rt_runner(), "test", plan, "--out", cls.out, "--yes"],
                                  stdin=subprocess.DEVNULL, capture_output=True, text=True,
                                  timeout=120)
        with open(os.path.join(cls.out, "plan.json")) as f:
            cls.plan = json.load(f)
        cls.xml = JUnitXml.fromfile(os.path.join(cls.out, "junit.xml"))

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.dir, ignore_errors=True)

    def test_exit_code_is_1_for_a_failed_criterion(self):
        self.assertEqual(self.proc.returncode, 1, self.proc.stderr)

    def test_one_suite_per_step_one_case_per_criterion(self):
        suites = {s.name: s for s in self.xml}
        self.assertEqual(sorted(suites), ["01-pothole", "02-operator"])
        names = [c.name for c in suites["01-pothole"]]
        self.assertEqual(names, ["no fault", "trips == []",
                                 "rms_acc_mps2 <= 0.01 * passive.rms_acc_mps2"])
        self.assertEqual(self.xml.tests, 4)
        self.assertEqual(self.xml.failures, 1)

    def test_the_failure_carries_the_measured_value_and_the_bound(self):
        suite = next(s for s in self.xml if s.name == "01-pothole")
        cases = {c.name: c for c in suite}
        self.assertTrue(cases["trips == []"].is_passed)
        self.assertTrue(cases["no fault"].is_passed)
        tight = cases["rms_acc_mps2 <= 0.01 * passive.rms_acc_mps2"]
        self.assertFalse(tight.is_passed)
        failures = [r for r in tight.result if isinstance(r, Failure)]
        self.assertEqual(len(failures), 1)
        msg = failures[0].message
        m = re.search(r"measured ([0-9.eE+-]+), bound ([0-9.eE+-]+)", msg)
        self.assertIsNotNone(m, msg)
        report = self.plan["steps"][0]["report"]
        active = report["metrics"]["rms_acc_mps2"]
        passive = report["control"]["passive_baseline"]["rms_acc_mps2"]
        self.assertAlmostEqual(float(m.group(1)), active, places=12)
        self.assertAlmostEqual(float(m.group(2)), 0.01 * passive, places=12)
        self.assertGreater(active, 0.01 * passive)

    def test_the_step_after_the_failure_is_skipped(self):
        suite = next(s for s in self.xml if s.name == "02-operator")
        cases = list(suite)
        self.assertEqual(len(cases), 1)
        self.assertTrue(cases[0].is_skipped)
        skipped = [r for r in cases[0].result if isinstance(r, Skipped)]
        self.assertIn("not run", skipped[0].message)
        self.assertEqual(self.plan["steps"][1]["status"], "not-run")


if __name__ == "__main__":
    unittest.main()
