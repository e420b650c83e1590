#!/usr/bin/env python3
"""Self-test of check_mcap.py: it must pass a good file and catch each kind of bad one.

Files are synthesized with the Python mcap writer (no Rust build needed), with the same topics
and the same kind of JSON Schemas rt-runner writes.

Run: python3 tests/python/test_check_mcap.py   (needs: pip install mcap==1.6.0 jsonschema==4.26.0)
"""

import io
import json
import os
import sys
import tempfile
import unittest
from contextlib import redirect_stdout

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import check_mcap  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402

NUM = {"type": ["number", "null"]}
UINT = {"type": "integer", "minimum": 0}
BOOL = {"type": "boolean"}


def obj(props, closed=True):
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "type": "object",
        "properties": props,
        "required": list(props),
        "additionalProperties": not closed,
    }


COUNTERS = {"cycles_written": UINT, "faults_written": UINT, "can_frames_written": UINT,
            "dropped": UINT}
SCHEMAS = {
    "/plant/state": obj({"cycle": UINT, "xc_m": NUM}),
    "/road/input": obj({"cycle": UINT, "y1_m": NUM, "y2_m": NUM}),
    "/controller": obj({"cycle": UINT, "front": obj({"p_n": NUM}), "rear": obj({"p_n": NUM})}),
    "/actuator": obj({"cycle": UINT, "front": obj({"enabled": BOOL}),
                      "rear": obj({"enabled": BOOL})}),
    "/timing": obj({"cycle": UINT, "overrun": BOOL}),
    "/fault": obj({"t_mono_ns": UINT, "cycle": UINT, "kind": {"type": "string"},
                   "detail": {"type": "integer"}}),
    "/can/frames": obj({"t_mono_ns": UINT, "id": UINT, "dlc": UINT,
                        "data": {"type": "array", "items": UINT}, "tx": BOOL}),
    "/logger/status": obj(COUNTERS),
    "/summary": obj({**COUNTERS, "run": {}}, closed=False),
}


def cycle_messages(i):
    return {
        "/plant/state": {"cycle": i, "xc_m": 0.001 * i},
        "/road/input": {"cycle": i, "y1_m": 0.0, "y2_m": None},
        "/controller": {"cycle": i, "front": {"p_n": 1.5}, "rear": {"p_n": -1.5}},
        "/actuator": {"cycle": i, "front": {"enabled": True}, "rear": {"enabled": False}},
        "/timing": {"cycle": i, "overrun": False},
    }


def write_file(path, cycles=50, mutate=None, attachment=True, dropped=0):
    """Writes a run log; `mutate(topic, i, value, t)` may return a replacement
    (value, t), or None to skip the message. Like rt-runner, chunks are closed only between
    cycles (every 20), so a truncated file still holds whole cycles."""
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=1 << 30)
        w.start(library="test_check_mcap")
        ids = {}
        for topic, schema in SCHEMAS.items():
            sid = w.register_schema(topic, "jsonschema", json.dumps(schema).encode())
            ids[topic] = w.register_channel(topic, "json", sid)
        if attachment:
            w.add_attachment(0, 0, "config.toml", "application/toml", b"[run]\n")

        def put(topic, value, t):
            if mutate is not None:
                out = mutate(topic, value.get("cycle"), value, t)
                if out is None:
                    return
                value, t = out
            w.add_message(ids[topic], t, json.dumps(value).encode(), t)

        for i in range(cycles):
            t = 1_000_000 * (i + 1)
            for topic, value in cycle_messages(i).items():
                put(topic, value, t)
            if i % 20 == 19:
                w.flush()
        counters = {"cycles_written": cycles, "faults_written": 0, "can_frames_written": 0,
                    "dropped": dropped}
        put("/logger/status", counters, 1_000_000 * cycles)
        put("/summary", {**counters, "run": {"ok": True}}, 1_000_000 * cycles)
        w.add_metadata("halfcar-hil", {"dropped": str(dropped), "cycles_written": str(cycles)})
        w.finish()


class CheckMcapTest(unittest.TestCase):
    def setUp(self):
        self.dir = tempfile.TemporaryDirectory()
        self.path = os.path.join(self.dir.name, "run.mcap")

    def tearDown(self):
        self.dir.cleanup()

    def run_checker(self, *args):
        out = io.StringIO()
        with redirect_stdout(out):
            rc = check_mcap.main([self.path, "--json", *args])
        return rc, json.loads(out.getvalue())

    def assert_fails_with(self, text, *args):
        rc, result = self.run_checker(*args)
        self.assertEqual(rc, 1, result)
        self.assertTrue(any(text in p for p in result["problems"]), result["problems"])

    def test_good_file_passes(self):
        write_file(self.path)
        rc, result = self.run_checker("--expect-cycles", "50", "--max-dropped", "0")
        self.assertEqual(rc, 0, result["problems"])
        self.assertEqual(result["cycles"], 50)

    def test_wrong_cycle_count(self):
        write_file(self.path)
        self.assert_fails_with("want 49", "--expect-cycles", "49")

    def test_missing_message_on_one_channel(self):
        write_file(self.path, mutate=lambda tp, i, v, t: None
                   if (tp == "/timing" and i == 7) else (v, t))
        self.assert_fails_with("/timing: 49 messages, want 50")

    def test_schema_violation(self):
        write_file(self.path, mutate=lambda tp, i, v, t: ({**v, "xc_m": "high"}, t)
                   if (tp == "/plant/state" and i == 3) else (v, t))
        self.assert_fails_with("/plant/state seq 0: xc_m")

    def test_extra_property_rejected(self):
        write_file(self.path, mutate=lambda tp, i, v, t: ({**v, "bogus": 1}, t)
                   if tp == "/road/input" else (v, t))
        self.assert_fails_with("/road/input")

    def test_nan_is_not_json(self):
        write_file(self.path, mutate=lambda tp, i, v, t: ({**v, "xc_m": float("nan")}, t)
                   if (tp == "/plant/state" and i == 5) else (v, t))
        self.assert_fails_with("invalid JSON")

    def test_log_time_must_increase(self):
        write_file(self.path, mutate=lambda tp, i, v, t: (v, 1_000_000 * 3)
                   if (tp == "/actuator" and i == 4) else (v, t))
        self.assert_fails_with("/actuator: log_time not strictly increasing")

    def test_missing_attachment(self):
        write_file(self.path, attachment=False)
        self.assert_fails_with("attachment 'config.toml' missing")

    def test_drop_limit(self):
        write_file(self.path, dropped=3)
        self.assertEqual(self.run_checker()[0], 0)
        self.assert_fails_with("3 records dropped", "--max-dropped", "0")

    def test_lean_mode_passes_a_good_file_and_checks_counts_order_and_cycles(self):
        write_file(self.path, cycles=250)
        rc, result = self.run_checker("--lean", "--expect-cycles", "250", "--max-dropped", "0")
        self.assertEqual(rc, 0, result["problems"])
        self.assertEqual(result["messages"]["/timing"], 250)
        self.assert_fails_with("want 249", "--lean", "--expect-cycles", "249")
        write_file(self.path, cycles=250, mutate=lambda tp, i, v, t: None
                   if (tp == "/timing" and i == 170) else (v, t))
        self.assert_fails_with("/timing: 249 messages, want 250", "--lean")
        write_file(self.path, cycles=250, mutate=lambda tp, i, v, t: (v, 1_000_000 * 3)
                   if (tp == "/actuator" and i == 140) else (v, t))
        self.assert_fails_with("/actuator: log_time not strictly increasing", "--lean")
        write_file(self.path, cycles=250, mutate=lambda tp, i, v, t: ({**v, "cycle": 5}, t)
                   if (tp == "/controller" and i == 130) else (v, t))
        self.assert_fails_with("/controller: cycle field not strictly increasing", "--lean")
        write_file(self.path, cycles=250, mutate=lambda tp, i, v, t: ({**v, "xc_m": "high"}, t)
                   if (tp == "/plant/state" and i == check_mcap.LEAN_SCHEMA_EVERY) else (v, t))
        self.assert_fails_with("/plant/state seq 0: xc_m", "--lean")
        write_file(self.path, cycles=250, mutate=lambda tp, i, v, t: ({**v, "xc_m": float("nan")}, t)
                   if (tp == "/plant/state" and i == 77) else (v, t))
        self.assert_fails_with("invalid JSON", "--lean")

    def test_truncated_file(self):
        write_file(self.path, cycles=400)
        size = os.path.getsize(self.path)
        with open(self.path, "r+b") as f:
            f.truncate(size * 2 // 3)
        self.assert_fails_with("not a complete MCAP")
        rc, result = self.run_checker("--truncated", "--min-cycles", "10")
        self.assertEqual(rc, 0, result["problems"])
        self.assertGreater(result["cycles"], 10)
        self.assertTrue(result["notes"])
        self.assert_fails_with("want at least 100000", "--truncated", "--min-cycles", "100000")

    def chunks(self):
        with open(self.path, "rb") as f:
            records, tail = check_mcap.scan_records(f.read())
        self.assertIsNone(tail)
        chunks = [r for r in records if r[1] == check_mcap.Opcode.CHUNK]
        self.assertGreater(len(chunks), 10)
        return records, chunks

    def patch(self, offset, data):
        with open(self.path, "r+b") as f:
            f.seek(offset)
            f.write(data)

    def test_truncated_on_a_record_boundary(self):
        write_file(self.path, cycles=400)
        records, chunks = self.chunks()
        # Cut right after a chunk and its message indexes: every record left is whole.
        i = records.index(chunks[len(chunks) // 2])
        while records[i + 1][1] == check_mcap.Opcode.MESSAGE_INDEX:
            i += 1
        offset, _, length = records[i]
        with open(self.path, "r+b") as f:
            f.truncate(offset + check_mcap.RECORD_HEADER + length)
        self.assert_fails_with("not a complete MCAP")
        rc, result = self.run_checker("--truncated", "--min-cycles", "100")
        self.assertEqual(rc, 0, result["problems"])
        self.assertTrue(any("between two records" in n for n in result["notes"]), result)

    def test_unfinished_chunk_is_a_truncated_tail(self):
        # What a killed rt-runner leaves: the last chunk still has the writer's placeholder
        # length, and the file ends inside its data.
        write_file(self.path, cycles=400)
        _, chunks = self.chunks()
        offset, _, length = chunks[-3]
        self.patch(offset + 1, b"\xff" * 8)
        with open(self.path, "r+b") as f:
            f.truncate(offset + check_mcap.RECORD_HEADER + length // 2)
        rc, result = self.run_checker("--truncated", "--min-cycles", "100")
        self.assertEqual(rc, 0, result["problems"])
        self.assertTrue(any("unfinished chunk" in n for n in result["notes"]), result)

    def test_damaged_chunk_in_the_middle_is_not_a_truncated_tail(self):
        write_file(self.path, cycles=400)
        _, chunks = self.chunks()
        offset, _, length = chunks[len(chunks) // 2]
        # One flipped byte in the compressed data; the record's length is intact.
        with open(self.path, "rb") as f:
            f.seek(offset + length)
            byte = f.read(1)[0]
        self.patch(offset + length, bytes([byte ^ 0x5A]))
        self.assert_fails_with("not a truncated tail")
        self.assert_fails_with("not a truncated tail", "--truncated")
        # Also when the file is cut short as well: the damage is still before the tail.
        with open(self.path, "r+b") as f:
            f.truncate(os.path.getsize(self.path) - 1000)
        self.assert_fails_with("not a truncated tail", "--truncated")

    def test_garbage_record_header_in_the_middle_is_corruption(self):
        write_file(self.path, cycles=400)
        _, chunks = self.chunks()
        offset = chunks[len(chunks) // 2][0]
        self.patch(offset, b"\x55")
        self.assert_fails_with("is not an MCAP record", "--truncated")
        self.assert_fails_with("is not an MCAP record")

    def test_scan_classifies_tails(self):
        write_file(self.path, cycles=40)
        with open(self.path, "rb") as f:
            data = f.read()
        records, tail = check_mcap.scan_records(data)
        self.assertIsNone(tail)
        self.assertEqual(records[0][1], check_mcap.Opcode.HEADER)
        self.assertEqual(records[-1][1], check_mcap.Opcode.FOOTER)
        self.assertEqual(check_mcap.scan_records(data[:5])[1][0], "truncated")
        self.assertEqual(check_mcap.scan_records(b"not an mcap")[1][0], "corrupt")
        self.assertEqual(check_mcap.scan_records(data[:-3])[1][0], "truncated")
        self.assertEqual(check_mcap.scan_records(data + b"x")[1][0], "corrupt")
        huge = bytearray(data)
        huge[records[1][0] + 1: records[1][0] + 9] = (1 << 40).to_bytes(8, "little")
        self.assertEqual(check_mcap.scan_records(bytes(huge))[1][0], "corrupt")


if __name__ == "__main__":
    unittest.main()
