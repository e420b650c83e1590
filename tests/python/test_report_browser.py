#!/usr/bin/env python3
"""`rt-runner report` as a person sees it, and a second MCAP reader.

* A short `rt-runner run … --log --json`, then `rt-runner report`; report.html is opened in
  headless Chromium (Debian's `chromium`): a screenshot is taken, and the DOM Chromium built
  (`--dump-dom`) must have every figure's SVG with non-empty data paths, the console must
  have no errors, and the metrics table must show the RMS of the run's `--json`.
* The TypeScript `@mcap/core` reader (tests/ts, run with the machine's Node) must count the
  same messages per topic as the Python `mcap` reader, on the run's log and on a truncated
  copy of it (the Python side then reads records up to the first incomplete one).

* The report's content: the pothole marked at both tyres on every time history (expected from
  the config), the passive baseline column equal to the one `run --json` printed, the link
  statistics of an shm run (controller over iceoryx2) equal to `run --json`'s, `--open`
  never failing, progress bars only on a terminal and never with --json.
* Foxglove: every channel's schema is `jsonschema` draft 2020-12 with a top-level object
  (Python `jsonschema` check_schema), and every logged message validates against it.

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
        self.baseline = {}
        self.cell = None
        self.texts = {}
        self.in_text = False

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
        elif tag == "td" and a.get("data-baseline-key"):
            self.baseline[a["data-baseline-key"]] = float(a["data-value"])
        elif tag == "text" and self.current:
            self.in_text = True
            self.texts.setdefault(self.current, []).append("")

    def handle_endtag(self, tag):
        if tag == "svg":
            self.current = None
        if tag == "td":
            self.cell = None
        if tag == "text":
            self.in_text = False

    def handle_data(self, data):
        if self.cell:
            self.metrics[self.cell]["text"] += data
        if self.in_text and self.current:
            self.texts[self.current][-1] += data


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
        m = re.search(r"truncated: recovered (\d+) of ~(\d+) cycles", rep.stdout)
        self.assertTrue(m, rep.stdout)
        self.assertGreater(int(m.group(1)), 0)
        self.assertLess(int(m.group(1)), int(m.group(2)), rep.stdout)
        self.assertTrue(os.path.exists(os.path.join(self.dir, "cut.report", "report.html")))

    def test_every_time_history_marks_the_pothole_at_both_tyres(self):
        # Expected from the config, independently of the runner: the front tyre reaches the
        # pothole at start_s, the rear one τ = wheelbase / v later.
        import tomllib
        with open(os.path.join(ROOT, "bench-configs", "pothole-40kmh.toml"), "rb") as f:
            cfg = tomllib.load(f)
        with open(os.path.join(ROOT, "bench-configs", cfg["vehicle"]["file"]), "rb") as f:
            wheelbase = tomllib.load(f)["wheelbase_m"]
        t0 = cfg["road"]["profile"]["start_s"]
        tau = wheelbase / (cfg["road"]["speed_kmh"] / 3.6)
        want = [f"front pothole t = {t0:.3f} s", f"rear pothole t = {t0 + tau:.3f} s"]
        texts = self.dom().texts
        time_figs = ["body-acceleration", "body-displacement", "pitch", "wheel-hop",
                     "suspension-deflection", "tyre-force", "force-front", "force-rear",
                     "force-rate"]
        for name in time_figs:
            labels = [t.strip() for t in texts.get("fig-" + name, [])]
            for w in want:
                self.assertIn(w, labels, f"{name}: no marker {w!r}")
        for name in ("latency", "exec-time"):
            self.assertFalse(any("pothole" in t for t in texts.get("fig-" + name, [])))

    def test_metrics_table_has_the_passive_baseline_that_run_printed(self):
        # `run --json` computed the baseline in the run; the report computes it again
        # offline from the config attachment: they must agree.
        dom = self.dom()
        want = self.run_json["control"]["passive_baseline"]
        self.assertIsNotNone(want, "the main job is active, so run printed a baseline")
        for key in ("rms_acc_mps2", "peak_acc_mps2", "peak_disp_m", "rms_pitch_rad"):
            self.assertIn(key, dom.baseline, sorted(dom.baseline)[:20])
            self.assertAlmostEqual(dom.baseline[key], want[key], delta=abs(want[key]) * 1e-9,
                                   msg=key)
        # and it is not the run's own column copied
        self.assertNotAlmostEqual(dom.baseline["rms_acc_mps2"],
                                  dom.metrics["rms_acc_mps2"]["value"], places=6)

    def test_links_section_of_an_in_process_run(self):
        with open(self.html, encoding="utf-8") as f:
            html = f.read()
        self.assertIn("<h2>Links</h2>", html)
        self.assertIn("controller link: in process, no link statistics", html)
        self.assertIn("actuators link: in process, no link statistics", html)

    def test_open_never_fails_and_says_why_it_did_not_open(self):
        env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
        out = os.path.join(self.dir, "open1")
        rep = subprocess.run([self.exe, "report", self.log, "--out", out, "--open"],
                             capture_output=True, text=True, timeout=120, env=env)
        self.assertEqual(rep.returncode, 0, rep.stderr)
        html = os.path.join(out, "report.html")
        self.assertIn(f"not opened: no display (DISPLAY and WAYLAND_DISPLAY are unset); "
                      f"open {html} in a browser", rep.stdout)
        env.update(DISPLAY=":99", PATH="/nonexistent")
        rep = subprocess.run([self.exe, "report", self.log, "--out", out, "--open"],
                             capture_output=True, text=True, timeout=120, env=env)
        self.assertEqual(rep.returncode, 0, rep.stderr)
        self.assertIn("not opened: xdg-open is not installed", rep.stdout)
        self.assertIn(f"open {html} in a browser", rep.stdout)

    def test_every_channel_schema_is_foxglove_json_schema_and_every_message_validates(self):
        # Foxglove reads MCAP JSON channels with schema encoding "jsonschema", message
        # encoding "json", a top-level "type": "object" schema, internal $refs only and
        # base64 strings for binary; its own published schemas are draft 2020-12.
        from jsonschema import Draft202012Validator
        from mcap.reader import make_reader
        with open(self.log, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            validators, counts = {}, {}
            for ch in summary.channels.values():
                sc = summary.schemas[ch.schema_id]
                self.assertEqual(sc.encoding, "jsonschema", ch.topic)
                self.assertEqual(ch.message_encoding, "json", ch.topic)
                schema = json.loads(sc.data)
                self.assertEqual(schema.get("$schema"),
                                 "https://json-schema.org/draft/2020-12/schema", ch.topic)
                self.assertEqual(schema.get("type"), "object", ch.topic)
                Draft202012Validator.check_schema(schema)
                text = sc.data.decode()
                for ref in re.findall(r'"\$ref"\s*:\s*"([^"]*)"', text):
                    self.assertTrue(ref.startswith("#"), f"{ch.topic}: external $ref {ref}")
                for enc in re.findall(r'"contentEncoding"\s*:\s*"([^"]*)"', text):
                    self.assertEqual(enc, "base64", ch.topic)
                validators[ch.topic] = Draft202012Validator(schema)
                counts[ch.topic] = 0
            f.seek(0)
            for _, channel, message in make_reader(f).iter_messages():
                errors = list(validators[channel.topic].iter_errors(json.loads(message.data)))
                self.assertEqual(errors, [], f"{channel.topic}: {errors[:1]}")
                counts[channel.topic] += 1
        for topic in ("/plant/state", "/road/input", "/controller", "/actuator", "/timing",
                      "/logger/status", "/summary"):
            self.assertGreater(counts.get(topic, 0), 0, f"{topic}: no message validated")
        self.assertEqual(counts["/plant/state"], self.run_json["cycles"])

    def test_progress_bars_only_on_a_terminal_and_never_with_json(self):
        # `script` gives the command a pseudo-terminal; through a pipe there is none.
        if not shutil.which("script"):
            raise AssertionError("script (util-linux) is not installed")
        import shlex
        matrix = [self.exe, "matrix", os.path.join(ROOT, "bench-configs", "paper-matrix.toml")]
        report = [self.exe, "report", self.log, "--out", os.path.join(self.dir, "bar")]
        for cmd, bar in ((matrix, "matrix ["), (report, "report [")):
            tty = subprocess.run(["script", "-qec", shlex.join(cmd) + " >/dev/null", "/dev/null"],
                                 capture_output=True, text=True, timeout=120, cwd=ROOT)
            self.assertEqual(tty.returncode, 0, tty.stdout[-2000:])
            self.assertIn(bar, tty.stdout, f"{cmd[1]}: no bar on a terminal")
            piped = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
            self.assertEqual(piped.returncode, 0, piped.stderr)
            self.assertNotIn(bar, piped.stderr, f"{cmd[1]}: a bar without a terminal")
        quiet = subprocess.run(["script", "-qec", shlex.join(matrix + ["--json"]) + " >/dev/null",
                                "/dev/null"], capture_output=True, text=True, timeout=120,
                               cwd=ROOT)
        self.assertEqual(quiet.returncode, 0, quiet.stdout[-2000:])
        self.assertNotIn("matrix [", quiet.stdout, "a bar in --json mode")

    def test_link_statistics_of_an_shm_run_are_the_ones_run_printed(self):
        # The controller in its own process over iceoryx2, on a bench id of its own; the
        # report's link table (from the MCAP's /summary) must hold every counter `run
        # --json` printed, with the same value.
        with open(os.path.join(ROOT, "bench-configs", "shm-closed-loop.toml")) as f:
            text = f.read()
        vehicle = os.path.join(ROOT, "bench-configs", "vehicles", "camry-2009.toml")
        log = os.path.join(self.dir, "shm.mcap")
        text = (text.replace('bench_id = "shm0"', f'bench_id = "rpt{os.getpid()}"')
                .replace('file = "vehicles/camry-2009.toml"', f'file = "{vehicle}"'))
        cfg = os.path.join(self.dir, "shm.toml")
        with open(cfg, "w") as f:
            f.write(text)
        ctrl = subprocess.Popen([self.exe, "controller", cfg, "--policy", "other"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            run = subprocess.run([self.exe, "run", cfg, "--duration", "2", "--policy", "other",
                                  "--log", log, "--overwrite", "--json"],
                                 capture_output=True, text=True, timeout=120)
        finally:
            try:
                ctrl.wait(timeout=20)
            except subprocess.TimeoutExpired:
                ctrl.kill()
                ctrl.wait()
        self.assertIn(run.returncode, (0, 1), run.stderr)  # 1: a stall tripped the loop
        want = json.loads(run.stdout)["links"]["controller"]
        self.assertIsNotNone(want, run.stdout[:2000])
        out = os.path.join(self.dir, "shm-report")
        rep = subprocess.run([self.exe, "report", log, "--out", out], capture_output=True,
                             text=True, timeout=120)
        self.assertEqual(rep.returncode, 0, rep.stderr)
        with open(os.path.join(out, "report.html"), encoding="utf-8") as f:
            page = f.read()
        cells = dict(re.findall(r'data-link-key="([^"]*)">([^<]*)<', page))

        def flat(prefix, v):
            if isinstance(v, dict):
                for k, x in v.items():
                    yield from flat(f"{prefix}.{k}", x)
            else:
                yield prefix, v

        import html as html_mod
        for key, v in flat("controller", want):
            self.assertIn(key, cells, sorted(cells))
            shown = html_mod.unescape(cells[key])
            expect = v if isinstance(v, str) else json.dumps(v, separators=(",", ":"))
            if isinstance(v, float):
                self.assertAlmostEqual(float(shown), v, delta=abs(v) * 1e-12, msg=key)
            else:
                self.assertEqual(shown, expect, key)
        for key in ("controller.answers", "controller.missed", "controller.rtt_us.p99"):
            self.assertIn(key, cells)
        self.assertIn("actuators link: in process, no link statistics", page)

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
