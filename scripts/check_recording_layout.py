#!/usr/bin/env python3
"""Checks that a recording is laid out as Foxglove and other MCAP tools expect, with readers
independent of the daemon: the Python `mcap` package and `jsonschema`.

    python3 scripts/check_recording_layout.py FILE.mcap [--require-topic T ...]
        [--max-index-fraction F] [--decode-ros2]

Fails (exit 1) on any of:
- a JSON message that is not an object (Foxglove reads JSON objects only);
- a JSON message that its channel's JSON Schema rejects (the schema itself must be valid);
- `/log` on a schema other than `foxglove.Log`, or a `/log` message that Foxglove's
  `foxglove.Log` JSON schema rejects (the copy below);
- a log time smaller than the one before it on the same channel, in file order;
- index records (message indexes and chunk indexes) taking F (0.2) of the file or more;
- a required topic without messages; with --decode-ros2, a `cdr` message that
  `mcap-ros2-support` cannot decode with its `ros2msg` schema.
Exits 2 on bad arguments. Prints what it checked.
"""

import argparse
import json
import sys
from collections import Counter

import jsonschema
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import ChunkIndex, MessageIndex
from mcap.stream_reader import StreamReader

# Foxglove's `foxglove.Log` JSON schema (foxglove-sdk, schemas/jsonschema/Log.json), its
# fields as published; `/log` messages must satisfy it whatever the recording's own schema
# says.
FOXGLOVE_LOG = {
    "title": "foxglove.Log",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
        },
        "level": {"oneOf": [{"const": n} for n in range(6)]},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}

MAX_REPORTED = 10


def fail(problems: list) -> "NoReturn":  # noqa: F821 (typing only)
    for p in problems[:MAX_REPORTED]:
        print(f"check_recording_layout: FAIL: {p}", file=sys.stderr)
    if len(problems) > MAX_REPORTED:
        print(f"check_recording_layout: ... and {len(problems) - MAX_REPORTED} more", file=sys.stderr)
    sys.exit(1)


def record_size(record) -> int:
    """Bytes of an index record on disk: opcode and length, then its fields."""
    if isinstance(record, MessageIndex):
        return 9 + 2 + 4 + 16 * len(record.records)
    if isinstance(record, ChunkIndex):
        return (
            9 + 8 * 4 + 4 + 10 * len(record.message_index_offsets) + 8 + 4 + len(record.compression) + 8 + 8
        )
    return 0


def index_bytes(path: str) -> int:
    total = 0
    with open(path, "rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            total += record_size(record)
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("file")
    parser.add_argument("--require-topic", action="append", default=[], metavar="T")
    parser.add_argument("--max-index-fraction", type=float, default=0.2, metavar="F")
    parser.add_argument("--decode-ros2", action="store_true")
    args = parser.parse_args()

    decoder_factory = None
    if args.decode_ros2:
        from mcap_ros2.decoder import DecoderFactory

        decoder_factory = DecoderFactory()

    problems = []
    with open(args.file, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None:
        fail([f"{args.file} has no summary: it was not finished"])

    validators = {}
    for sid, schema in summary.schemas.items():
        if schema.encoding != "jsonschema":
            continue
        try:
            doc = json.loads(schema.data)
            cls = jsonschema.validators.validator_for(doc)
            cls.check_schema(doc)
            validators[sid] = cls(doc)
        except Exception as e:  # the verdict, not a crash
            problems.append(f"schema {schema.name} is not a valid JSON Schema: {e}")
    foxglove_log = jsonschema.Draft202012Validator(FOXGLOVE_LOG)

    for channel in summary.channels.values():
        if channel.topic == "/log":
            schema = summary.schemas.get(channel.schema_id)
            if schema is None or schema.name != "foxglove.Log" or channel.message_encoding != "json":
                problems.append(
                    f"/log is {schema.name if schema else 'schemaless'} ({channel.message_encoding}), not foxglove.Log (json)"
                )

    counts = Counter()
    last_log_time = {}
    json_checked = 0
    decoded = 0
    with open(args.file, "rb") as f:
        for schema, channel, message in NonSeekingReader(f, validate_crcs=True).iter_messages():
            topic = channel.topic
            counts[topic] += 1
            previous = last_log_time.get(channel.id)
            if previous is not None and message.log_time < previous:
                problems.append(
                    f"{topic}: log time {message.log_time} after {previous} (message {counts[topic]})"
                )
            last_log_time[channel.id] = message.log_time
            if channel.message_encoding == "json":
                json_checked += 1
                try:
                    value = json.loads(message.data)
                except ValueError as e:
                    problems.append(f"{topic}: message {counts[topic]} is not JSON: {e}")
                    continue
                if not isinstance(value, dict):
                    problems.append(f"{topic}: message {counts[topic]} is a JSON {type(value).__name__}, not an object")
                validator = validators.get(channel.schema_id)
                if validator is None:
                    problems.append(f"{topic}: a JSON channel without a JSON Schema")
                else:
                    for error in validator.iter_errors(value):
                        problems.append(f"{topic}: message {counts[topic]}: {error.message} at {list(error.path)}")
                if topic == "/log":
                    for error in foxglove_log.iter_errors(value):
                        problems.append(f"/log: message {counts[topic]} is no foxglove.Log: {error.message}")
            elif decoder_factory is not None and channel.message_encoding == "cdr":
                decoder = decoder_factory.decoder_for(channel.message_encoding, schema)
                if decoder is None:
                    problems.append(f"no ros2 decoder for {topic}")
                else:
                    decoder(message.data)
                    decoded += 1

    for topic in args.require_topic:
        if counts.get(topic, 0) == 0:
            problems.append(f"required topic {topic} has no message")

    with open(args.file, "rb") as f:
        f.seek(0, 2)
        size = f.tell()
    indexes = index_bytes(args.file)
    fraction = indexes / size if size else 0.0
    if fraction >= args.max_index_fraction:
        problems.append(f"index records are {fraction:.1%} of the file, not below {args.max_index_fraction:.0%}")

    print(f"{args.file}: {sum(counts.values())} messages, {json_checked} JSON messages validated")
    for topic in sorted(counts):
        print(f"  {topic:<20} {counts[topic]:>10}")
    print(f"  index records: {indexes} of {size} bytes ({fraction:.2%})")
    if decoder_factory is not None:
        print(f"  decoded {decoded} cdr messages")
    if problems:
        fail(problems)
    print("check_recording_layout: OK")


if __name__ == "__main__":
    main()
