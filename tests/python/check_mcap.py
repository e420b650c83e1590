#!/usr/bin/env python3
"""Check a halfcar-hil MCAP run log (written by rt-runner's mcap_log module).

Usage:
    check_mcap.py FILE [--expect-cycles N] [--min-cycles N] [--max-dropped N]
                       [--truncated] [--json]

Checks:
  * every channel has a JSON Schema (schema encoding "jsonschema", message encoding "json"),
    and the schema is itself valid;
  * every message is strict JSON (no NaN/Infinity) and validates against its channel's schema;
  * each per-cycle channel has exactly N messages, N = --expect-cycles, else the /summary
    message's cycles_written, else (truncated file) the /plant/state count; all five carry the
    same strictly increasing `cycle` sequence;
  * log_time strictly increases per per-cycle channel and on /logger/status, and never
    decreases on /fault and /can/frames; publish_time == log_time;
  * one /summary message, and a "halfcar-hil" metadata record whose drop and cycle counts
    match it (both skipped with --truncated, since they are written at the end);
  * a "config.toml" attachment;
  * for a complete file, the summary section's statistics match what was read.

--truncated accepts a file cut short (e.g. the writer was SIGKILLed): it is read linearly and
the unreadable tail (an unfinished chunk) is reported, not failed.

Exit status: 0 all checks passed, 1 a check failed, 2 bad usage or missing Python packages.
Needs: pip install mcap==1.6.0 jsonschema==4.26.0
"""

import argparse
import json
import os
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
    from mcap.stream_reader import StreamReader
except ImportError as e:  # pragma: no cover - depends on the environment
    print(f"check_mcap: missing Python package ({e}); run: {PIP_LINE}", file=sys.stderr)
    sys.exit(2)

PER_CYCLE_TOPICS = ["/plant/state", "/road/input", "/controller", "/actuator", "/timing"]
EVENT_TOPICS = ["/fault", "/can/frames"]
STATUS_TOPIC = "/logger/status"
SUMMARY_TOPIC = "/summary"
EXPECTED_TOPICS = PER_CYCLE_TOPICS + EVENT_TOPICS + [STATUS_TOPIC, SUMMARY_TOPIC]
METADATA_NAME = "halfcar-hil"
CONFIG_ATTACHMENT = "config.toml"


def _reject_constant(name):
    raise ValueError(f"non-standard JSON constant {name}")


def strict_json(data: bytes):
    """json.loads accepts NaN and Infinity by default; standard JSON (and Foxglove) does not."""
    return json.loads(data, parse_constant=_reject_constant)


class Checker:
    def __init__(self, path, truncated):
        self.path = path
        self.truncated = truncated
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
        self.messages.setdefault(rec.topic, [])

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
        validator = self.validators.get(channel.schema_id)
        if validator is not None and not validator.is_valid(value):
            self.invalid_messages += 1
            error = jsonschema.exceptions.best_match(validator.iter_errors(value))
            where = "/".join(str(p) for p in error.absolute_path) or "(root)"
            self.fail_limited(
                "schema", f"{topic} seq {rec.sequence}: {where}: {error.message}"
            )
        self.messages[topic].append((rec.log_time, value))

    def read(self):
        size = os.path.getsize(self.path)
        in_summary = False
        with open(self.path, "rb") as f:
            reader = StreamReader(f, validate_crcs=True)
            try:
                for rec in reader.records:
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
                        in_summary = True
                    elif isinstance(rec, Statistics) and in_summary:
                        self.statistics = rec
                    elif isinstance(rec, Footer):
                        self.complete = True
            except Exception as e:  # noqa: BLE001 - any parse error marks the readable end
                offset = f.tell()
                text = f"unreadable from about byte {offset} of {size}: {type(e).__name__}: {e}"
                if self.truncated:
                    self.notes.append("truncated tail (expected with --truncated): " + text)
                else:
                    self.fail("file is not a complete MCAP: " + text)
        if self.complete:
            self.check_indexed_reader()
        elif not self.truncated and not any("not a complete" in p for p in self.problems):
            self.fail("file has no footer (not finished); use --truncated for a crashed run")

    def check_indexed_reader(self):
        """The summary section (indexes, statistics) must agree with the linear read."""
        total = sum(len(v) for v in self.messages.values())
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
            if topic not in self.messages:
                self.fail(f"channel {topic} missing")

        summary = self.messages.get(SUMMARY_TOPIC, [])
        summary_value = summary[0][1] if summary else None
        if len(summary) > 1:
            self.fail(f"{SUMMARY_TOPIC}: {len(summary)} messages, want 1")
        if not summary and not self.truncated:
            self.fail(f"{SUMMARY_TOPIC}: no message")

        counts = {t: len(self.messages.get(t, [])) for t in PER_CYCLE_TOPICS}
        if expect_cycles is not None:
            n, source = expect_cycles, "--expect-cycles"
        elif summary_value is not None:
            n, source = summary_value.get("cycles_written"), f"{SUMMARY_TOPIC}.cycles_written"
        else:
            n, source = counts[PER_CYCLE_TOPICS[0]], f"{PER_CYCLE_TOPICS[0]} count"
        for topic in PER_CYCLE_TOPICS:
            if counts[topic] != n:
                self.fail(f"{topic}: {counts[topic]} messages, want {n} ({source})")

        reference = None
        for topic in PER_CYCLE_TOPICS:
            msgs = self.messages.get(topic, [])
            self.check_times(topic, msgs, strict=True)
            cycles = [v.get("cycle") if isinstance(v, dict) else None for _, v in msgs]
            if any(not (isinstance(b, int) and isinstance(a, int) and b > a)
                   for a, b in zip(cycles, cycles[1:])):
                self.fail(f"{topic}: cycle field not strictly increasing")
            if reference is None:
                reference = (topic, cycles)
            elif cycles != reference[1]:
                self.fail(f"{topic}: cycle sequence differs from {reference[0]}")
        for topic in EVENT_TOPICS:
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
            "messages": {t: len(v) for t, v in sorted(self.messages.items())},
            "metadata": meta,
            "problems": self.problems,
            "notes": self.notes,
        }

    def check_times(self, topic, msgs, strict):
        for i, ((a, _), (b, _)) in enumerate(zip(msgs, msgs[1:])):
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
    parser.add_argument("--json", action="store_true",
                        help="print the result as one JSON object instead of a report")
    args = parser.parse_args(argv)

    if not os.path.isfile(args.file):
        print(f"check_mcap: no such file: {args.file}", file=sys.stderr)
        return 2
    checker = Checker(args.file, args.truncated)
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
        for note in result["notes"]:
            print(f"  note: {note}")
        for problem in result["problems"]:
            print(f"  FAIL: {problem}")
        print("check_mcap: OK" if result["ok"]
              else f"check_mcap: FAILED ({len(result['problems'])} problems)")
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
