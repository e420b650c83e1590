#!/usr/bin/env python3
"""`rt-runner report` as a person sees it, and a second MCAP reader.

* A short `rt-runner run … --log --json`, then `rt-runner report`; report.html is opened in
  headless Chromium (Debian's `chromium`): a screenshot is taken, and the DOM Chromium built
  (`--dump-dom`) must have every figure's SVG with non-empty data paths, the console must
  have no errors, and the metrics table must show the RMS of the run's `--json`.
* The TypeScript `@mcap/core` reader (tests/ts, run with the machine's Node) must count the
  same messages per topic as the Python `mcap` reader, on the run's log and on a truncated
  copy of it (the Python side then reads records up to the first incomplete one).

Every missing tool (the rt-runner binary, chromium, node, tests/ts/node_modules) is a
failure, never a skip. RT_RUNNER names the binary; by default the host suite's debug build.
"""

import json
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import unittest
from html.parser import HTMLParser

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
TS_DIR = os.path.join(ROOT, "tests", "ts")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                  "--disable-dev-shm-usage", "--allow-file-access-from-files"]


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


def chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        exe = shutil.which(name)
        if exe:
            return exe
    raise AssertionError("chromium is not installed: apt-get install chromium "
                         "(scripts/install-test-deps.sh does)")


class Figures(HTMLParser):
    """Collects each <svg class="figure"> and the `d` of its data paths, and the metric cells."""

    def __init__(self):
        super().__init__()
        self.figures = {}
        self.current = None
        self.metrics = {}
        self.cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "svg" and "figure" in (a.get("class") or ""):
            self.current = a.get("id")
            self.figures[self.current] = []
        elif tag == "path" and self.current and "data" in (a.get("class") or "").split():
            self.figures[self.current].append(a.get("d") or "")
        elif tag == "td" and a.get("data-key"):
            self.cell = a["data-key"]
            self.metrics[self.cell] = {"value": float(a["data-value"]), "text": ""}

    def handle_endtag(self, tag):
        if tag == "svg":
            self.current = None
        if tag == "td":
            self.cell = None

    def handle_data(self, data):
        if self.cell:
            self.metrics[self.cell]["text"] += data


def python_counts(path):
    """Per-topic counts with the Python `mcap` package, record by record (a truncated file
    is read up to its first incomplete record)."""
    from mcap.records import Channel, Chunk, Message
    from mcap.exceptions import EndOfFile, McapError
    from mcap.stream_reader import StreamReader, breakup_chunk
    counts, topics = {}, {}
    with open(path, "rb") as f:
        data = f.read()
    import io

    def take(rec):
        if isinstance(rec, Channel):
            topics[rec.id] = rec.topic
            counts.setdefault(rec.topic, 0)
        elif isinstance(rec, Message):
            counts[topics[rec.channel_id]] += 1

    try:
        for rec in StreamReader(io.BytesIO(data), skip_magic=False, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                for inner in breakup_chunk(rec, validate_crc=True):
                    take(inner)
            else:
                take(rec)
    except (EndOfFile, McapError, ValueError, struct.error) as e:  # the truncated tail
        counts["_stopped"] = type(e).__name__
    counts.pop("_stopped", None)
    return counts


def ts_counts(path):
    if not shutil.which("node"):
        raise AssertionError("node is not installed (apt-get install nodejs npm)")
    if not os.path.isdir(os.path.join(TS_DIR, "node_modules", "@mcap", "core")):
        raise AssertionError(f"@mcap/core is not installed: cd {TS_DIR} && npm ci")
    out = subprocess.run(["node", os.path.join(TS_DIR, "count-topics.mjs"), path],
                         capture_output=True, text=True, timeout=120)
    if out.returncode != 0:
        raise AssertionError(f"count-topics.mjs failed: {out.stderr}")
    return json.loads(out.stdout)


class ReportInBrowserTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cls.dir = cls.tmp.name
        cls.log = os.path.join(cls.dir, "run.mcap")
        cls.exe = rt_runner()
        run = subprocess.run(
            [cls.exe, "run", os.path.join(ROOT, "bench-configs", "pothole-40kmh.toml"),
             "--duration", "3", "--policy", "other", "--log", cls.log, "--overwrite", "--json"],
            capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert run.returncode == 0, run.stderr
        cls.run_json = json.loads(run.stdout)
        cls.out = os.path.join(cls.dir, "report")
        rep = subprocess.run([cls.exe, "report", cls.log, "--out", cls.out],
                             capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert rep.returncode == 0, rep.stderr
        cls.report_stdout = rep.stdout
        cls.html = os.path.join(cls.out, "report.html")

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def chromium(self, *args):
        return subprocess.run([chromium(), *CHROMIUM_FLAGS, *args], capture_output=True,
                              text=True, timeout=120)

    def dom(self):
        out = self.chromium("--dump-dom", "file://" + self.html)
        self.assertEqual(out.returncode, 0, out.stderr[-2000:])
        parser = Figures()
        parser.feed(out.stdout)
        return parser

    def test_every_figure_has_data_paths(self):
        figs = self.dom().figures
        self.assertGreaterEqual(len(figs), 12, sorted(figs))
        for name, paths in figs.items():
            self.assertTrue(paths, f"{name}: no data path")
            self.assertTrue(any(re.search(r"[ML][\d.]+ [\d.]+", d) for d in paths),
                            f"{name}: every data path is empty")
            svg = os.path.join(self.out, name.removeprefix("fig-") + ".svg")
            self.assertTrue(os.path.getsize(svg) > 0, svg)

    def test_metrics_table_shows_the_runs_rms(self):
        metrics = self.dom().metrics
        want = self.run_json["metrics"]["rms_acc_mps2"]
        got = metrics["rms_acc_mps2"]
        self.assertAlmostEqual(got["value"], want, delta=abs(want) * 1e-9)
        self.assertEqual(got["text"].strip(), f"{want:.4f}")

    def test_screenshot_and_no_console_errors(self):
        shot = os.path.join(self.dir, "report.png")
        out = self.chromium("--enable-logging=stderr", "--v=0", "--window-size=1000,3000",
                            f"--screenshot={shot}", "file://" + self.html)
        self.assertEqual(out.returncode, 0, out.stderr[-2000:])
        with open(shot, "rb") as f:
            self.assertEqual(f.read(8), b"\x89PNG\r\n\x1a\n")
        self.assertGreater(os.path.getsize(shot), 20_000)
        errors = [line for line in out.stderr.splitlines()
                  if "CONSOLE" in line or "Uncaught" in line]
        self.assertEqual(errors, [])
        keep = os.environ.get("REPORT_SCREENSHOT")
        if keep:
            shutil.copy(shot, keep)

    def test_a_truncated_log_is_reported_with_what_was_recovered(self):
        cut = os.path.join(self.dir, "cut.mcap.partial")
        with open(self.log, "rb") as f:
            data = f.read()
        with open(cut, "wb") as f:
            f.write(data[: len(data) * 2 // 3])
        rep = subprocess.run([self.exe, "report", cut], capture_output=True, text=True,
                             timeout=120)
        self.assertEqual(rep.returncode, 0, rep.stderr)
        m = re.search(r"truncated file: recovered (\d+) cycles", rep.stdout)
        self.assertTrue(m, rep.stdout)
        self.assertGreater(int(m.group(1)), 0)
        self.assertTrue(os.path.exists(os.path.join(self.dir, "cut.report", "report.html")))

    def test_typescript_reader_counts_match_python(self):
        ts = ts_counts(self.log)
        self.assertEqual(ts["reader"], "indexed")
        self.assertEqual(ts["counts"], python_counts(self.log))
        self.assertEqual(ts["counts"]["/plant/state"], self.run_json["cycles"])

    def test_typescript_reader_counts_match_python_on_a_truncated_log(self):
        cut = os.path.join(self.dir, "cut-ts.mcap.partial")
        with open(self.log, "rb") as f:
            data = f.read()
        with open(cut, "wb") as f:
            f.write(data[: len(data) // 2])
        ts = ts_counts(cut)
        self.assertEqual(ts["reader"], "stream")
        py = python_counts(cut)
        self.assertGreater(py["/plant/state"], 0)
        self.assertEqual(ts["counts"], py)


if __name__ == "__main__":
    unittest.main(verbosity=2)
