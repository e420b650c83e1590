#!/usr/bin/env python3
"""Check a halfcar-hil MCAP run log (written by rt-runner's mcap_log module).

Usage:
    check_mcap.py FILE [--expect-cycles N] [--min-cycles N] [--max-dropped N]
                       [--truncated] [--lean] [--json]

Checks:
  * every channel has a JSON Schema (schema encoding "jsonschema", message encoding "json"),
    and the schema is itself valid;
  * every message is strict JSON (no NaN/Infinity) and validates against its channel's schema;
  * each per-cycle channel has exactly N messages, N = --expect-cycles, else the /summary
    message's cycles_written, else (truncated file) the /plant/state count; all five carry the
    same strictly increasing `cycle` sequence;
  * log_time strictly increases per per-cycle channel and on /logger/status, and never
    decreases on /fault and /can/frames; publish_time == log_time;
  * time base: a log whose metadata says time_base=unix_epoch_ns has log_times after 2001
    (ns since the Unix epoch, not since boot), and every message carrying the record's
    CLOCK_MONOTONIC time (t_mono_ns on /timing, /fault, /can/frames) sits at one fixed
    offset from it, so a wall-clock step during the run moved nothing;
  * one /summary message, and a "halfcar-hil" metadata record whose drop and cycle counts
    match it (both skipped with --truncated, since they are written at the end; a split
    set's members before the last have no /summary and are counted by their metadata);
  * a "config.toml" attachment;
  * for a complete file, the summary section's statistics match what was read.

--lean is for long runs (a 1 h soak writes 18 M messages): of each per-cycle message it keeps
only its log_time and cycle (in arrays, 16 bytes a message, instead of the parsed value), and it
validates every LEAN_SCHEMA_EVERY-th message of each per-cycle channel against the schema
(every message is still parsed as strict JSON, and every other message is validated). All the
counting, ordering and cycle-sequence checks are the same.

--truncated accepts a file cut short (e.g. the writer was SIGKILLed): its records are walked by
their declared lengths, and only the tail may be unreadable: a record that runs past the end of
the file (or a chunk the writer never finished, whose length is still the placeholder) is
reported, not failed. Damage before the end, such as a record whose CRC, compression or fields
do not check out, or an opcode MCAP does not define, is corruption and fails in every mode.

Exit status: 0 all checks passed, 1 a check failed, 2 bad usage or missing Python packages.
Needs: pip install mcap==1.6.0 jsonschema==4.26.0
"""

import argparse
import array
import io
import json
import os
import struct
import sys

PIP_LINE = "pip install mcap==1.6.0 jsonschema==4.26.0"

try:
    import jsonschema
    from mcap.reader import make_reader
    from mcap.records import (
        Attachment,
        Channel,
        DataEnd,
        Footer,
        Message,
        Metadata,
        Schema,
        Statistics,
    )
    from mcap.opcode import Opcode
    from mcap.stream_reader import StreamReader
except ImportError as e:  # pragma: no cover - depends on the environment
    print(f"check_mcap: missing Python package ({e}); run: {PIP_LINE}", file=sys.stderr)
    sys.exit(2)

PER_CYCLE_TOPICS = ["/plant/state", "/road/input", "/controller", "/actuator", "/timing"]
# --lean: validate one per-cycle message in this many against its schema.
LEAN_SCHEMA_EVERY = 100
# --lean: stands for a `cycle` field that is missing or not an unsigned integer.
NO_CYCLE = -1
EVENT_TOPICS = ["/fault", "/can/frames"]
STATUS_TOPIC = "/logger/status"
SUMMARY_TOPIC = "/summary"
EXPECTED_TOPICS = PER_CYCLE_TOPICS + EVENT_TOPICS + [STATUS_TOPIC, SUMMARY_TOPIC]
# The live view's parameter set requests (`run --live-tune`): checked like an event topic
# when present (logs written before it have no such channel).
PARAMS_TOPIC = "/params"
METADATA_NAME = "halfcar-hil"
# time_base value of a log whose log_times are wall-clock ns since the Unix epoch.
EPOCH_TIME_BASE = "unix_epoch_ns"
# 2001-09-09: no epoch-based log_time is earlier; a boot-relative one is far below it.
EPOCH_FLOOR_NS = 10**18
# Topics whose messages carry the record's monotonic time as t_mono_ns.
MONO_TOPICS = ["/timing", "/fault", "/can/frames", PARAMS_TOPIC]
CONFIG_ATTACHMENT = "config.toml"

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEADER = 9  # opcode (1 byte) and length (u64)
# The largest record the mcap reader loads (its own default limit).
RECORD_SIZE_LIMIT = 4 << 30
# The length a chunk has on disk until its writer finishes it and seeks back (mcap crates write
# a placeholder first): a chunk with this length is the unfinished one at the end of the file.
UNFINISHED_LENGTH = (1 << 64) - 1
# Appended to a single record to parse it on its own: a Footer whose fields cannot be real,
# then the closing magic. The record parsed cleanly only if the reader then reads exactly this.
SENTINEL_SUMMARY_START = (1 << 64) - 2
SENTINEL = (bytes([Opcode.FOOTER]) + struct.pack("<Q", 20)
            + struct.pack("<QQI", SENTINEL_SUMMARY_START, 0, 0) + MAGIC)


def opcode_name(op):
    try:
        return Opcode(op).name
    except ValueError:
        return f"opcode {op:#04x}"


def scan_records(data):
    """Walks the records by their declared lengths, without parsing them.

    Returns (records, tail): records are (offset, opcode, length) of every record that lies
    wholly inside `data`, in order; tail is None when the walk ended on the footer and the
    closing magic at the very end, else (kind, text) with kind "truncated" (the data ends
    inside the next record, or on a record boundary before the footer) or "corrupt" (what is
    there cannot be a record a writer wrote: an opcode MCAP does not define, an impossible
    length, bytes after the footer).
    """
    size = len(data)
    records = []
    if size < len(MAGIC):
        if MAGIC.startswith(data):
            return records, ("truncated", f"the file ends after {size} bytes, inside the magic")
        return records, ("corrupt", "no MCAP magic at the start")
    if data[: len(MAGIC)] != MAGIC:
        return records, ("corrupt", "no MCAP magic at the start")
    pos = len(MAGIC)
    while True:
        left = size - pos
        if left == 0:
            return records, ("truncated", f"the file ends at byte {pos}, between two records, "
                                          "before the footer")
        opcode = data[pos]
        if not any(opcode == op for op in Opcode):
            return records, ("corrupt", f"byte {pos}: {opcode_name(opcode)} is not an MCAP record")
        if left < RECORD_HEADER:
            return records, ("truncated", f"the file ends inside the header of a "
                                          f"{opcode_name(opcode)} record at byte {pos}")
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if opcode == Opcode.CHUNK and length == UNFINISHED_LENGTH:
            return records, ("truncated", f"unfinished chunk at byte {pos} (placeholder length: "
                                          "the writer stopped while writing it)")
        if length > RECORD_SIZE_LIMIT:
            return records, ("corrupt", f"byte {pos}: {opcode_name(opcode)} record of "
                                        f"{length} bytes (impossible length)")
        end = pos + RECORD_HEADER + length
        if end > size:
            return records, ("truncated", f"{opcode_name(opcode)} record at byte {pos} declares "
                                          f"{length} bytes, the file ends after "
                                          f"{left - RECORD_HEADER}")
        records.append((pos, opcode, length))
        pos = end
        if opcode == Opcode.FOOTER:
            rest = data[pos:]
            if rest == MAGIC:
                return records, None
            if MAGIC.startswith(rest):
                return records, ("truncated", "the file ends inside the closing magic")
            return records, ("corrupt", f"{len(rest)} bytes after the footer at byte {pos} are "
                                        "not the closing magic")


def parse_record(blob):
    """Parses one whole record (header included) and returns what it holds (a chunk gives its
    schemas, channels and messages). Raises on any parse, CRC or decompression error, and when
    the record's fields do not end inside its declared length."""
    reader = StreamReader(io.BytesIO(blob + SENTINEL), skip_magic=True, validate_crcs=True)
    out = list(reader.records)
    last = out.pop() if out else None
    if not isinstance(last, Footer) or last.summary_start != SENTINEL_SUMMARY_START:
        raise ValueError("the record's fields run past its declared length")
    return out


def _reject_constant(name):
    raise ValueError(f"non-standard JSON constant {name}")


def strict_json(data: bytes):
    """json.loads accepts NaN and Infinity by default; standard JSON (and Foxglove) does not."""
    return json.loads(data, parse_constant=_reject_constant)


class Checker:
    def __init__(self, path, truncated, lean=False):
        self.path = path
        self.truncated = truncated
        self.lean = lean
        # --lean: per-cycle topic -> (log_times, cycles), two int64 arrays
        self.compact = {}
        self.problems = []
        self.notes = []
        self.schemas = {}  # id -> Schema
        self.validators = {}  # schema id -> validator
        self.channels = {}  # id -> Channel
        self.messages = {}  # topic -> list of (log_time, value)
        self.metadata = {}  # name -> dict
        self.attachments = {}  # name -> Attachment
        self.statistics = None
        self.complete = False
        self.invalid_messages = 0

    def fail(self, text):
        self.problems.append(text)

    def fail_limited(self, key, text, limit=5):
        """Reports the first few of a repeated problem, then a count."""
        count = getattr(self, "_count_" + key, 0) + 1
        setattr(self, "_count_" + key, count)
        if count <= limit:
            self.fail(text)
        elif count == limit + 1:
            self.fail(f"(further '{key}' problems not listed)")

    def add_schema(self, rec):
        if rec.id in self.schemas:
            if self.schemas[rec.id].data != rec.data:
                self.fail(f"schema {rec.id} ({rec.name}) redefined with different content")
            return
        self.schemas[rec.id] = rec
        if rec.encoding != "jsonschema":
            self.fail(f"schema {rec.id} ({rec.name}): encoding {rec.encoding!r}, want 'jsonschema'")
            return
        try:
            schema = strict_json(rec.data)
            cls = jsonschema.validators.validator_for(schema)
            cls.check_schema(schema)
            self.validators[rec.id] = cls(schema)
        except (ValueError, jsonschema.exceptions.SchemaError) as e:
            self.fail(f"schema {rec.id} ({rec.name}) is not a valid JSON Schema: {e}")

    def add_channel(self, rec):
        if rec.id in self.channels:
            return
        self.channels[rec.id] = rec
        if rec.schema_id == 0 or rec.schema_id not in self.schemas:
            self.fail(f"channel {rec.topic}: no schema (schema id {rec.schema_id})")
        if rec.message_encoding != "json":
            self.fail(f"channel {rec.topic}: message encoding {rec.message_encoding!r}, want 'json'")
        if self.lean and rec.topic in PER_CYCLE_TOPICS:
            self.compact.setdefault(rec.topic, (array.array("q"), array.array("q")))
        else:
            self.messages.setdefault(rec.topic, [])

    def count(self, topic):
        if topic in self.compact:
            return len(self.compact[topic][0])
        return len(self.messages.get(topic, []))

    def add_message(self, rec):
        channel = self.channels.get(rec.channel_id)
        if channel is None:
            self.fail_limited("unknown-channel", f"message on unknown channel id {rec.channel_id}")
            return
        topic = channel.topic
        if rec.publish_time != rec.log_time:
            self.fail_limited(
                "publish-time",
                f"{topic}: publish_time {rec.publish_time} != log_time {rec.log_time}",
            )
        try:
            value = strict_json(rec.data)
        except ValueError as e:
            self.invalid_messages += 1
            self.fail_limited("json", f"{topic} seq {rec.sequence}: invalid JSON: {e}")
            return
        compact = self.compact.get(topic)
        validator = self.validators.get(channel.schema_id)
        if compact is not None and len(compact[0]) % LEAN_SCHEMA_EVERY:
            validator = None
        if validator is not None and not validator.is_valid(value):
            self.invalid_messages += 1
            error = jsonschema.exceptions.best_match(validator.iter_errors(value))
            where = "/".join(str(p) for p in error.absolute_path) or "(root)"
            self.fail_limited(
                "schema", f"{topic} seq {rec.sequence}: {where}: {error.message}"
            )
        if compact is not None:
            cycle = value.get("cycle") if isinstance(value, dict) else None
            ok = isinstance(cycle, int) and not isinstance(cycle, bool) and 0 <= cycle < 2**63
            compact[0].append(rec.log_time)
            compact[1].append(cycle if ok else NO_CYCLE)
        else:
            self.messages[topic].append((rec.log_time, value))

    def add_record(self, rec, state):
        if isinstance(rec, Schema):
            self.add_schema(rec)
        elif isinstance(rec, Channel):
            self.add_channel(rec)
        elif isinstance(rec, Message):
            self.add_message(rec)
        elif isinstance(rec, Metadata):
            self.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Attachment):
            self.attachments[rec.name] = rec
        elif isinstance(rec, DataEnd):
            state["in_summary"] = True
        elif isinstance(rec, Statistics) and state["in_summary"]:
            self.statistics = rec
        elif isinstance(rec, Footer):
            self.complete = True

    def read(self):
        with open(self.path, "rb") as f:
            data = f.read()
        size = len(data)
        records, tail = scan_records(data)
        if tail is not None and tail[0] == "corrupt":
            # Not a writer that stopped early: damage is never a "truncated tail".
            where = "after the readable records" if records else "at the start"
            self.fail(f"file is corrupt {where}: {tail[1]}")
        if tail is None or not self.truncated:
            self.read_stream(data, size, tail)
            return
        # --truncated: every whole record must parse; only the tail may be cut off.
        state = {"in_summary": False}
        for offset, opcode, length in records:
            try:
                recs = parse_record(data[offset:offset + RECORD_HEADER + length])
            except Exception as e:  # noqa: BLE001 - any error inside a whole record is damage
                self.fail(f"file is corrupt at byte {offset} of {size} (a whole "
                          f"{opcode_name(opcode)} record, not a truncated tail): "
                          f"{type(e).__name__}: {e}")
                return
            for rec in recs:
                self.add_record(rec, state)
        if tail[0] == "truncated":
            self.notes.append("truncated tail (expected with --truncated): " + tail[1])

    def read_stream(self, data, size, tail):
        """The whole file through the mcap stream reader (CRCs, including the data section's)."""
        state = {"in_summary": False}
        stream = io.BytesIO(data)
        reader = StreamReader(stream, validate_crcs=True)
        try:
            for rec in reader.records:
                self.add_record(rec, state)
        except Exception as e:  # noqa: BLE001 - any parse error: the file is not complete
            text = (f"unreadable from about byte {stream.tell()} of {size}: "
                    f"{type(e).__name__}: {e}")
            if tail is None:
                # Every record is whole, up to the footer: this is damage, not an early stop.
                self.fail("file is corrupt (every record is whole, so not a truncated tail): "
                          + text)
            else:
                self.fail(f"file is not a complete MCAP: {text} ({tail[1]})")
        if self.complete:
            self.check_indexed_reader()
        elif not any("not a complete" in p or "corrupt" in p for p in self.problems):
            self.fail("file has no footer (not finished); use --truncated for a crashed run")

    def check_indexed_reader(self):
        """The summary section (indexes, statistics) must agree with the linear read."""
        total = sum(len(v) for v in self.messages.values())
        total += sum(len(t) for t, _ in self.compact.values())
        if self.statistics is None:
            self.fail("complete file without a Statistics record")
        elif self.statistics.message_count != total:
            self.fail(
                f"statistics say {self.statistics.message_count} messages, read {total}"
            )
        try:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                if reader.get_summary() is None:
                    self.fail("complete file without a summary section")
                indexed = sum(1 for _ in reader.iter_messages())
            if indexed != total:
                self.fail(f"indexed reader found {indexed} messages, linear read {total}")
        except Exception as e:  # noqa: BLE001
            self.fail(f"indexed (seeking) reader failed: {type(e).__name__}: {e}")

    def check(self, expect_cycles, min_cycles, max_dropped):
        for topic in EXPECTED_TOPICS:
            if topic not in self.messages and topic not in self.compact:
                self.fail(f"channel {topic} missing")

        summary = self.messages.get(SUMMARY_TOPIC, [])
        summary_value = summary[0][1] if summary else None
        if len(summary) > 1:
            self.fail(f"{SUMMARY_TOPIC}: {len(summary)} messages, want 1")
        # A member of a split set (`run --split-duration/--split-size`) other than the last
        # has no /summary (the last one has it); its metadata counts its cycles.
        split_member = self.metadata.get(METADATA_NAME, {})
        split_member = split_member if ("split.index" in split_member
                                        and "split.count" not in split_member) else None
        if not summary and not self.truncated and split_member is None:
            self.fail(f"{SUMMARY_TOPIC}: no message")

        counts = {t: self.count(t) for t in PER_CYCLE_TOPICS}
        if expect_cycles is not None:
            n, source = expect_cycles, "--expect-cycles"
        elif split_member is not None:
            n, source = int(split_member.get("cycles_written", -1)), "metadata cycles_written"
        elif summary_value is not None:
            n, source = summary_value.get("cycles_written"), f"{SUMMARY_TOPIC}.cycles_written"
        else:
            n, source = counts[PER_CYCLE_TOPICS[0]], f"{PER_CYCLE_TOPICS[0]} count"
        for topic in PER_CYCLE_TOPICS:
            if counts[topic] != n:
                self.fail(f"{topic}: {counts[topic]} messages, want {n} ({source})")

        reference = None
        for topic in PER_CYCLE_TOPICS:
            if topic in self.compact:
                times, cycles = self.compact[topic]
                self.check_time_values(topic, times, strict=True)
                bad = NO_CYCLE in cycles or any(b <= a for a, b in zip(cycles, cycles[1:]))
            else:
                msgs = self.messages.get(topic, [])
                self.check_times(topic, msgs, strict=True)
                cycles = [v.get("cycle") if isinstance(v, dict) else None for _, v in msgs]
                bad = any(not (isinstance(b, int) and isinstance(a, int) and b > a)
                          for a, b in zip(cycles, cycles[1:]))
            if bad:
                self.fail(f"{topic}: cycle field not strictly increasing")
            if reference is None:
                reference = (topic, cycles)
            elif cycles != reference[1]:
                self.fail(f"{topic}: cycle sequence differs from {reference[0]}")
        for topic in EVENT_TOPICS + [PARAMS_TOPIC]:
            self.check_times(topic, self.messages.get(topic, []), strict=False)
        status = self.messages.get(STATUS_TOPIC, [])
        self.check_times(STATUS_TOPIC, status, strict=True)

        recovered = counts[PER_CYCLE_TOPICS[0]]
        if min_cycles is not None and recovered < min_cycles:
            self.fail(f"{recovered} cycles, want at least {min_cycles}")

        dropped = None
        if summary_value is not None:
            dropped = summary_value.get("dropped")
            for key, topics in (("faults_written", ["/fault"]),
                                ("can_frames_written", ["/can/frames"])):
                got = sum(len(self.messages.get(t, [])) for t in topics)
                if summary_value.get(key) != got:
                    self.fail(f"{SUMMARY_TOPIC}.{key} = {summary_value.get(key)}, file has {got}")
        elif status:
            last = status[-1][1]
            dropped = last.get("dropped")
            if last.get("cycles_written", 0) > recovered:
                self.fail(f"last {STATUS_TOPIC} counts {last.get('cycles_written')} cycles, "
                          f"file has {recovered}")

        meta = self.metadata.get(METADATA_NAME)
        time_base = self.check_time_base(meta)
        if meta is None:
            if not self.truncated:
                self.fail(f"metadata record {METADATA_NAME!r} missing")
        else:
            if "dropped" not in meta:
                self.fail(f"metadata {METADATA_NAME!r} has no 'dropped' key")
            elif dropped is not None and meta["dropped"] != str(dropped):
                self.fail(f"metadata dropped={meta['dropped']} but summary dropped={dropped}")
            if summary_value is not None and meta.get("cycles_written") != str(
                summary_value.get("cycles_written")
            ):
                self.fail(f"metadata cycles_written={meta.get('cycles_written')} disagrees "
                          f"with {SUMMARY_TOPIC}")
        if max_dropped is not None and dropped is not None and dropped > max_dropped:
            self.fail(f"{dropped} records dropped, at most {max_dropped} allowed")

        if CONFIG_ATTACHMENT not in self.attachments:
            self.fail(f"attachment {CONFIG_ATTACHMENT!r} missing")

        return {
            "file": self.path,
            "ok": not self.problems,
            "complete": self.complete,
            "cycles": recovered,
            "dropped": dropped,
            "messages": {t: self.count(t) for t in sorted({*self.messages, *self.compact})},
            "metadata": meta,
            "time_base": time_base,
            "problems": self.problems,
            "notes": self.notes,
        }

    def check_time_base(self, meta):
        """The log's time base (from the metadata, else "unknown"), after checking that the
        log_times fit it and sit at one offset from the messages' t_mono_ns."""
        time_base = (meta or {}).get("time_base", "monotonic" if meta else "unknown")
        offset = None
        for topic in MONO_TOPICS:
            for log_time, value in self.messages.get(topic, []):
                mono = value.get("t_mono_ns") if isinstance(value, dict) else None
                if not isinstance(mono, int):
                    continue
                if offset is None:
                    offset = log_time - mono
                elif log_time - mono != offset:
                    self.fail(f"{topic}: log_time {log_time} - t_mono_ns {mono} = "
                              f"{log_time - mono}, not the log's offset {offset}: the time base "
                              "moved during the run")
                    break
        if time_base == EPOCH_TIME_BASE:
            for topic, msgs in self.messages.items():
                if msgs and msgs[0][0] < EPOCH_FLOOR_NS:
                    self.fail(f"{topic}: log_time {msgs[0][0]} is not ns since the Unix epoch "
                              f"(time_base={EPOCH_TIME_BASE})")
            for topic, (times, _) in self.compact.items():
                if times and times[0] < EPOCH_FLOOR_NS:
                    self.fail(f"{topic}: log_time {times[0]} is not ns since the Unix epoch "
                              f"(time_base={EPOCH_TIME_BASE})")
        return time_base

    def check_times(self, topic, msgs, strict):
        self.check_time_values(topic, [t for t, _ in msgs], strict)

    def check_time_values(self, topic, times, strict):
        for i, (a, b) in enumerate(zip(times, times[1:])):
            if b < a or (strict and b == a):
                order = "strictly increasing" if strict else "non-decreasing"
                self.fail(f"{topic}: log_time not {order} at message {i + 1} ({a} -> {b})")
                return


def main(argv=None):
    parser = argparse.ArgumentParser(
        description="Check a halfcar-hil MCAP run log.",
        epilog=f"Needs: {PIP_LINE}",
    )
    parser.add_argument("file")
    parser.add_argument("--expect-cycles", type=int, metavar="N",
                        help="exact number of cycles (default: the /summary message's count)")
    parser.add_argument("--min-cycles", type=int, metavar="N",
                        help="fail if fewer cycles were read (e.g. after a crash)")
    parser.add_argument("--max-dropped", type=int, metavar="N",
                        help="fail if more records were dropped")
    parser.add_argument("--truncated", action="store_true",
                        help="the writer was killed: tolerate a cut-off tail and the missing "
                             "summary/metadata written at the end")
    parser.add_argument("--lean", action="store_true",
                        help="long runs: keep only the cycle and time of per-cycle messages and "
                             f"validate one in {LEAN_SCHEMA_EVERY} of them against the schema")
    parser.add_argument("--json", action="store_true",
                        help="print the result as one JSON object instead of a report")
    args = parser.parse_args(argv)

    if not os.path.isfile(args.file):
        print(f"check_mcap: no such file: {args.file}", file=sys.stderr)
        return 2
    checker = Checker(args.file, args.truncated, args.lean)
    checker.read()
    result = checker.check(args.expect_cycles, args.min_cycles, args.max_dropped)

    if args.json:
        print(json.dumps(result))
    else:
        print(f"check_mcap: {args.file} ({os.path.getsize(args.file)} bytes, "
              f"{'complete' if result['complete'] else 'no footer'})")
        for topic, count in result["messages"].items():
            print(f"  {topic:<16} {count:>9} messages")
        print(f"  cycles {result['cycles']}, dropped {result['dropped']}, "
              f"attachments {sorted(checker.attachments)}, metadata {sorted(checker.metadata)}")
        print(f"  time base {result['time_base']}")
        for note in result["notes"]:
            print(f"  note: {note}")
        for problem in result["problems"]:
            print(f"  FAIL: {problem}")
        print("check_mcap: OK" if result["ok"]
              else f"check_mcap: FAILED ({len(result['problems'])} problems)")
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
